"""A camera carrying the effects a diagnosis found ([effects.NAME] tables): read, applied both
ways, pickled, simulated with and calibrated through."""
import pickle

import numpy as np
import pytest

import starcal

CAMERA = """width = 1024
height = 1024
f_px = 2886.5
x0_px = 512
y0_px = 512
k1 = -3e-9
noise_px = 0.05

[effects]
x0_px = 512.0
y0_px = 512.0
f_px = 2886.5
mag_ref = 5.0

[effects.pixel_phase_bias]
ax = 0.04
ay = -0.03
bx = 0.0
by = 0.005

[effects.centroid_magnitude_bias]
bx = 0.05
by = 0.0
br = 0.0

[effects.detector_tilt]
tau_x = 0.002
tau_y = -0.001
"""


@pytest.fixture()
def camera(tmp_path):
    p = tmp_path / "camera.toml"
    p.write_text(CAMERA)
    return starcal.Camera.from_toml(str(p))


def test_camera_reads_its_effects(camera):
    assert set(camera.effects) == {"pixel_phase_bias", "centroid_magnitude_bias", "detector_tilt"}
    assert camera.effects["pixel_phase_bias"]["ax"] == 0.04
    assert camera.effect_reference["mag_ref"] == 5.0
    assert "effects=[" in repr(camera)
    assert camera.without_effects().effects == {}
    assert camera != camera.without_effects()


def test_effects_apply_both_ways(camera):
    rng = np.random.default_rng(3)
    px = rng.uniform(5, 1019, size=(200, 2))
    mag = rng.uniform(2, 7, size=200)
    h = camera.to_camera_pixels(px, mag=mag)
    assert np.abs(h - px).max() > 0.05
    back = camera.to_observed_pixels(h, mag=mag)
    assert np.abs(back - px).max() < 1e-9
    # pixel -> direction -> pixel, and the camera alone sees the camera pixels
    v = camera.pixel_to_vector(px, mag=mag)
    assert np.abs(camera.vector_to_pixel(v, mag=mag) - px).max() < 1e-9
    np.testing.assert_allclose(camera.without_effects().pixel_to_vector(h), v, atol=1e-15)
    # a scalar for every row
    np.testing.assert_array_equal(camera.to_camera_pixels(px[:3], mag=6.0),
                                  camera.to_camera_pixels(px[:3], mag=np.full(3, 6.0)))


def test_a_missing_column_names_the_row(camera):
    with pytest.raises(starcal.StarcalError, match=r"row 0, field 'mag'.*centroid_magnitude_bias"):
        camera.to_camera_pixels(np.array([[100.0, 200.0]]))
    with pytest.raises(ValueError, match="mag has 1 rows, expected 2"):
        camera.pixel_to_vector(np.array([[1.0, 2.0], [3.0, 4.0]]), mag=np.array([5.0]))


def test_pickle_keeps_the_effects(camera):
    c = pickle.loads(pickle.dumps(camera))
    assert c == camera
    assert c.effects == camera.effects


def test_simulated_through_the_effects_calibrates_through_them(camera):
    sim = starcal.simulate(camera, n_frames=6, n_stars=30, noise_px=0.05, seed=4)
    args = (sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], sim["dec_deg"])
    with_effects = starcal.calibrate(*args, camera, mag=sim["mag"])
    plain = starcal.calibrate(*args, camera.without_effects())
    rms = with_effects.after["rms_px"]
    assert rms < 0.05 * np.sqrt(2) * 1.15, rms
    assert plain.after["rms_px"] > 1.15 * rms
    with pytest.raises(starcal.StarcalError, match="row 0, field 'mag'"):
        starcal.calibrate(*args, camera)


