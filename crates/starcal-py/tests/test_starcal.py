"""Tests of the Python front end against the Rust core's behaviour and the bundled ZY-3 data."""
import json
import os
import pathlib
import re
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
    # weights: one per star, one-dimensional
    good = np.array([[0.0, 0.0, 1.0], [0.0, 0.1, 1.0], [0.1, 0.0, 1.0]])
    for w in ([1.0, 2.0], np.ones((3, 1)), [[1.0, 1.0, 1.0]]):
        with pytest.raises(ValueError, match=r"weights must have shape \(3,\)"):
            starcal.quest(good, good, w)
    with pytest.raises(ValueError):
        starcal.quest([[0.0, 0.0, 1.0], [0.0, 1.0]], good)  # ragged: numpy cannot make an array


def test_quest_takes_any_array_like_with_the_same_result():
    rng = np.random.default_rng(4)
    v = rng.normal(size=(6, 3)) * [0.1, 0.1, 1.0]
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    b = v + rng.normal(scale=1e-5, size=v.shape)
    w = [1.0, 2.0, 1.0, 0.5, 1.0, 1.0]
    ref = starcal.quest(b, v, np.array(w)).quaternion
    wide = np.zeros((6, 6))
    wide[:, ::2] = b  # a strided view
    for bb, vv, ww in [(b.tolist(), v.tolist(), w), (b.astype(np.float32).astype(np.float64), v, w),
                       (wide[:, ::2], v, np.array(w)), (np.asfortranarray(b), v, tuple(w))]:
        q = starcal.quest(bb, vv, ww).quaternion
        assert np.allclose(q, ref, atol=1e-6 if bb is not wide[:, ::2] else 0.0)
    assert np.array_equal(starcal.quest(wide[:, ::2], v, np.array(w)).quaternion, ref)
    raw = bytearray(b.nbytes + 1)  # a misaligned view, as a pickle's buffer can give
    mis = np.frombuffer(raw, dtype=np.float64, count=b.size, offset=1).reshape(b.shape)
    mis[:] = b
    assert np.array_equal(starcal.quest(mis, v, np.array(w)).quaternion, ref)
    assert np.array_equal(starcal.quest(b.tolist(), v.tolist(), w).quaternion, ref)
    # the other attitude functions take the same inputs; one sigma is broadcast to every star
    assert np.array_equal(starcal.qmethod(b.tolist(), v.tolist(), w), starcal.qmethod(b, v, np.array(w)))
    p = starcal.attitude_covariance(b, 1e-5)
    for s in (np.full(6, 1e-5), [1e-5], np.float64(1e-5), np.array(1e-5)):
        assert np.array_equal(starcal.attitude_covariance(b.tolist(), s), p)
    with pytest.raises(ValueError, match="one per star"):
        starcal.attitude_covariance(b, [1e-5, 2e-5])
    assert np.array_equal(starcal.attitude_matrix(list(ref)), starcal.attitude_matrix(ref))
    assert starcal.ypr_deg(tuple(ref)) == starcal.ypr_deg(ref)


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
    cli = _cli()
    if cli.exists():
        out = subprocess.run([str(cli), "calibrate", str(ROOT / "data/zy3/obs.csv"), "--camera",
                              str(ROOT / "data/zy3/camera.toml"), "--json"], capture_output=True, check=True, text=True)
        j = json.loads(out.stdout)
        for k, v in j["params"].items():
            assert r.params[k] == v, k
        assert j["metrics"]["after"]["delta_r_eq19_arcsec"] == r.after["delta_r_eq19_arcsec"]


def test_synthetic_fields_have_the_stars_asked_for():
    truth = starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, k1=3e-8)
    s = starcal.simulate(truth, n_frames=2, n_stars=2500, noise_px=0.05, seed=3, synthetic=True)
    assert len(s["x_px"]) == 5000
    assert np.array_equal(s["star"][:3], [1, 2, 3]) and s["star"][2500] == 1
    assert (s["mag"] <= 6.5).all() and (s["mag"] >= 6.5 - 8.0).all()
    r = starcal.calibrate(s["frame"], s["x_px"], s["y_px"], s["ra_deg"], s["dec_deg"], zy3_camera())
    assert abs(r.params["k1"] - 3e-8) < 5 * r.sigma["k1"]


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
    # four consistent stars (pinhole images) cannot determine nine unknowns
    x = np.array([1.0, 500, 900, 300])
    y = np.array([1.0, 500, 900, 700])
    v = np.stack([(512 - x) / 2886.5, (512 - y) / 2886.5, np.ones(4)], axis=1)
    v /= np.linalg.norm(v, axis=1)[:, None]
    ra = np.degrees(np.arctan2(v[:, 1], v[:, 0])) % 360
    dec = np.degrees(np.arcsin(v[:, 2]))
    with pytest.raises(starcal.StarcalError, match="too few stars"):
        starcal.calibrate([0, 0, 0, 0], x, y, ra, dec, zy3_camera())
    with pytest.raises(starcal.StarcalError, match="ra_deg"):
        starcal.calibrate([0, 0], [1.0, 2.0], [1.0, 2.0], [400.0, 1.0], [0.0, 0.0], zy3_camera())
    # arrays: errors name the row (0-based) and the column, like the CLI names line and field
    bad = x.copy()
    bad[2] = np.nan
    with pytest.raises(starcal.StarcalError, match=r"row 2, field 'x_px': NaN is not a finite number"):
        starcal.calibrate([0, 0, 0, 0], bad, y, ra, dec, zy3_camera())
    bad[2] = 1e300
    with pytest.raises(starcal.StarcalError, match=r"row 2, field 'x_px': 1e300 is outside the detector \(width 1024\)"):
        starcal.calibrate([0, 0, 0, 0], bad, y, ra, dec, zy3_camera())
    with pytest.raises(starcal.StarcalError, match="need at least 3, got 1"):
        starcal.calibrate([0], x[:1], y[:1], ra[:1], dec[:1], zy3_camera())
    with pytest.raises(ValueError, match="labels must be integers"):
        starcal.calibrate(["a"] * 4, x, y, ra, dec, zy3_camera())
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


