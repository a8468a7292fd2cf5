"""Impossible physical inputs through the Python API: the same checks as the CLI's readers."""
import numpy as np
import pytest

import starcal


def test_an_impossible_temperature_is_an_error_naming_the_row():
    cam = starcal.Camera(1024, 1024, 2886.5, 512, 512)
    sim = starcal.simulate(cam, n_frames=2, n_stars=12, seed=2)
    temp = np.full(len(sim["frame"]), 20.0)
    temp[5] = 1e4
    with pytest.raises(starcal.StarcalError, match=r"row 5, field 'temp_c': 10000 is outside the plausible"):
        starcal.calibrate(sim["frame"], sim["x_px"], sim["y_px"], sim["ra_deg"], sim["dec_deg"], cam,
                          temp_c=temp)
    with pytest.raises(ValueError, match="noise_px must be finite"):
        starcal.simulate(cam, n_frames=1, noise_px=float("nan"))
    with pytest.raises(starcal.StarcalError, match="plausible centroid noise"):
        starcal.diagnose(sim, cam, noise_px=1e-160)
