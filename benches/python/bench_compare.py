"""starcal next to the tools an analyst would otherwise use, measured in the same run
(pytest-benchmark). Not part of the test suite; rerun with

    .venv/bin/python -m pip install scipy filterpy pytest-benchmark
    .venv/bin/python -m pytest benches/python/bench_compare.py --benchmark-columns=min,median,mean,rounds

Each pair solves the same problem from the same inputs:
- attitude from 10 star pairs: ``starcal.quest`` vs scipy ``Rotation.align_vectors`` vs a numpy
  Davenport q-method (eigen-decomposition of the 4x4 K matrix);
- one EKF update with 10 stars (45 interstar pairs, 7 states): ``starcal.Ekf.update`` vs filterpy
  ``ExtendedKalmanFilter.update`` with the same measurement model written in numpy;
- an 18-star single-frame calibration (3 attitude + f, x0, y0, k1, k2, k3): ``starcal.calibrate``
  vs scipy ``least_squares`` on the same pixel residuals in numpy.

The batch APIs are timed per call on 1000 frames (divide by 1000 for the cost per frame):
``starcal.quest_batch`` on the 10-star attitude problem repeated, and ``Ekf.update_batch`` on the
EKF frame repeated (information form, as ``ekf_update_info/45`` in Rust).
"""
import numpy as np
import pytest

import starcal

scipy_rot = pytest.importorskip("scipy.spatial.transform")
least_squares = pytest.importorskip("scipy.optimize").least_squares
filterpy_kalman = pytest.importorskip("filterpy.kalman")


def _stars(n, seed=7):
    cam = starcal.Camera(2048, 2048, 1400.0, 1024.0, 1024.0, model="pinhole")
    sim = starcal.simulate(cam, n_frames=1, n_stars=n, mag_limit=7.0, noise_px=0.1, seed=seed)
    px = np.stack([sim["x_px"], sim["y_px"]], axis=1)
    body = cam.pixel_to_vector(px)
    ra, dec = np.radians(sim["ra_deg"]), np.radians(sim["dec_deg"])
    inertial = np.stack([np.cos(ra) * np.cos(dec), np.sin(ra) * np.cos(dec), np.sin(dec)], axis=1)
    return body, inertial


BODY10, INERTIAL10 = _stars(10)
BODY3, INERTIAL3 = _stars(3)  # the inputs of qmethod/3 and attitude_covariance/3 in Rust


def test_small_starcal_qmethod_3(benchmark):
    benchmark(starcal.qmethod, BODY3, INERTIAL3)


def test_small_starcal_attitude_covariance_3(benchmark):
    benchmark(starcal.attitude_covariance, BODY3, 1e-5)


def test_attitude_starcal_quest(benchmark):
    benchmark(starcal.quest, BODY10, INERTIAL10)


BODY_B = np.repeat(BODY10[None], 1000, axis=0)
INERTIAL_B = np.repeat(INERTIAL10[None], 1000, axis=0)


def test_attitude_starcal_quest_batch_1000(benchmark):
    r = benchmark(starcal.quest_batch, BODY_B, INERTIAL_B)
    assert np.array_equal(r.quaternion[999], starcal.quest(BODY10, INERTIAL10).quaternion)


def test_attitude_scipy_align_vectors(benchmark):
    benchmark(scipy_rot.Rotation.align_vectors, BODY10, INERTIAL10)


def _qmethod(b, v):
    B = b.T @ v / len(b)
    S = B + B.T
    z = np.array([B[1, 2] - B[2, 1], B[2, 0] - B[0, 2], B[0, 1] - B[1, 0]])
    K = np.zeros((4, 4))
    K[0, 0] = np.trace(B)
    K[0, 1:] = z
    K[1:, 0] = z
    K[1:, 1:] = S - np.trace(B) * np.eye(3)
    w, vec = np.linalg.eigh(K)
    return vec[:, -1]


def test_attitude_numpy_qmethod(benchmark):
    q = benchmark(_qmethod, BODY10, INERTIAL10)
    ref = starcal.quest(BODY10, INERTIAL10).quaternion
    assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-6


# ---------------------------------------------------------------- EKF, 10 stars

A0 = np.array([0.49, -0.02, 1.0, 0.0, 0.0, 0.0, 0.0])
F_PX = 3000.0


def _ekf_frame():
    cam = starcal.Camera(1024, 1024, F_PX, 512.0, 512.0, model="angle_thermal",
                         **{f"a{k + 1}": A0[k] for k in range(7)})
    ph = np.arange(10) * 0.6
    w = np.stack([0.1 * np.cos(ph), 0.1 * np.sin(ph), np.ones(10)], axis=1)
    w /= np.linalg.norm(w, axis=1)[:, None]
    px = cam.vector_to_pixel(w)
    ra = np.degrees(np.arctan2(w[:, 1], w[:, 0])) % 360
    dec = np.degrees(np.arcsin(w[:, 2]))
    return cam, px, ra, dec, w


CAM_EKF, PX_EKF, RA_EKF, DEC_EKF, W_EKF = _ekf_frame()
P0 = np.array([5e-2, 1e-2, 1e-3, 1e-12, 1e-9, 1e-6, 1e-4])


def test_ekf_update_starcal(benchmark):
    def run():
        f = starcal.Ekf(CAM_EKF, centroid_sigma_rad=1e-5)
        return f.update(PX_EKF[:, 0], PX_EKF[:, 1], RA_EKF, DEC_EKF, -10.0)
    benchmark(run)