def test_ekf_refuses_a_camera_with_effects(tmp_path):
    p = tmp_path / "angle.toml"
    p.write_text('model = "angle_thermal"\nwidth = 1024\nheight = 1024\nfocal_mm = 43.3\npixel_pitch_um = 15\n'
                 'x0_px = 512\ny0_px = 512\na3 = 1.0\n\n[effects]\nx0_px = 512\ny0_px = 512\nf_px = 2886.5\n\n'
                 '[effects.detector_tilt]\ntau_x = 0.001\ntau_y = 0.0\n')
    cam = starcal.Camera.from_toml(str(p))
    with pytest.raises(ValueError, match="without_effects"):
        starcal.Ekf(cam, 1e-5)


def test_calibrate_fits_chosen_effects_with_the_camera(camera):
    sim = starcal.simulate(camera, n_frames=6, n_stars=30, noise_px=0.05, seed=9)
    args = (sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], sim["dec_deg"])
    plain = camera.without_effects()
    # with the principal point free a detector tilt is a rotation plus a principal-point shift
    with pytest.raises(starcal.StarcalError, match="detector_tilt: with x0_px or y0_px free"):
        starcal.calibrate(*args, plain, mag=sim["mag"], effects=["detector_tilt"])
    res = starcal.calibrate(*args, plain, mag=sim["mag"], cross_validate="frames", fix=["x0_px", "y0_px"],
                            effects=["pixel_phase_bias", "centroid_magnitude_bias", "detector_tilt"])
    e = res.effects
    assert e["names"] == ["pixel_phase_bias", "centroid_magnitude_bias", "detector_tilt"]
    for eff, params in camera.effects.items():
        for name, value in params.items():
            got, sg = e["values"][eff][name], e["sigma"][eff][name]
            assert abs(got - value) < 3 * sg, (eff, name, got, sg, value)
    assert e["rms_px"] < e["rms_px_without"]
    assert set(e["camera"].effects) == set(camera.effects)
    assert e["cross_validation"]["rms_px"] < 0.05 * np.sqrt(2) * 1.2
    assert starcal.calibrate(*args, plain).effects is None
    with pytest.raises(ValueError, match="unknown effect 'lens_wobble'"):
        starcal.calibrate(*args, plain, effects=["lens_wobble"])
    with pytest.raises(ValueError, match="without_effects"):
        starcal.calibrate(*args, camera, mag=sim["mag"], effects=["detector_tilt"])
    r = pickle.loads(pickle.dumps(res))
    assert r.effects["values"] == e["values"]


# -- counts that could kill the interpreter (issue 13): run in a subprocess, so a failure is a
# dead child, not a dead test run


def _run_isolated(code: str) -> str:
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"exit {r.returncode}: {r.stderr[-2000:]}"
    return r.stdout


@pytest.mark.parametrize("call", [
    "starcal.simulate(cam, n_frames=10**9)",
    "starcal.simulate(cam, n_frames=2**64 - 1)",
    "starcal.simulate(cam, n_frames=2**70)",
    "starcal.simulate(cam, n_frames=-1)",
    "starcal.simulate(cam, n_frames=3, n_stars=10**8)",
    "starcal.montecarlo(trials=10**9)",
    "starcal.montecarlo(trials=10**9, client=object())",
    "starcal.montecarlo(frames=10**12, trials=1)",
    "starcal.montecarlo(stars=(10**8,), trials=1)",
    "starcal.diagnose(d, cam, noise_px=0.05, folds=10**11)",
    "starcal.diagnose(d, cam, noise_px=0.05, folds=2**64 - 1)",
    "starcal.diagnose(d, cam, noise_px=0.05, stability=10**9)",
])
def test_huge_counts_are_errors_not_aborts(call):
    out = _run_isolated(
        "import starcal\n"
        "cam = starcal.Camera(1024, 1024, 2886.5, 512, 512)\n"
        "d = starcal.simulate(cam, n_frames=2, n_stars=12, seed=1)\n"
        "try:\n"
        f"    {call}\n"
        "    print('no error')\n"
        "except (starcal.StarcalError, ValueError, TypeError) as e:\n"
        "    print('error:', type(e).__name__, e)\n")
    assert out.startswith("error:"), out