LENS = ROOT / "data/lens/sxg_double_gauss_45.toml"


def test_lens_trace_and_angle_model_fit():
    lens = starcal.Lens(str(LENS))
    assert abs(lens.paraxial_efl(0.0) - 45.0) < 1e-9
    alphas = np.arange(0.0, 12.51, 0.25)
    al, be, te = [], [], []
    for t in (0.0, -25.0, -50.0):
        h, beta = lens.trace(alphas, t)
        assert h.shape == alphas.shape and np.all(np.diff(h) > 0)
        al.append(np.radians(alphas)); be.append(beta); te.append(np.full_like(beta, t))
    a, rms = starcal.fit_angle_model(np.concatenate(al), np.concatenate(be), np.concatenate(te))
    assert a.shape == (7,) and abs(a[2] - 1.0) < 0.01
    assert np.degrees(rms) < 0.0015


def test_quest_batch_is_quest_frame_by_frame_bit_for_bit():
    rng = np.random.default_rng(5)
    nf, ns = 50, 8
    v = rng.normal(size=(nf, ns, 3)) * [0.1, 0.1, 1.0]
    v /= np.linalg.norm(v, axis=2, keepdims=True)
    body = v + rng.normal(scale=1e-5, size=v.shape)
    w = rng.uniform(0.5, 2.0, size=(nf, ns))
    for weights in (None, w):
        r = starcal.quest_batch(body, v, weights)
        assert r.quaternion.shape == (nf, 4) and r.loss.shape == (nf,)
        for f in range(nf):
            one = starcal.quest(body[f], v[f], None if weights is None else weights[f])
            assert np.array_equal(r.quaternion[f], one.quaternion)
            assert r.lambda_max[f] == one.lambda_max and r.loss[f] == one.loss
    bad = body.copy()
    bad[7, 2, 0] = np.nan
    with pytest.raises(starcal.StarcalError, match="frame 7"):
        starcal.quest_batch(bad, v)
    with pytest.raises(ValueError, match=r"\(F, N, 3\)"):
        starcal.quest_batch(body[..., :2], v[..., :2])
    with pytest.raises(ValueError, match="inertial"):
        starcal.quest_batch(body, v[:, :5])
    with pytest.raises(ValueError, match="weights"):
        starcal.quest_batch(body, v, w[:, :3])


def _ekf_frames(n_frames=60, n_stars=6, seed=3):
    truth = np.array([0.45, -0.02, 1.001, 0.0, 2e-10, -2e-6, -5e-5])
    cam = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal",
                         **{f"a{k + 1}": v for k, v in enumerate(truth)})
    rng = np.random.default_rng(seed)
    rows = {k: [] for k in ("frame", "x_px", "y_px", "ra_deg", "dec_deg", "temp_c")}
    for k in range(n_frames):
        t = -50.0 * k / n_frames
        w = rng.normal(size=(n_stars, 3)) * [0.08, 0.08, 0.0] + [0, 0, 1]
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        px = cam.at_temperature(t).vector_to_pixel(w) + rng.normal(scale=0.02, size=(n_stars, 2))
        rows["frame"] += [k + 100] * n_stars
        rows["x_px"] += list(px[:, 0])
        rows["y_px"] += list(px[:, 1])
        rows["ra_deg"] += list(np.degrees(np.arctan2(w[:, 1], w[:, 0])) % 360.0)
        rows["dec_deg"] += list(np.degrees(np.arcsin(w[:, 2])))
        rows["temp_c"] += [t] * n_stars
    return {k: np.array(v) for k, v in rows.items()}


def test_ekf_update_batch_is_update_frame_by_frame_bit_for_bit():
    start = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal", a1=0.47, a3=1.0005)
    obs = _ekf_frames()
    for form in ("joseph", "information"):
        one = starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0, form=form)
        batch = starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0, form=form)
        out = batch.update_batch(obs)
        ids = np.unique(obs["frame"])
        assert np.array_equal(out["frame"], ids) and out["x"].shape == (len(ids), 7)
        for k, fid in enumerate(ids):
            m = obs["frame"] == fid
            rep = one.update(obs["x_px"][m], obs["y_px"][m], obs["ra_deg"][m], obs["dec_deg"][m],
                             obs["temp_c"][m][0])
            assert np.array_equal(out["x"][k], one.x) and np.array_equal(out["sigma"][k], one.sigma)
            assert out["nis"][k] == rep["nis"] and out["pairs_used"][k] == rep["pairs_used"]
            assert out["rms_before_arcsec"][k] == rep["rms_before_arcsec"]
        assert batch.frames == one.frames == len(ids)
        assert np.array_equal(batch.covariance, one.covariance)
    ekf = starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0)
    shuffled = {k: v[:18].copy() for k, v in obs.items()}
    shuffled["frame"][12:18] = 100  # frames 100, 101, then 100 again
    with pytest.raises(ValueError, match="row 12: frame 100 appears again"):
        ekf.update_batch(shuffled)
    bad = {k: v.copy() for k, v in obs.items()}
    bad["x_px"][6 * 4 + 1] = np.inf
    with pytest.raises(starcal.StarcalError, match="frame 104"):
        ekf.update_batch(bad)
    assert ekf.frames == 4  # the frames before the bad one are applied
    # string frame labels (as read_obs gives them) are kept in the output and in errors
    labelled = {k: v.copy() for k, v in obs.items()}
    labelled["frame"] = np.array([f"img{k}" for k in obs["frame"]])
    a = starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0).update_batch(labelled)
    b = starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0).update_batch(obs)
    assert list(a["frame"]) == [f"img{k}" for k in np.unique(obs["frame"])]
    assert np.array_equal(a["x"], b["x"])
    labelled["x_px"][6 * 4 + 1] = np.inf
    with pytest.raises(starcal.StarcalError, match="frame img104"):
        starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0).update_batch(labelled)