def test_ekf_update_batch_starcal_1000(benchmark):
    n = 1000
    obs = {"frame": np.repeat(np.arange(n), 10), "x_px": np.tile(PX_EKF[:, 0], n),
           "y_px": np.tile(PX_EKF[:, 1], n), "ra_deg": np.tile(RA_EKF, n),
           "dec_deg": np.tile(DEC_EKF, n), "temp_c": np.full(10 * n, -10.0)}

    def run():
        f = starcal.Ekf(CAM_EKF, centroid_sigma_rad=1e-5, form="information")
        return f.update_batch(obs)
    out = benchmark(run)
    assert len(out["nis"]) == n


def _hx_and_jacobian(a, px, t):
    """Interstar cosines of all pairs through the angle model and their Jacobian (seed 000 eq. 29)."""
    m = (px - 512.0) / F_PX
    rho = np.hypot(m[:, 0], m[:, 1])
    u = m / rho[:, None]
    beta = np.arctan(rho)
    basis = np.stack([beta ** 3, beta ** 2, beta, np.full_like(beta, t ** 3), np.full_like(beta, t ** 2),
                      np.full_like(beta, t), np.ones_like(beta)], axis=1)
    alpha = basis @ a
    sa, ca = np.sin(alpha), np.cos(alpha)
    i, j = np.triu_indices(len(px), 1)
    cphi = (u[i] * u[j]).sum(axis=1)
    h = cphi * sa[i] * sa[j] + ca[i] * ca[j]
    gi = cphi * ca[i] * sa[j] - sa[i] * ca[j]
    gj = cphi * sa[i] * ca[j] - ca[i] * sa[j]
    H = gi[:, None] * basis[i] + gj[:, None] * basis[j]
    return h, H


def test_ekf_update_filterpy(benchmark):
    i, j = np.triu_indices(10, 1)
    z = (W_EKF[i] * W_EKF[j]).sum(axis=1)
    R = np.diag(2 * (1e-5) ** 2 * (1 - z ** 2))

    def run():
        f = filterpy_kalman.ExtendedKalmanFilter(dim_x=7, dim_z=len(z))
        f.x = A0.copy()
        f.P = np.diag(P0 ** 2)
        f.R = R
        f.update(z, HJacobian=lambda x: _hx_and_jacobian(x, PX_EKF, -10.0)[1],
                 Hx=lambda x: _hx_and_jacobian(x, PX_EKF, -10.0)[0])
        return f.x
    benchmark(run)


# ---------------------------------------------------------------- calibration, 18 stars

# the rows of the Rust benchmarks calibrate/columns_18 and calibrate_multi/columns_40x18
# (benches/lib.rs calib_columns), so that the difference is the Python call overhead
TRUTH = starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, model="radial3", k1=3e-8, k2=1e-13, k3=1e-20)
SIM = starcal.simulate(TRUTH, n_frames=1, n_stars=18, noise_px=0.05, seed=3)
SIM40 = starcal.simulate(TRUTH, n_frames=40, n_stars=18, noise_px=0.05, seed=4)
NOMINAL = starcal.Camera(1024, 1024, 2886.5, 512.0, 512.0, model="radial3")


def test_calibrate_starcal(benchmark):
    r = benchmark(starcal.calibrate, SIM["frame"], SIM["x_px"], SIM["y_px"], SIM["ra_deg"], SIM["dec_deg"],
                  NOMINAL, robust=False)
    assert r.converged


def test_calibrate_starcal_40_frames(benchmark):
    r = benchmark(starcal.calibrate, SIM40["frame"], SIM40["x_px"], SIM40["y_px"], SIM40["ra_deg"],
                  SIM40["dec_deg"], NOMINAL, robust=False)
    assert r.converged and len(r.frames) == 40


def _residuals(p, v, obs):
    """Pixel residuals of the seed 001 model: rotation vector, f, x0, y0, k1..k3 (scaled)."""
    rv, f, x0, y0 = p[:3], p[3] * 1e3, p[4] * 1e2, p[5] * 1e2
    k = p[6:9] * np.array([1e-8, 1e-14, 1e-20])
    s = scipy_rot.Rotation.from_rotvec(rv).apply(v)
    xu = x0 - f * s[:, 0] / s[:, 2]
    yu = y0 - f * s[:, 1] / s[:, 2]
    # observed = ideal + d D(r^2) with d the observed offset: one fixed-point step is enough here
    d = np.stack([xu - x0, yu - y0], axis=1)
    for _ in range(3):
        r2 = (d ** 2).sum(axis=1)
        D = k[0] * r2 + k[1] * r2 ** 2 + k[2] * r2 ** 3
        d = np.stack([xu - x0, yu - y0], axis=1) / (1 - D)[:, None]
    return (np.stack([x0 + d[:, 0], y0 + d[:, 1]], axis=1) - obs).ravel()


def test_calibrate_scipy_least_squares(benchmark):
    ra, dec = np.radians(SIM["ra_deg"]), np.radians(SIM["dec_deg"])
    v = np.stack([np.cos(ra) * np.cos(dec), np.sin(ra) * np.cos(dec), np.sin(dec)], axis=1)
    obs = np.stack([SIM["x_px"], SIM["y_px"]], axis=1)
    body = NOMINAL.pixel_to_vector(obs)
    q = starcal.quest(body, v).quaternion
    # scipy wants the rotation taking inertial to body: A(q) with q scalar first
    rv0 = scipy_rot.Rotation.from_matrix(starcal.attitude_matrix(q)).as_rotvec()
    p0 = np.concatenate([rv0, [2.8865, 5.12, 5.12, 0.0, 0.0, 0.0]])
    r = benchmark(least_squares, _residuals, p0, args=(v, obs), method="lm")
    assert r.success
