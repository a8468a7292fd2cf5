"""Tests of the Python front end against the Rust core's behaviour and the bundled ZY-3 data."""
import json
import pathlib
import subprocess

import numpy as np
import pytest

import starcal

ROOT = pathlib.Path(__file__).resolve().parents[3]


def zy3_camera(f=2886.5):
    return starcal.Camera(1024, 1024, f, 512.0, 512.0, model="radial3")


def test_quest_matches_qmethod_and_truth():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(10, 3)) * [0.1, 0.1, 1.0]
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    q = np.array([0.3, -0.2, 0.9, 0.1])
    q /= np.linalg.norm(q)
    a = starcal.attitude_matrix(q)
    body = v @ a.T
    r = starcal.quest(body, v)
    assert r.quaternion.shape == (4,)
    assert np.allclose(r.quaternion, q, atol=1e-12)
    assert np.allclose(starcal.qmethod(body, v), q, atol=1e-12)
    assert np.allclose(r.matrix, a, atol=1e-12)
    assert abs(r.loss) < 1e-12


def test_quest_errors():
    v = np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(starcal.StarcalError, match="too few stars"):
        starcal.quest(v, v)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        starcal.quest(np.zeros((3, 2)), np.zeros((3, 2)))
    bad = np.array([[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0]])
    with pytest.raises(starcal.StarcalError, match="non-finite"):
        starcal.quest(bad, bad)
    par = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]])
    with pytest.raises(starcal.StarcalError, match="parallel"):
        starcal.quest(par, par)


def test_camera_round_trip_numpy():
    cam = starcal.Camera(1024, 1024, 2886.5, 510.0, 515.0, model="brown", k1=2e-8, p1=3e-7, s2=-1e-7)
    px = np.random.default_rng(2).uniform(0, 1024, size=(200, 2))
    v = cam.pixel_to_vector(px)
    assert v.shape == (200, 3)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    back = cam.vector_to_pixel(v)
    assert np.max(np.abs(back - px)) < 1e-9
    assert cam.params["p1"] == 3e-7
    with pytest.raises(ValueError, match="unknown model"):
        starcal.Camera(1, 1, 1, 0, 0, model="fisheye")
    with pytest.raises(starcal.StarcalError):
        cam.vector_to_pixel(np.array([[0.0, 0.0, -1.0]]))


def test_zy3_calibration_matches_paper_and_cli():
    r = starcal.calibrate_file(ROOT / "data/zy3/obs.csv", ROOT / "data/zy3/camera.toml")
    assert r.converged
    assert abs(r.after["delta_r_eq19_arcsec"] - 2.376) < 0.05
    assert r.quaternions.shape == (1, 4)
    assert r.correlation.shape == (6, 6)
    assert np.allclose(np.diag(r.correlation), 1.0)
    # Same numbers as the Rust CLI, bit for bit in the printed JSON.
    cli = ROOT / "target" / "release" / "starcal"
    if not cli.exists():
        cli = ROOT / "target" / "debug" / "starcal"
    if cli.exists():
        out = subprocess.run([str(cli), "calibrate", str(ROOT / "data/zy3/obs.csv"), "--camera",
                              str(ROOT / "data/zy3/camera.toml"), "--json"], capture_output=True, check=True, text=True)
        j = json.loads(out.stdout)
        for k, v in j["params"].items():
            assert r.params[k] == v, k
        assert j["metrics"]["after"]["delta_r_eq19_arcsec"] == r.after["delta_r_eq19_arcsec"]


def test_simulate_is_seeded_and_calibrates():
    truth = starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, k1=3e-8, k2=1e-13)
    a = starcal.simulate(truth, n_frames=3, n_stars=20, noise_px=0.05, seed=7)
    b = starcal.simulate(truth, n_frames=3, n_stars=20, noise_px=0.05, seed=7)
    assert np.array_equal(a["x_px"], b["x_px"]) and np.array_equal(a["quaternions"], b["quaternions"])
    assert a["quaternions"].shape == (3, 4)
    assert len(a["x_px"]) == 60
    r = starcal.calibrate(a["frame"], a["x_px"], a["y_px"], a["ra_deg"], a["dec_deg"], zy3_camera())
    assert abs(r.params["k1"] - 3e-8) < 5 * r.sigma["k1"]
    assert abs(r.noise_px_estimate - 0.05) < 0.015
    r2 = starcal.calibrate(a["frame"], a["x_px"], a["y_px"], a["ra_deg"], a["dec_deg"], zy3_camera(), fix=["k3"])
    assert r2.sigma["k3"] == 0.0 and "k3" not in r2.free


def test_calibrate_bad_input():
    with pytest.raises(starcal.StarcalError, match="too few stars"):
        starcal.calibrate([0, 0, 0, 0], [1.0, 500, 900, 300], [1.0, 500, 900, 700], [10, 11, 12, 10.5], [5, 6, 5, 6.5], zy3_camera())
    with pytest.raises(starcal.StarcalError, match="ra_deg"):
        starcal.calibrate([0, 0], [1.0, 2.0], [1.0, 2.0], [400.0, 1.0], [0.0, 0.0], zy3_camera())
    with pytest.raises(starcal.StarcalError, match="obs.csv"):
        starcal.read_obs("/nonexistent/obs.csv")


def test_simulate_matches_rust_golden_data():
    """The Python front end reproduces the Rust golden simulation (tests/golden)."""
    cam = starcal.Camera.from_toml(str(ROOT / "tests/golden/camera.toml"))
    sim = starcal.simulate(cam, n_frames=3, n_stars=12, mag_limit=6.5, noise_px=0.05, seed=1)
    rows = [l.split(",") for l in (ROOT / "tests/golden/sim_seed1.csv").read_text().splitlines()
            if l and not l.startswith("#")][1:]
    assert len(rows) == len(sim["x_px"])
    for i, r in enumerate(rows):
        assert int(r[0]) == sim["frame"][i] and int(r[1]) == sim["star"][i]
        assert f"{sim['x_px'][i]:.6f}" == r[2] and f"{sim['y_px'][i]:.6f}" == r[3]
        assert f"{sim['ra_deg'][i]:.9f}" == r[4] and f"{sim['dec_deg'][i]:.9f}" == r[5]