def test_ekf_object_step_by_step():
    truth = np.array([0.45, -0.02, 1.001, 0.0, 2e-10, -2e-6, -5e-5])
    cam = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal",
                         **{f"a{k + 1}": v for k, v in enumerate(truth)})
    start = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal", a1=0.47, a3=1.0005)
    ekf = starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0)
    rng = np.random.default_rng(3)
    for k in range(300):
        t = -50.0 * k / 300
        w = rng.normal(size=(6, 3)) * [0.08, 0.08, 0.0] + [0, 0, 1]
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        px = cam.at_temperature(t).vector_to_pixel(w) + rng.normal(scale=0.02, size=(6, 2))
        ra = np.degrees(np.arctan2(w[:, 1], w[:, 0])) % 360.0
        dec = np.degrees(np.arcsin(w[:, 2]))
        if k % 2:
            rep = ekf.update(px[:, 0], px[:, 1], ra, dec, t)
        else:  # a frame as a mapping, e.g. one frame's rows of read_obs
            rep = ekf.update({"x_px": px[:, 0], "y_px": px[:, 1], "ra_deg": ra, "dec_deg": dec, "temp_c": t})
        assert rep["pairs_used"] + rep["pairs_rejected"] == 15
    assert ekf.frames == 300
    assert ekf.covariance.shape == (7, 7)
    # a frame denser than the filter's 32 stars (a 25-degree tracker sees 77-90): 90 stars in
    # three interleaved groups of 30, one frame
    w = rng.normal(size=(90, 3)) * [0.08, 0.08, 0.0] + [0, 0, 1]
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    px = cam.at_temperature(-20.0).vector_to_pixel(w)
    rep = ekf.update(px[:, 0], px[:, 1], np.degrees(np.arctan2(w[:, 1], w[:, 0])) % 360.0,
                     np.degrees(np.arcsin(w[:, 2])), -20.0)
    assert rep["pairs_used"] + rep["pairs_rejected"] == 3 * 435 and ekf.frames == 301
    assert np.all(np.abs(ekf.x - truth) < 5 * ekf.sigma), (ekf.x, truth, ekf.sigma)
    with pytest.raises(ValueError, match="angle_thermal"):
        starcal.Ekf(starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0), 1e-5)
    # a failed update leaves the filter exactly as it was, and it goes on
    before = (ekf.x.copy(), ekf.covariance.copy(), ekf.frames)
    good = (px[:6, 0].copy(), px[:6, 1].copy(), np.degrees(np.arctan2(w[:6, 1], w[:6, 0])) % 360.0,
            np.degrees(np.arcsin(w[:6, 2])))
    for k, bad in enumerate([(0, 1e120), (1, np.nan), (2, 1e300), (3, 500.0)]):
        args = [a.copy() for a in good]
        args[bad[0]][1] = bad[1]
        with pytest.raises(starcal.StarcalError):
            ekf.update(*args, -20.0)
        assert np.array_equal(ekf.x, before[0]) and np.array_equal(ekf.covariance, before[1])
        assert ekf.frames == before[2]
    with pytest.raises(starcal.StarcalError, match="row 1, field 'dec_deg': 500 is outside"):
        ekf.update(good[0], good[1], good[2], np.array([10.0, 500.0, 0, 0, 0, 0]), -20.0)
    ekf.update(*good, -20.0)
    assert ekf.frames == 302
    with pytest.raises(starcal.StarcalError, match="finite"):
        starcal.Ekf(start, centroid_sigma_rad=float("inf"))


def test_every_object_pickles_and_continues_bit_for_bit():
    import pickle
    cam = starcal.Camera(1024, 1024, 2886.5, 511.5, 512.25, model="brown", fy_px=2887.0, k1=3e-8, p1=1e-7)
    back = pickle.loads(pickle.dumps(cam))
    assert back == cam and back.params == cam.params and back != zy3_camera()
    assert hash(back) == hash(cam) and len({cam, back, zy3_camera()}) == 2
    warm = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal", a3=1.0).at_temperature(-20.0)
    assert pickle.loads(pickle.dumps(warm)) == warm
    lens = pickle.loads(pickle.dumps(starcal.Lens(str(LENS))))
    assert lens.paraxial_efl(-30.0) == starcal.Lens(str(LENS)).paraxial_efl(-30.0)
    # a filter pickled half-way continues exactly as the original
    start = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal", a1=0.47, a3=1.0005)
    obs = _ekf_frames(n_frames=40)
    first = obs["frame"] < 120
    for form in ("joseph", "information"):
        a = starcal.Ekf(start, centroid_sigma_rad=0.02 / 3000.0, p0_sigma=np.full(7, 1e-2) ** np.arange(1, 8) ** 0.5,
                        form=form, gate=16.0)
        a.update_batch({k: v[first] for k, v in obs.items()})
        b = pickle.loads(pickle.dumps(a))
        assert b.frames == a.frames == 20 and np.array_equal(b.covariance, a.covariance)
        rest = {k: v[~first] for k, v in obs.items()}
        ra, rb = a.update_batch(rest), b.update_batch(rest)
        assert np.array_equal(ra["x"], rb["x"]) and np.array_equal(ra["nis"], rb["nis"])
        assert np.array_equal(a.covariance, b.covariance)
    # results: attitude, batch attitude, calibration (read lazily, or restored from a pickle)
    body, inertial = np.eye(3), np.eye(3)
    q = starcal.quest(body, inertial)
    assert np.array_equal(pickle.loads(pickle.dumps(q)).quaternion, q.quaternion)
    qb = starcal.quest_batch(body[None], inertial[None])
    assert np.array_equal(pickle.loads(pickle.dumps(qb)).quaternion, qb.quaternion)
    sim = starcal.simulate(zy3_camera(), n_frames=2, n_stars=15, seed=5)
    r = starcal.calibrate(sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], sim["dec_deg"], zy3_camera())
    back = pickle.loads(pickle.dumps(r))
    assert isinstance(back, starcal.CalibrationResult)
    d, e = r.to_dict(), back.to_dict()
    assert d.keys() == e.keys() and len(d) == 20
    for k in d:
        if isinstance(d[k], np.ndarray):
            assert np.array_equal(d[k], e[k]), k
        else:
            assert d[k] == e[k], k
        assert type(getattr(r, k)) is type(d[k]), k
    assert back.camera == r.camera and repr(back) == repr(r)
    assert "converged=True" in repr(r)
    with pytest.raises(AttributeError):
        r.iterations = 0
    with pytest.raises(ValueError, match="lack 'camera'"):
        starcal.CalibrationResult._from_fields({})
    # errors too (a Dask worker's error is pickled back to the client)
    with pytest.raises(starcal.StarcalError) as err:
        starcal.calibrate([0, 0], [1.0, 2.0], [1.0, 2.0], [400.0, 1.0], [0.0, 0.0], zy3_camera())
    back = pickle.loads(pickle.dumps(err.value))
    assert type(back) is starcal.StarcalError and str(back) == str(err.value)


