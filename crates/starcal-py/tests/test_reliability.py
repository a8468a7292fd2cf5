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


def test_labels_and_duplicates_are_checked_as_the_cli_checks_them():
    cam = starcal.Camera(1024, 1024, 2886.5, 512, 512)
    sim = starcal.simulate(cam, n_frames=3, n_stars=12, seed=2)
    cols = [sim[k] for k in ("x_px", "y_px", "ra_deg", "dec_deg")]
    frame = sim["frame"].astype(np.float64) / 10.0 + 0.1      # 0.1, 0.2, 0.3
    with pytest.raises(ValueError, match="labels must be integers.*0.1"):
        starcal.calibrate(frame, *cols, cam)
    nan = sim["frame"].astype(np.float64)
    nan[4] = np.nan
    with pytest.raises(ValueError, match="row 4 has NaN"):
        starcal.calibrate(nan, *cols, cam)
    # whole floats are labels like integers
    a = starcal.calibrate(sim["frame"].astype(np.float64), *cols, cam)
    b = starcal.calibrate(sim["frame"], *cols, cam)
    assert a.params == b.params
    # five copies of a row
    idx = np.r_[np.arange(len(sim["frame"])), [3, 3, 3, 3, 3]]
    dup = [sim["frame"][idx]] + [c[idx] for c in cols]
    with pytest.raises(starcal.StarcalError, match=r"field 'x_px': frame 0 has this pixel already in row 3 \(duplicated row\?\)"):
        starcal.calibrate(*dup, cam)