def _misaligned(a):
    a = np.ascontiguousarray(a)
    m = np.frombuffer(bytearray(a.nbytes + 1), dtype=a.dtype, offset=1, count=a.size)
    m[...] = a
    assert not m.flags.aligned
    return m


def test_calibrate_takes_any_array_like_with_the_same_result():
    sim = starcal.simulate(zy3_camera(), n_frames=2, n_stars=15, seed=6)
    cols = [sim[k] for k in ("frame", "x_px", "y_px", "ra_deg", "dec_deg")]
    ref = starcal.calibrate(*cols, zy3_camera())
    variants = [
        [list(c) for c in cols],  # lists
        [c.astype(np.int32) if c.dtype == np.int64 else c.astype(np.longdouble) for c in cols],  # other dtypes
        [np.repeat(c, 2)[::2] for c in cols],  # strided views
        [c.reshape(-1, 1) for c in cols],  # column vectors
        [_misaligned(c) for c in cols],  # as arrays can arrive through a pickle
    ]
    for v in variants:
        r = starcal.calibrate(*v, zy3_camera(), fix=("k3",), robust=1)
        assert r.params == starcal.calibrate(*cols, zy3_camera(), fix=["k3"]).params
    assert ref.params == starcal.calibrate(*cols, zy3_camera(), formulation="rodrigues", solver="lm",
                                           temp_c=None, free=[], robust=True).params
    with pytest.raises(TypeError, match="not a string"):
        starcal.calibrate(*cols, zy3_camera(), fix="k3")
    with pytest.raises(ValueError, match="unknown parameter 'q9'"):
        starcal.calibrate(*cols, zy3_camera(), free=["q9"])


def test_chief_rays_match_optiland():
    """Optional cross-check against the optiland ray tracer (skipped when it is not installed)."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # optiland's numba emits internal warnings
        optiland = pytest.importorskip("optiland.samples.objectives")
        lens = starcal.Lens(str(ROOT / "data/lens/double_gauss_28.toml"))
        ref = optiland.DoubleGauss()
        ref.ray_tracer.set_aiming("iterative")  # real chief ray through the stop centre, as starcal
        alphas = np.array([1.0, 5.0, 10.0, 14.0])
        h, _ = lens.trace(alphas, 20.0)
        for a, hs in zip(alphas, h):
            ref.trace_generic(Hx=0.0, Hy=a / 14.0, Px=0.0, Py=0.0, wavelength=0.5876)
            # agreement to 1e-9 mm was seen; 1e-6 mm (1 nm) leaves room for library versions
            assert abs(float(ref.surface_group.y[-1].ravel()[0]) - hs) < 1e-6


def test_calibrate_angle_model_with_temperatures():
    truth = dict(a1=0.45, a2=-0.02, a3=1.0012, a4=3e-12, a5=2e-10, a6=-2e-6, a7=-5e-5)
    true_cam = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal", **truth)
    cols = {k: [] for k in ("frame", "x_px", "y_px", "ra_deg", "dec_deg", "temp_c")}
    for k in range(16):
        t = -50.0 * k / 15
        sim = starcal.simulate(true_cam.at_temperature(t), n_frames=1, n_stars=25, mag_limit=7.0, noise_px=0.02, seed=k)
        for c in ("x_px", "y_px", "ra_deg", "dec_deg"):
            cols[c].append(sim[c])
        cols["frame"].append(np.full(len(sim["x_px"]), k))
        cols["temp_c"].append(np.full(len(sim["x_px"]), t))
    c = {k: np.concatenate(v) for k, v in cols.items()}
    nominal = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal")
    r = starcal.calibrate(c["frame"], c["x_px"], c["y_px"], c["ra_deg"], c["dec_deg"], nominal,
                          temp_c=c["temp_c"], free=["a4", "a5", "a6"])
    assert r.converged and "a6" in r.free and "f_px" not in r.free
    for k, v in truth.items():
        assert abs(r.params[k] - v) < 5 * r.sigma[k], (k, r.params[k], v, r.sigma[k])
    with pytest.raises(ValueError, match="no parameter"):
        starcal.calibrate(c["frame"], c["x_px"], c["y_px"], c["ra_deg"], c["dec_deg"], nominal, free=["k1"])


def _cli():
    """The CLI to compare with: STARCAL_BIN/starcal when set (scripts/test sets it to the binaries
    its `cargo test` built), else target/release's, else target/debug's."""
    if os.environ.get("STARCAL_BIN"):
        cli = pathlib.Path(os.environ["STARCAL_BIN"]) / "starcal"
        if not cli.exists():
            pytest.fail(f"STARCAL_BIN is set but {cli} does not exist")
        return cli
    cli = ROOT / "target" / "release" / "starcal"
    return cli if cli.exists() else ROOT / "target" / "debug" / "starcal"


def test_diagnose_matches_cli_and_array_input(tmp_path):
    obs, cam = ROOT / "data/zy3/obs.csv", ROOT / "data/zy3/camera.toml"
    d = starcal.diagnose(obs, cam, noise_px=0.05, report=str(tmp_path / "rep"))
    # a rerun into starcal's own report folder replaces its files; a folder of the user's that
    # holds files is written into only with force=True
    starcal.diagnose(obs, cam, noise_px=0.05, report=str(tmp_path / "rep"), stability=0)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(starcal.StarcalError, match="not empty.*force=True"):
        starcal.diagnose(obs, cam, noise_px=0.05, report=str(tmp_path / "mine"), stability=0)
    assert not (tmp_path / "mine" / "index.html").exists()
    starcal.diagnose(obs, cam, noise_px=0.05, report=str(tmp_path / "mine"), stability=0, force=True)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    for k in ("gap", "where", "effects", "verdict"):
        assert k in d
    assert d["verdict"]["effects"] == ["centroid_noise"]
    assert (tmp_path / "rep" / "index.html").exists()
    a = d["arrays"]
    assert a["residual_trusted_px"].shape == (15, 2) and a["x_px"].shape == (15,)
    if _cli().exists():
        out = subprocess.run([str(_cli()), "diagnose", str(obs), "--camera", str(cam), "--noise-px", "0.05",
                              "--json"], capture_output=True, check=True, text=True)
        j = json.loads(out.stdout)
        assert j["verdict"] == d["verdict"]
        assert j["gap"] == d["gap"]
    # the same observations as arrays and a Camera object
    o = starcal.read_obs(str(obs))
    d2 = starcal.diagnose(o, starcal.Camera.from_toml(str(cam)), noise_px=0.05)
    assert d2["verdict"]["effects"] == d["verdict"]["effects"]
    assert d2["gap"]["chi2_dof_real"] == pytest.approx(d["gap"]["chi2_dof_real"], rel=1e-9)
    np.testing.assert_allclose(d2["arrays"]["residual_final_px"], a["residual_final_px"], atol=1e-9)


def test_diagnose_real_group_matches_cli_bit_for_bit():
    # a real camera group (openstartracker xmas): the noise is what is left, said in words, and
    # the whole JSON is the CLI's, whatever the thread count
    obs = ROOT / "data/real/openstartracker/xmas/obs.csv"
    cam = ROOT / "data/real/openstartracker/xmas/camera.toml"
    d = starcal.diagnose(obs, cam, threads=1)
    d2 = starcal.diagnose(obs, cam, threads=2)
    d.pop("arrays"), d2.pop("arrays")
    assert d == d2
    v = d["verdict"]
    for k in ("shrink_fraction_structured", "noise_excess", "noise_excess_sigma", "summary",
              "tentative", "overfit", "stability_resamples"):
        assert k in v
    assert v["noise_excess"] < 1.0  # the camera file's 1.47 px is more than these stars show
    assert any("centroid noise" in line for line in v["summary"])
    assert all(s["stability"] is not None for s in v["steps"])
    assert {"name", "reason"} <= set(d["skipped"][0])
    if _cli().exists():
        out = subprocess.run([str(_cli()), "diagnose", str(obs), "--camera", str(cam), "--json"],
                             capture_output=True, check=True, text=True)
        assert json.loads(out.stdout) == d


def test_calibrate_cross_validation_matches_cli():
    obs = ROOT / "data/real/openstartracker/xmas/obs.csv"
    cam = ROOT / "data/real/openstartracker/xmas/camera.toml"
    r = starcal.calibrate_file(str(obs), str(cam), cross_validate="frames")
    cv = r.cross_validation
    assert cv["by"] == "frames" and cv["n_stars"] == 123
    assert cv["folds"]["rms_px"].shape == (9,) and (cv["folds"]["star"] == -1).all()
    # held-out stars are predicted worse than the fitted ones
    assert cv["rms_px"] > r.after["rms_px"]
    assert cv["rms_px"] ** 2 == pytest.approx(cv["rms_x_px"] ** 2 + cv["rms_y_px"] ** 2)
    assert starcal.calibrate_file(str(obs), str(cam)).cross_validation is None
    with pytest.raises(ValueError, match="cross_validate"):
        starcal.calibrate_file(str(obs), str(cam), cross_validate="folds")
    if _cli().exists():
        out = subprocess.run([str(_cli()), "calibrate", str(obs), "--camera", str(cam), "--json",
                              "--cross-validate", "frames"], capture_output=True, check=True, text=True)
        j = json.loads(out.stdout)["cross_validation"]
        assert j["rms_px"] == cv["rms_px"] and j["n_stars"] == cv["n_stars"]
        np.testing.assert_array_equal([f["rms_px"] for f in j["folds"]], cv["folds"]["rms_px"])
    # one frame: leave one star out
    zy = starcal.calibrate_file(str(ROOT / "data/zy3/obs.csv"), str(ROOT / "data/zy3/camera.toml"),
                                cross_validate="stars")
    assert zy.cross_validation["folds"]["star"].tolist() == list(range(15))


def test_calibrate_warns_when_the_model_does_not_fit(tmp_path):
    # pixels 6 % shorter in y than in x, calibrated as square: the CLI's warnings, word for word
    truth = starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, model="radial3", fy_px=2700.0, k1=3e-8)
    sim = starcal.simulate(truth, n_frames=8, n_stars=25, noise_px=0.1, seed=4)
    square = starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, model="radial3")
    r = starcal.calibrate(sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], sim["dec_deg"], square,
                          noise_px=0.1)
    assert len(r.warnings) == 1 and "the model does not fit these frames" in r.warnings[0]
    assert "starcal diagnose" in r.warnings[0]
    good = starcal.calibrate(sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], sim["dec_deg"],
                             starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, model="radial3", fy_px=2886.5),
                             noise_px=0.1)
    assert good.warnings == []


def test_diagnose_bad_input():
    obs, cam = ROOT / "data/zy3/obs.csv", ROOT / "data/zy3/camera.toml"
    with pytest.raises(starcal.StarcalError, match="noise_px"):
        starcal.diagnose(obs, cam)
    with pytest.raises(starcal.StarcalError, match="unknown effect"):
        starcal.diagnose(obs, cam, noise_px=0.05, effects=["coma"])
    o = starcal.read_obs(str(obs))
    with pytest.raises(ValueError, match="noise_px"):
        starcal.diagnose(o, starcal.Camera.from_toml(str(cam)))
    o["ra_deg"] = o["ra_deg"][:-1]
    with pytest.raises(ValueError, match="rows"):
        starcal.diagnose(o, starcal.Camera.from_toml(str(cam)), noise_px=0.05)


def test_plot_helpers_draw():
    mpl = pytest.importorskip("matplotlib")
    mpl.use("Agg")
    import matplotlib.pyplot as plt
    d = starcal.diagnose(ROOT / "data/zy3/obs.csv", ROOT / "data/zy3/camera.toml", noise_px=0.05)
    fig, axes = plt.subplots(1, 3)
    starcal.plot_quiver(d, ax=axes[0], bins=3)
    starcal.plot_radial_profile(d, ax=axes[1], bins=3)
    starcal.plot_effects(d, ax=axes[2])
    assert len(axes[2].patches) == sum(e["fitted"] for e in d["effects"])
    with pytest.raises(ValueError, match="no mag"):
        starcal.plot_trend(d, var="mag")
    plt.close(fig)
    # before and after on one scale, with a key arrow in px; error bars on the radial profile
    fig, (before, after, radial) = plt.subplots(1, 3)
    qb = starcal.plot_quiver(d, which="trusted", ax=before, bins=3).collections[0]
    qa = starcal.plot_quiver(d, which="final", ax=after, bins=3).collections[0]
    assert qb.scale == qa.scale and qb.scale_units == "xy"
    keys = [a for a in before.artists if type(a).__name__ == "QuiverKey"]
    assert keys and keys[0].label.endswith(" px")
    starcal.plot_radial_profile(d, ax=radial, bins=3)
    assert radial.containers, "no error bars"
    plt.close(fig)
    # a value far larger than the others gets a symmetric-log axis; names laid out in full
    ax = starcal.plot_effects(d)
    vals = [abs(e["held_out_improvement"]) for e in d["effects"] if e["fitted"] and e["held_out_improvement"]]
    if vals and max(vals) > 100 * max(min(vals), 1.0):
        assert ax.get_xscale() == "symlog"
    fig = ax.figure
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    left = min(l.get_window_extent(renderer).x0 for l in ax.get_yticklabels())
    assert left >= 0, "the effect names run off the figure"
    plt.close(fig)


def test_calibrate_rejects_wrong_identifications_by_row():
    truth = starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, model="radial3", k1=3e-8)
    sim = starcal.simulate(truth, n_frames=4, n_stars=20, seed=3)
    dec = np.array(sim["dec_deg"], dtype=float)
    bad = [2, 25, 50, 71]
    dec[bad] += np.where(dec[bad] > 80, -0.4, 0.4)
    r = starcal.calibrate(sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], dec, zy3_camera())
    assert sorted(r.rejected) == bad
    # the same as calibrating without those rows
    keep = np.setdiff1d(np.arange(len(dec)), bad)
    c = starcal.calibrate(np.asarray(sim["frame"])[keep], np.asarray(sim["x_px"])[keep],
                          np.asarray(sim["y_px"])[keep], np.asarray(sim["ra_deg"])[keep], dec[keep],
                          zy3_camera(), robust=False)
    assert r.params == c.params
    p = starcal.calibrate(sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], dec, zy3_camera(), robust=False)
    assert p.rejected == [] and p.after["rms_px"] > 5 * r.after["rms_px"]


def test_hostile_inputs_python(tmp_path):
    """The README's hostile-input table through the Python API (files and arrays)."""
    cam = ROOT / "data/zy3/camera.toml"
    text = (ROOT / "data/zy3/obs.csv").read_text()
    lines = text.splitlines()
    h = next(i for i, l in enumerate(lines) if l.startswith("frame"))
    cols = lines[h].split(",")

    def write(name, body):
        p = tmp_path / name
        p.write_text("\n".join(lines[: h + 1] + body) + "\n")
        return p

    body = lines[h + 1:]

    def setcol(k, c, v):
        b = [r.split(",") for r in body]
        b[k][cols.index(c)] = v
        return [",".join(r) for r in b]

    rad = []
    for r in body:
        f = r.split(",")
        for c in ("ra_deg", "dec_deg"):
            f[cols.index(c)] = repr(float(np.radians(float(f[cols.index(c)]))))
        rad.append(",".join(f))
    (tmp_path / "empty.csv").write_text("")
    (tmp_path / "utf8.csv").write_bytes(text.encode()[:200] + b"\xff" + text.encode()[200:])
    cases = {
        tmp_path / "empty.csv": "empty file",
        write("one.csv", body[:1]): "at least 2",
        write("dup.csv", body + body[3:4]): "already on line",
        write("nan.csv", setcol(2, "x_px", "NaN")): "not a finite number",
        write("huge.csv", setcol(2, "x_px", "1e300")): "outside the detector",
        write("rad.csv", rad): "radians",
        tmp_path / "utf8.csv": "UTF-8",
    }
    (tmp_path / "trunc.csv").write_text(text[:-25])
    cases[tmp_path / "trunc.csv"] = "fields"
    for path, needle in cases.items():
        with pytest.raises(starcal.StarcalError, match=needle):
            starcal.diagnose(path, cam, noise_px=0.05)
        if needle not in ("at least 2", "outside the detector", "radians"):
            # the reader itself
            with pytest.raises(starcal.StarcalError, match=needle):
                starcal.read_obs(str(path))
    # arrays: wrong units, NaN, mismatched lengths
    o = starcal.read_obs(str(ROOT / "data/zy3/obs.csv"))
    frame = np.zeros(len(o["x_px"]), dtype=np.int64)
    with pytest.raises(starcal.StarcalError, match="radians"):
        starcal.calibrate(frame, o["x_px"], o["y_px"], np.radians(o["ra_deg"]), np.radians(o["dec_deg"]), zy3_camera())
    x = o["x_px"].copy()
    x[3] = np.nan
    with pytest.raises(starcal.StarcalError):
        starcal.calibrate(frame, x, o["y_px"], o["ra_deg"], o["dec_deg"], zy3_camera())
    with pytest.raises(ValueError):
        starcal.calibrate(frame[:-1], o["x_px"], o["y_px"], o["ra_deg"], o["dec_deg"], zy3_camera())


def test_montecarlo_is_seeded_per_trial_and_matches_the_cli(tmp_path):
    kw = dict(noise_px=[0.05], stars=[12], temps=[(0.0, 0.0), (-50.0, 0.0)], models=["radial3"],
              frames=2, trials=8, seed=5)
    a = starcal.montecarlo(threads=1, **kw)
    b = starcal.montecarlo(threads=2, **kw)
    for k in a:
        assert np.array_equal(np.asarray(a[k]), np.asarray(b[k])), k
    assert len(a["trial"]) == 16 and all(a["converged"])
    if _cli().exists():
        out = tmp_path / "mc.csv"
        subprocess.run([str(_cli()), "montecarlo", "--noise-px", "0.05", "--stars", "12", "--temps", "0:0,-50:0",
                        "--frames", "2", "--trials", "8", "--seed", "5", "--out", str(out)],
                       capture_output=True, check=True, text=True)
        rows = out.read_text().splitlines()[1:]
        f_cli = np.array([float(r.split(",")[9]) for r in rows])
        np.testing.assert_allclose(f_cli, a["f_err_px"], rtol=1e-8)
        # the same files from Python (out=) and the CLI (--out), CSV and Parquet, byte for byte
        starcal.montecarlo(threads=2, out=tmp_path / "py.csv", **kw)
        assert (tmp_path / "py.csv").read_bytes() == out.read_bytes()
        pq = tmp_path / "mc.parquet"
        subprocess.run([str(_cli()), "montecarlo", "--noise-px", "0.05", "--stars", "12", "--temps", "0:0,-50:0",
                        "--frames", "2", "--trials", "8", "--seed", "5", "--out", str(pq)],
                       capture_output=True, check=True, text=True)
        starcal.montecarlo(threads=1, out=str(tmp_path / "py.parquet"), **kw)
        assert pq.read_bytes()[:4] == b"PAR1"
        assert (tmp_path / "py.parquet").read_bytes() == pq.read_bytes()


def test_montecarlo_on_a_dask_cluster_equals_one_process(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    kw = dict(noise_px=[0.02, 0.05], stars=[10], temps=[(0.0, 0.0)], models=["radial3"],
              frames=1, trials=10, seed=3)
    local = starcal.montecarlo(**kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = starcal.montecarlo(client=client, chunk=4, out=tmp_path / "remote.parquet", **kw)
        # objects travel both ways: a camera and rows to a worker, its calibration result (and a
        # filter run there) back, the same bit for bit
        sim = starcal.simulate(zy3_camera(), n_frames=2, n_stars=15, seed=8)
        cols = [sim[k] for k in ("frame", "x_px", "y_px", "ra_deg", "dec_deg")]
        there = client.submit(starcal.calibrate, *cols, zy3_camera(), pure=False).result()
        here = starcal.calibrate(*cols, zy3_camera())
        assert there.params == here.params and np.array_equal(there.covariance, here.covariance)
        start = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal", a1=0.47, a3=1.0005)
        obs = _ekf_frames(n_frames=10)

        def run(ekf, obs):
            ekf.update_batch(obs)
            return ekf
        f = client.submit(run, starcal.Ekf(start, 0.02 / 3000.0), obs, pure=False).result()
        g = run(starcal.Ekf(start, 0.02 / 3000.0), obs)
        assert np.array_equal(f.covariance, g.covariance) and np.array_equal(f.x, g.x)
    for k in local:
        assert np.array_equal(np.asarray(local[k]), np.asarray(remote[k])), k
    starcal.montecarlo(out=tmp_path / "local.parquet", **kw)
    assert (tmp_path / "remote.parquet").read_bytes() == (tmp_path / "local.parquet").read_bytes()


def test_a_streamed_campaign_writes_the_collected_rows(tmp_path):
    kw = dict(noise_px=[0.02, 0.05], stars=[10, 12], temps=[(0.0, 0.0)], models=["radial3"],
              frames=1, trials=9, seed=6)
    starcal.montecarlo(out=tmp_path / "all.csv", **kw)
    starcal.montecarlo(out=tmp_path / "all.parquet", **kw)
    r = starcal.montecarlo(out=tmp_path / "streamed.csv", collect=False, chunk=4, **kw)
    assert r == {"path": str(tmp_path / "streamed.csv"), "trials": 36}
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "all.csv").read_bytes()
    starcal.montecarlo(out=tmp_path / "streamed.parquet", collect=False, chunk=4, threads=1, **kw)
    pq = pytest.importorskip("pyarrow.parquet")
    a, b = pq.read_table(tmp_path / "streamed.parquet"), pq.read_table(tmp_path / "all.parquet")
    assert a.equals(b) and pq.ParquetFile(tmp_path / "streamed.parquet").num_row_groups == 12
    with pytest.raises(ValueError, match="give out"):
        starcal.montecarlo(collect=False, **kw)
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        starcal.montecarlo(out=tmp_path / "dask.csv", collect=False, chunk=2, client=client, **kw)
    assert (tmp_path / "dask.csv").read_bytes() == (tmp_path / "all.csv").read_bytes()
    # a writer closed twice, or written after closing, is an error, not a crash
    w = starcal._starcal.MontecarloWriter(str(tmp_path / "w.csv"), 1, 6)
    assert w.close() == 0
    with pytest.raises(ValueError, match="closed"):
        w.close()


def test_version_is_the_workspace_version():
    """``starcal.__version__`` is the Rust workspace's version, the same as the installed
    distribution's (maturin reads it from Cargo.toml)."""
    import importlib.metadata

    cargo = (ROOT / "Cargo.toml").read_text()
    m = re.search(r'^version = "([^"]+)"', cargo, re.M)
    assert m, "no workspace version in Cargo.toml"
    assert starcal.__version__ == m.group(1)
    assert importlib.metadata.version("starcal") == starcal.__version__


def test_errors_name_python_arguments():
    """A library message names the Python argument that sets an option (``noise_px=``), never the
    CLI's flag (``--noise-px``)."""
    obs, cam = ROOT / "data/zy3/obs.csv", ROOT / "data/zy3/camera.toml"
    with pytest.raises(starcal.StarcalError) as e:
        starcal.diagnose(str(obs), str(cam))
    assert "noise_px=" in str(e.value) and "--" not in str(e.value), str(e.value)
    with pytest.raises((ValueError, starcal.StarcalError)) as e:
        starcal.montecarlo(trials=0)
    assert "trials=" in str(e.value) and "--" not in str(e.value), str(e.value)


def test_lens_trace_and_read_obs_name_their_units_and_return_arrays():
    """``Lens.trace`` returns ``ChiefRays(h_mm, beta_rad)`` (field angle in degrees in, emergent
    angle in radians out, as ``fit_angle_model`` takes it); ``read_obs`` returns numpy arrays
    throughout, the frame labels as written."""
    lens = starcal.Lens(str(LENS))
    rays = lens.trace(np.array([0.0, 5.0, 10.0]), 0.0)
    assert isinstance(rays, starcal.ChiefRays) and rays._fields == ("h_mm", "beta_rad")
    assert rays.beta_rad[0] == 0.0 and 0.05 < rays.beta_rad[2] < 0.3  # 10 deg is 0.17 rad
    assert rays.h_mm[2] > rays.h_mm[1] > 0.0
    o = starcal.read_obs(str(ROOT / "data/zy3/obs.csv"))
    assert all(isinstance(v, np.ndarray) for v in o.values()), {k: type(v) for k, v in o.items()}
    assert o["frame"].dtype.kind == "U" and len(o["frame"]) == len(o["x_px"]) == 15


def test_dataframes_in_and_out():
    """A pandas DataFrame is accepted wherever a dict of columns is, and the per-row results
    convert to one with ``starcal.to_pandas``."""
    pd = pytest.importorskip("pandas")
    o = starcal.read_obs(str(ROOT / "data/zy3/obs.csv"))
    df = starcal.to_pandas(o)
    assert list(df.columns) == list(o) and len(df) == 15
    cam = starcal.Camera.from_toml(str(ROOT / "data/zy3/camera.toml"))
    by_dict = starcal.diagnose(o, cam, noise_px=0.05, stability=0, folds=3)
    by_frame = starcal.diagnose(df, cam, noise_px=0.05, stability=0, folds=3)
    assert by_frame["gap"] == by_dict["gap"]
    sim = starcal.simulate(starcal.Camera(1024, 1024, 2886.5, 512, 512, k1=3e-8), n_frames=2, seed=1)
    assert len(starcal.to_pandas(sim)) == len(sim["x_px"])
    start = starcal.Camera(1024, 1024, 3000.0, 512.0, 512.0, model="angle_thermal", a1=0.47, a3=1.0005)
    frames = _ekf_frames(n_frames=3)
    by_dict = starcal.Ekf(start, centroid_sigma_rad=1e-5).update_batch(frames)
    hist = starcal.to_pandas(starcal.Ekf(start, centroid_sigma_rad=1e-5).update_batch(pd.DataFrame(frames)))
    assert len(hist) == 3 and "x_1" in hist.columns and "sigma_7" in hist.columns
    assert np.array_equal(hist[[f"x_{k}" for k in range(1, 8)]].to_numpy(), by_dict["x"])


def test_every_public_function_has_a_docstring():
    """``help()`` shows a description for everything the package exports."""
    missing = [n for n in starcal.__all__ if not (getattr(starcal, n).__doc__ or "").strip()]
    assert not missing, missing
