"""starcal: star-sensor calibration toolkit (Python front end of the Rust core).

Conventions (the same as the Rust crates): pixel coordinates x right, y down, origin at the
top-left corner of the image (pixel centres at i + 0.5); body frame of Yuan & Zhang (2017) eq. 2
(+Z boresight, ideal pixel x = x0 - f X/Z); inertial unit vector V = (cos ra cos dec,
sin ra cos dec, sin dec); quaternions scalar first, ``q_body_from_inertial``.

Arrays: ``body``/``inertial`` are (N, 3) float64, pixels (N, 2), quaternions (4,) or (F, 4).
"""
from __future__ import annotations

import collections
import itertools
import json
import os
import re
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Union

import numpy as np

from ._starcal import Camera, ChiefRays, Lens, StarcalError, __version__
from . import _starcal

__all__ = [
    "Camera",
    "ChiefRays",
    "Ekf",
    "Lens",
    "StarcalError",
    "fit_angle_model",
    "QuestResult",
    "CalibrationResult",
    "quest",
    "quest_batch",
    "QuestBatchResult",
    "qmethod",
    "attitude_covariance",
    "attitude_matrix",
    "ypr_deg",
    "calibrate",
    "calibrate_file",
    "simulate",
    "read_obs",
    "to_pandas",
    "diagnose",
    "montecarlo",
    "plot_quiver",
    "plot_radial_profile",
    "plot_trend",
    "plot_effects",
]


def _count(name: str, value, most: int = (1 << 63) - 1) -> int:
    """A count argument as an int in ``[0, most]``, else ``ValueError`` (never an
    ``OverflowError`` from the extension, nor an allocation that aborts the interpreter)."""
    try:
        n = int(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a whole number, got {value!r}") from None
    if n != value and not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be a whole number, got {value!r}")
    if not 0 <= n <= most:
        raise ValueError(f"{name} must lie in [0, {most}], got {n}")
    return n


def _f64_2d(name: str, a, cols: int) -> np.ndarray:
    arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ValueError(f"{name} must have shape (N, {cols}), got {arr.shape}")
    return arr


def _is_table(obj) -> bool:
    """A table of named columns: a mapping (a dict of arrays) or a pandas DataFrame (columns by
    name; pandas is not imported)."""
    return isinstance(obj, Mapping) or (hasattr(obj, "columns") and hasattr(obj, "__getitem__"))


def to_pandas(result: Mapping[str, Any]):
    """A pandas DataFrame of a result's per-row arrays: the dict of :func:`read_obs`,
    :func:`simulate`, :meth:`Ekf.update_batch` or :func:`montecarlo` (one row per star, frame or
    trial). 1-D arrays of the common length become columns as they are; an (n, k) array becomes
    k columns ``name_1 .. name_k`` (``Ekf.update_batch``'s ``x``: ``x_1`` is a1); other entries
    (scalars, nested results) are left out. Needs pandas: ``pip install pandas``."""
    try:
        import pandas as pd
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("to_pandas needs pandas: pip install pandas") from e
    arrays = {k: np.asarray(v) for k, v in result.items() if isinstance(v, (np.ndarray, list))}
    lengths = [a.shape[0] for a in arrays.values() if a.ndim >= 1]
    if not lengths:
        return pd.DataFrame()
    n = max(set(lengths), key=lengths.count)
    cols: Dict[str, Any] = {}
    for k, a in arrays.items():
        if a.ndim == 1 and a.shape[0] == n:
            cols[k] = a
        elif a.ndim == 2 and a.shape[0] == n:
            for j in range(a.shape[1]):
                cols[f"{k}_{j + 1}"] = a[:, j]
    return pd.DataFrame(cols)


def _frame_ids(labels):
    """Frame labels as int64 ids: integer labels as they are, others (such as read_obs's
    strings) numbered in order of first appearance. Returns ``(ids, names)``, ``names[id]`` the
    label (``None`` for integer labels)."""
    labels = np.asarray(labels).ravel()
    if labels.dtype.kind in "iu":
        return np.ascontiguousarray(labels.astype(np.int64)), None
    uniq, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return np.ascontiguousarray(rank[inv].astype(np.int64)), uniq[order]


class QuestResult(NamedTuple):
    """Result of :func:`quest` (a named tuple: ``q, lam, loss = starcal.quest(b, v)`` works too;
    the binding makes it as the tuple's ``__new__`` does)."""

    quaternion: np.ndarray
    """Scalar-first ``q_body_from_inertial``, shape (4,), q0 >= 0."""
    lambda_max: float
    """Largest eigenvalue of Davenport's K (weights normalised to sum 1)."""
    loss: float
    """Wahba loss 1 - lambda_max."""

    @property
    def matrix(self) -> np.ndarray:
        """Attitude matrix A(q), (3, 3): ``body = A @ inertial``."""
        return attitude_matrix(self.quaternion)


# QUEST from body (N, 3) and inertial (N, 3) unit vectors: the binding itself, which makes the
# QuestResult (a Python wrapper here cost more than the work)
quest = _starcal.quest


@dataclass(frozen=True)
class QuestBatchResult:
    """Result of :func:`quest_batch`: one row per frame."""

    quaternion: np.ndarray
    """Scalar-first ``q_body_from_inertial`` per frame, shape (F, 4), q0 >= 0."""
    lambda_max: np.ndarray
    """Largest eigenvalue of Davenport's K per frame, (F,)."""
    loss: np.ndarray
    """Wahba loss 1 - lambda_max per frame, (F,)."""


def quest_batch(body, inertial, weights=None) -> QuestBatchResult:
    """QUEST on F frames of N stars in one call: body and inertial (F, N, 3), weights (F, N).

    The same solution as :func:`quest` frame by frame, bit for bit, without a Python call per
    frame (the GIL is released for the whole batch).
    """
    b = np.ascontiguousarray(np.asarray(body, dtype=np.float64))
    v = np.ascontiguousarray(np.asarray(inertial, dtype=np.float64))
    if b.ndim != 3 or b.shape[2] != 3:
        raise ValueError(f"body must have shape (F, N, 3), got {b.shape}")
    w = None if weights is None else np.ascontiguousarray(np.asarray(weights, dtype=np.float64))
    q, lam, loss = _starcal.quest_batch(b, v, w)
    return QuestBatchResult(quaternion=q, lambda_max=lam, loss=loss)


def qmethod(body, inertial, weights: Optional[Sequence[float]] = None) -> np.ndarray:
    """Optimal attitude by Davenport's q-method (the reference QUEST is tested against)."""
    try:  # float64 arrays go straight through
        return _starcal.qmethod(body, inertial, weights)
    except TypeError:  # lists, other dtypes: converted here
        pass
    b = _f64_2d("body", body, 3)
    v = _f64_2d("inertial", inertial, 3)
    w = None if weights is None else np.ascontiguousarray(np.asarray(weights, dtype=np.float64))
    return _starcal.qmethod(b, v, w)


def attitude_covariance(body, sigma_rad) -> np.ndarray:
    """QUEST measurement-model covariance (3, 3) rad^2 of the body-frame attitude error.

    ``sigma_rad``: one centroid sigma for every star, or one per star (N,)."""
    try:  # a float64 (N, 3) array goes straight through; the binding broadcasts sigma
        return _starcal.attitude_covariance(body, sigma_rad)
    except TypeError:
        pass
    return _starcal.attitude_covariance(_f64_2d("body", body, 3), sigma_rad)


def attitude_matrix(q) -> np.ndarray:
    """Attitude matrix A(q) of seed 000 eq. 18 for a scalar-first quaternion (4,)."""
    try:
        return _starcal.attitude_matrix(q)
    except TypeError:
        return _starcal.attitude_matrix(np.ascontiguousarray(np.asarray(q, dtype=np.float64)))


def ypr_deg(q) -> tuple:
    """Yaw, pitch, roll in degrees (seed 000 eq. 31) of a scalar-first quaternion."""
    try:
        return _starcal.ypr_deg(q)
    except TypeError:
        return _starcal.ypr_deg(np.ascontiguousarray(np.asarray(q, dtype=np.float64)))


CalibrationResult = _starcal.CalibrationResult


# the binding itself: it reads any array-like and returns the lazily built result (a Python
# wrapper would cost a fifth of the call's overhead)
calibrate = _starcal.calibrate


def read_obs(path: str) -> dict:
    """Reads an OBS.csv file into a dict of numpy arrays, one entry per row: ``frame`` (the labels
    as written, str), ``x_px``, ``y_px`` (pixels, origin at the top-left corner), ``ra_deg``,
    ``dec_deg`` (degrees), ``mag``, ``temp_c`` (°C) and ``time_s`` (seconds since J2000.0), NaN
    where the file has no such column. Bad input raises ``StarcalError`` naming the file, line and
    field."""
    o = _starcal.read_obs(str(path))
    o["frame"] = np.asarray(o["frame"], dtype=str)
    return o


def _camera_noise(camera_path: str) -> Optional[float]:
    """The ``noise_px`` of a CAMERA.toml (None when it has none)."""
    try:
        import tomllib  # Python 3.11+
        with open(camera_path, "rb") as fh:
            noise = tomllib.load(fh).get("noise_px")
    except ImportError:  # pragma: no cover - older Pythons: the top-level key by pattern
        import re
        with open(camera_path, encoding="utf-8") as fh:
            m = re.search(r"^\s*noise_px\s*=\s*([-+0-9.eE]+)", fh.read(), re.M)
        noise = None if m is None else float(m.group(1))
    return None if noise is None else float(noise)


def calibrate_file(obs_path: str, camera_path: str, **kw) -> CalibrationResult:
    """Calibrates from an OBS.csv and a CAMERA.toml file (like ``starcal calibrate``; the camera
    file's ``noise_px`` is the ``noise_px`` of the warnings unless given, and the effects it
    carries see the file's ``mag``, ``temp_c`` and ``time_s`` columns)."""
    o = read_obs(obs_path)
    frame, _ = _frame_ids(o["frame"])
    if "noise_px" not in kw:
        kw["noise_px"] = _camera_noise(camera_path)
    cam = Camera.from_toml(str(camera_path))
    if cam.effects:
        for k in ("mag", "temp_c", "time_s"):
            if k in o and k not in kw:
                kw[k] = o[k]
    return calibrate(frame, o["x_px"], o["y_px"], o["ra_deg"], o["dec_deg"], cam, **kw)


def simulate(camera: Camera, n_frames: int = 1, n_stars: int = 18, mag_limit: float = 6.5,
             noise_px: float = 0.05, seed: Optional[int] = None, epoch: float = 2000.0,
             synthetic: bool = False) -> dict:
    """Seeded star fields at random attitudes from the bundled Hipparcos-2 catalog.

    Returns a dict of (N,) arrays ``frame, star, x_px, y_px, x_true_px, y_true_px, ra_deg,
    dec_deg, mag`` and ``quaternions`` (F, 4). ``seed=None`` draws a seed from the OS.
    ``synthetic=True``: exactly ``n_stars`` stars per frame at uniformly random pixels
    (directions through the camera, magnitudes by the bright-star count law up to
    ``mag_limit``, numbered 1..n), as ``starcal simulate --synthetic``: fields denser than the
    sky, for scale tests.
    """
    if seed is None:
        seed = int(np.random.SeedSequence().entropy % (1 << 63))
    n_frames = _count("n_frames", n_frames, _starcal.SIM_MAX_FRAMES)
    n_stars = _count("n_stars", n_stars)
    return _starcal.simulate(camera, n_frames, n_stars, float(mag_limit), float(noise_px),
                             _count("seed", seed, (1 << 64) - 1), float(epoch), bool(synthetic))


def fit_angle_model(alpha_rad, beta_rad, temp_c, thermal: bool = True):
    """Fits seed 000 eq. 11, alpha = a1 b^3 + a2 b^2 + a3 b + a4 t^3 + a5 t^2 + a6 t + a7.

    ``alpha_rad``, ``beta_rad``, ``temp_c``: (N,) arrays. Returns ``(a, rms_rad)`` with ``a`` of
    shape (7,); ``thermal=False`` fits only a1, a2, a3, a7.
    """
    f = lambda x: np.ascontiguousarray(np.asarray(x, dtype=np.float64).ravel())
    return _starcal.fit_angle_model(f(alpha_rad), f(beta_rad), f(temp_c), bool(thermal))


class Ekf:
    """The on-orbit EKF of seed 000 (sec. 4.2) for step-by-step use.

    ``camera`` must have ``model="angle_thermal"``; its a1..a7 are the filter's start ``x(0)``.
    ``p0_sigma`` / ``q_sigma``: (7,) initial and per-frame process standard deviations.
    ``form``: ``"joseph"`` (sequential scalar updates) or ``"information"``.
    """

    def __init__(self, camera: Camera, centroid_sigma_rad: float, p0_sigma=None, q_sigma=None,
                 form: str = "joseph", gate: float = 25.0) -> None:
        f = lambda a: None if a is None else np.ascontiguousarray(np.asarray(a, dtype=np.float64).ravel())
        self._f = _starcal.Ekf(camera, float(centroid_sigma_rad), f(p0_sigma), f(q_sigma), form, float(gate))

    def update(self, frame, y_px=None, ra_deg=None, dec_deg=None, temp_c=None) -> dict:
        """Processes one frame and returns ``pairs_used, pairs_rejected, nis, rms_before_arcsec``.

        Either ``update(frame)`` with a mapping holding ``x_px, y_px, ra_deg, dec_deg`` (N,) and
        ``temp_c`` (scalar or (N,)), or ``update(x_px, y_px, ra_deg, dec_deg, temp_c)``.
        """
        if y_px is not None and isinstance(temp_c, float):
            try:  # float64 (N,) arrays go straight through
                return self._f.update(frame, y_px, ra_deg, dec_deg, temp_c)
            except TypeError:  # lists, other dtypes or shapes: converted below
                pass
        if y_px is None:
            x_px, y_px, ra_deg, dec_deg = (frame[k] for k in ("x_px", "y_px", "ra_deg", "dec_deg"))
            temp_c = frame["temp_c"]
        else:
            x_px = frame
        if temp_c is None:
            raise ValueError("temp_c is required")
        t = float(np.ravel(np.asarray(temp_c, dtype=np.float64))[0])
        f = lambda a: np.ascontiguousarray(np.asarray(a, dtype=np.float64).ravel())
        return self._f.update(f(x_px), f(y_px), f(ra_deg), f(dec_deg), t)

    def update_batch(self, frame, x_px=None, y_px=None, ra_deg=None, dec_deg=None, temp_c=None) -> dict:
        """Processes many frames in one call (no Python call per frame, GIL released).

        Rows of stars as in an OBS file: ``update_batch(obs)`` with a mapping holding ``frame,
        x_px, y_px, ra_deg, dec_deg, temp_c`` (M,), e.g. :func:`read_obs`, or the six arrays.
        The rows of a frame are consecutive; its temperature is that of its first row. Returns
        arrays with one entry per frame: ``frame, pairs_used, pairs_rejected, nis,
        rms_before_arcsec`` and ``x``, ``sigma`` (F, 7) after each frame, the same as calling
        :meth:`update` frame by frame.
        """
        if x_px is None:
            cols = [frame[k] for k in ("frame", "x_px", "y_px", "ra_deg", "dec_deg", "temp_c")]
        else:
            cols = [frame, x_px, y_px, ra_deg, dec_deg, temp_c]
        if any(c is None for c in cols):
            raise ValueError("frame, x_px, y_px, ra_deg, dec_deg and temp_c are all required")
        f = lambda a: np.ascontiguousarray(np.asarray(a, dtype=np.float64).ravel())
        ids, names = _frame_ids(cols[0])
        n = ids.shape[0]
        t = np.asarray(cols[5], dtype=np.float64)
        t = np.broadcast_to(t, (n,)) if t.ndim == 0 else t
        try:
            out = self._f.update_batch(ids, f(cols[1]), f(cols[2]), f(cols[3]), f(cols[4]), f(t))
        except (StarcalError, ValueError) as e:
            if names is None:
                raise
            # name the frame by its label, not by its number
            msg = re.sub(r"frame (\d+)", lambda m: f"frame {names[int(m.group(1))]}", str(e))
            raise type(e)(msg) from None
        if names is not None:
            out["frame"] = names[out["frame"]]
        return out

    @property
    def x(self) -> np.ndarray:
        """Current estimate a1..a7, (7,)."""
        return self._f.x

    @property
    def sigma(self) -> np.ndarray:
        """1-sigma of a1..a7, (7,)."""
        return self._f.sigma

    @property
    def covariance(self) -> np.ndarray:
        """Covariance of a1..a7, (7, 7)."""
        return self._f.covariance

    @property
    def frames(self) -> int:
        """Frames processed."""
        return self._f.frames

    def camera(self) -> Camera:
        """The camera with the current coefficients."""
        return self._f.camera()


def diagnose(obs: Union[str, "os.PathLike[str]", Mapping[str, Any]],
             camera: Union[str, "os.PathLike[str]", Camera],
             noise_px: Optional[float] = None, free: Sequence[str] = (),
             effects: Sequence[str] = (), folds: int = 5, alpha: float = 1e-4,
             threads: int = 0, report: Optional[str] = None,
             stability: int = 20, force: bool = False,
             self_contained: bool = False) -> Dict[str, Any]:
    """Sim-to-real gap diagnosis, the same as ``starcal diagnose --json``.

    ``obs`` is an OBS.csv path, or a table of (N,) columns, a mapping of arrays or a pandas
    DataFrame, with ``frame`` (labels), ``x_px, y_px`` (px), ``ra_deg, dec_deg`` (deg) and
    optionally ``mag, temp_c`` (°C), ``time_s`` (s since J2000; NaN: unknown), such as
    :func:`read_obs` returns. ``camera`` is the trusted CAMERA.toml path (its ``noise_px``,
    ``free`` and site are used) or, with array input, a :class:`Camera` (then ``noise_px`` is
    required and ``free`` defaults to every parameter the model calibrates).

    Returns the JSON object as a dict (``gap``, ``where``, ``effects``, ``verdict``, ...) plus
    ``arrays``: per star ``frame`` (index into ``frame_labels``), ``x_px``, ``y_px``, ``mag``,
    ``temp_c`` and the residuals ``residual_trusted_px`` / ``residual_final_px`` (N, 2).
    ``verdict["summary"]`` says it in words; ``verdict["shrink_fraction_structured"]`` is the
    share of the held-out gap the structured effects close at the trusted noise and
    ``verdict["noise_excess"]`` (with ``noise_excess_sigma``) the centroid noise left over the
    trusted one. ``stability`` bootstrap resamples measure each accepted effect's stability
    (``verdict["steps"][i]["stability"]``; below 0.8 the effect is listed in
    ``verdict["tentative"]``); 0 skips them. ``report`` writes the HTML report there (a new folder or
    one starcal wrote; ``force=True`` to write into another folder that holds files;
    ``self_contained=True`` embeds the figures in its ``index.html``, one file to send on).
    """
    kw = dict(free=list(free), effects=list(effects), folds=_count("folds", folds),
              alpha=float(alpha), threads=_count("threads", threads),
              report=None if report is None else str(report),
              stability=_count("stability", stability), force=bool(force),
              self_contained=bool(self_contained))
    if _is_table(obs):
        if isinstance(camera, Camera):
            cam = camera
        else:
            cam = Camera.from_toml(os.fspath(camera))
        if noise_px is None:
            raise ValueError("noise_px is required with array input (the trusted centroid noise)")
        f = lambda k: np.ascontiguousarray(np.asarray(obs[k], dtype=np.float64).ravel())
        opt = lambda k: f(k) if k in obs and obs[k] is not None else None
        labels = [str(x) for x in np.asarray(obs["frame"]).ravel()]
        text, arrays = _starcal.diagnose_arrays(labels, f("x_px"), f("y_px"), f("ra_deg"), f("dec_deg"),
                                                cam, float(noise_px), opt("mag"), opt("temp_c"),
                                                opt("time_s"), **kw)
    else:
        if isinstance(camera, Camera):
            raise TypeError("with an OBS.csv path, camera must be a CAMERA.toml path")
        text, arrays = _starcal.diagnose_files(os.fspath(obs), os.fspath(camera),
                                               None if noise_px is None else float(noise_px), **kw)
    out: Dict[str, Any] = json.loads(text)
    out["arrays"] = arrays
    return out


def _axes(ax):
    """``ax``, or the axes of a new figure (which the helper may lay out: ``owned``)."""
    if ax is not None:
        return ax, False
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("the plotting helpers need matplotlib: pip install 'starcal[plot]'") from e
    return plt.figure().add_subplot(1, 1, 1), True


def _residuals(diag: Mapping[str, Any], which: str) -> np.ndarray:
    if which not in ("trusted", "final"):
        raise ValueError("which must be 'trusted' or 'final'")
    return np.asarray(diag["arrays"][f"residual_{which}_px"])


def _cell_means(diag: Mapping[str, Any], which: str, bins: int):
    """Cell centres and mean residual vectors of a ``bins`` x ``bins`` grid over the stars."""
    a = diag["arrays"]
    r = _residuals(diag, which)
    x, y = np.asarray(a["x_px"]), np.asarray(a["y_px"])
    xe = np.linspace(x.min(), x.max(), bins + 1)
    ye = np.linspace(y.min(), y.max(), bins + 1)
    ix = np.clip(np.digitize(x, xe) - 1, 0, bins - 1)
    iy = np.clip(np.digitize(y, ye) - 1, 0, bins - 1)
    cx, cy, u, v = [], [], [], []
    for i in range(bins):
        for j in range(bins):
            m = (ix == i) & (iy == j)
            if m.any():
                cx.append(x[m].mean()); cy.append(y[m].mean())
                u.append(r[m, 0].mean()); v.append(r[m, 1].mean())
    cell = max((x.max() - x.min()) / bins, (y.max() - y.min()) / bins, 1.0)
    return np.array(cx), np.array(cy), np.array(u), np.array(v), cell


def _nice(v: float) -> float:
    """The largest 1, 2 or 5 times a power of ten not above ``v`` (a key arrow's length)."""
    if not v > 0:
        return 1.0
    p = 10.0 ** np.floor(np.log10(v))
    return max(m * p for m in (1.0, 2.0, 5.0) if m * p <= v)


def plot_quiver(diag: Mapping[str, Any], which: str = "trusted", bins: int = 10, ax=None,
                scale_px: Optional[float] = None):
    """Binned mean residual vectors (observed minus model, px) over the detector, ``which``:
    the trusted or the final model.

    The arrows of both models share one scale, so a before (``trusted``) and an after
    (``final``) panel of the same diagnosis compare directly: by default the longest mean vector
    of either model spans 0.8 of a cell; ``scale_px`` sets the residual, px, that spans one cell
    instead. A key arrow gives the length in px."""
    ax, _ = _axes(ax)
    _residuals(diag, which)  # checks `which`
    means = {w: _cell_means(diag, w, bins) for w in ("trusted", "final")}
    cx, cy, u, v, cell = means[which]
    if scale_px is None:
        longest = max(float(np.hypot(m[2], m[3]).max(initial=0.0)) for m in means.values())
        scale_px = longest / 0.8 if longest > 0 else 1.0
    q = ax.quiver(cx, cy, u, v, angles="xy", scale_units="xy", scale=scale_px / cell)
    key = _nice(0.8 * scale_px)
    ax.quiverkey(q, 0.85, 1.03, key, f"{key:g} px", labelpos="E", coordinates="axes")
    ax.set_xlabel("x (px)"); ax.set_ylabel("y (px)")
    ax.invert_yaxis()
    ax.set_title(f"mean residual per cell ({which} model)", loc="left")
    return ax


def plot_radial_profile(diag: Mapping[str, Any], which: str = "trusted", bins: int = 8, ax=None):
    """Mean radial and tangential residual (px) in rings about the principal point, each with
    its standard error (the ring's standard deviation over the square root of its stars)."""
    ax, _ = _axes(ax)
    a = diag["arrays"]
    r = _residuals(diag, which)
    cam = diag.get("trusted_camera", {})
    x0 = cam.get("x0_px", float(np.mean(a["x_px"])))
    y0 = cam.get("y0_px", float(np.mean(a["y_px"])))
    d = np.stack([np.asarray(a["x_px"]) - x0, np.asarray(a["y_px"]) - y0], axis=1)
    rad = np.hypot(d[:, 0], d[:, 1])
    e = d / np.maximum(rad, 1e-9)[:, None]
    radial = (r * e).sum(axis=1)
    tangential = r[:, 1] * e[:, 0] - r[:, 0] * e[:, 1]
    chunks = [c for c in np.array_split(np.argsort(rad), bins) if len(c)]
    rc = [rad[c].mean() for c in chunks]
    sem = lambda s, c: s[c].std(ddof=1) / np.sqrt(len(c)) if len(c) > 1 else 0.0
    ax.errorbar(rc, [radial[c].mean() for c in chunks], yerr=[sem(radial, c) for c in chunks],
                fmt="o-", capsize=3, label="radial")
    ax.errorbar(rc, [tangential[c].mean() for c in chunks], yerr=[sem(tangential, c) for c in chunks],
                fmt="s-", capsize=3, label="tangential")
    ax.axhline(0.0, color="grey", lw=0.5)
    ax.set_xlabel("r (px)"); ax.set_ylabel("mean residual (px)"); ax.legend()
    return ax


def plot_trend(diag: Mapping[str, Any], var: str = "mag", which: str = "trusted", ax=None):
    """Residual length (px) against ``var`` (``mag``, or ``temp_c`` in °C), with binned means."""
    ax, _ = _axes(ax)
    a = diag["arrays"]
    if var not in ("mag", "temp_c"):
        raise ValueError("var must be 'mag' or 'temp_c'")
    xv = np.asarray(a[var])
    r = np.hypot(*_residuals(diag, which).T)
    ok = np.isfinite(xv)
    if not ok.any():
        raise ValueError(f"the observations have no {var}")
    ax.plot(xv[ok], r[ok], ".", alpha=0.3, color="grey")
    order = np.argsort(xv[ok])
    chunks = np.array_split(order, 8)
    ax.plot([xv[ok][c].mean() for c in chunks], [r[ok][c].mean() for c in chunks], "o-", color="C3")
    ax.set_xlabel("mag" if var == "mag" else "temp_c (°C)"); ax.set_ylabel("|residual| (px)")
    return ax


def plot_effects(diag: Mapping[str, Any], ax=None):
    """Held-out improvement of -2 ln L of each fitted candidate effect (accepted ones in green).

    The names are laid out in full; when the values span more than a factor of 100 (or have
    both signs far apart) the axis is symmetric-logarithmic, so that a huge value does not hide
    the others."""
    ax, owned = _axes(ax)
    rows = [e for e in diag["effects"] if e["fitted"]]
    names = [e["name"] for e in rows][::-1]
    vals = np.array([e["held_out_improvement"] for e in rows][::-1], dtype=float)
    colors = ["C2" if e["passes"] else "0.6" for e in rows][::-1]
    ax.barh(names, vals, color=colors)
    finite = np.abs(vals[np.isfinite(vals) & (vals != 0)])
    if finite.size and finite.max() > 100 * max(finite.min(), 1.0):
        ax.set_xscale("symlog", linthresh=max(finite.min(), 1.0))
    ax.axvline(0.0, color="grey", lw=0.5)
    ax.set_xlabel("held-out improvement of -2 ln L")
    if owned:
        ax.figure.tight_layout()
    return ax


def montecarlo(noise_px: Sequence[float] = (0.05,), stars: Sequence[int] = (18,),
               temps: Sequence[Sequence[float]] = ((0.0, 0.0),), models: Sequence[str] = ("radial3",),
               frames: int = 1, trials: int = 100, seed: int = 2017, thermal_ppm_per_c: float = 19.0,
               threads: int = 0, client: Any = None, chunk: int = 25,
               out: Optional[Union[str, "os.PathLike[str]"]] = None,
               collect: bool = True) -> Dict[str, Any]:
    """Error budget of the calibration over a grid, like ``starcal montecarlo``.

    Every cell (noise x stars x temperature range ``(lo, hi)`` x model) runs ``trials`` trials,
    each seeded by (seed, cell, trial) alone, on all cores (the Rust call releases the GIL).
    With a ``dask.distributed`` ``client`` the trials are split into chunks of ``chunk`` and run
    on the cluster's workers; the result is the same, bit for bit. Returns a dict of (N,) arrays
    ordered by cell then trial. With ``out``, also writes every trial there like the CLI's
    ``--out``: Parquet if the name ends in ``.parquet``, CSV otherwise.

    ``collect=False`` (with ``out``) streams instead: the campaign runs in pieces of one cell and
    up to ``chunk`` trials, in the file's order (cell, then trial), each written to ``out`` as it
    arrives (a Parquet row group, or CSV rows) and dropped, with at most ``2 x workers + 2``
    pieces in flight on a cluster, so memory does not grow with the trials. The rows are those of
    the collected run. Returns ``{"path": out, "trials": N}``; ``out`` appears only once complete.
    """
    args = (list(map(float, noise_px)), [_count("stars", x) for x in stars],
            [(float(a), float(b)) for a, b in temps], [str(m) for m in models])
    trials = _count("trials", trials)
    cells = len(noise_px) * len(stars) * len(temps) * len(models)
    if cells * trials > _starcal.MONTECARLO_MAX_TRIALS:
        raise ValueError(f"{cells} cells x {trials} trials: at most "
                         f"{_starcal.MONTECARLO_MAX_TRIALS} trials in all")
    chunk = _count("chunk", chunk)
    if chunk == 0:
        raise ValueError("chunk must be at least 1")
    kw = dict(frames=_count("frames", frames), trials=trials, seed=_count("seed", seed, (1 << 64) - 1),
              thermal_ppm_per_c=float(thermal_ppm_per_c))
    if not collect:
        if out is None:
            raise ValueError("collect=False writes the trials to out: give out")
        return _montecarlo_stream(args, kw, chunk, _count("threads", threads), client, os.fspath(out))
    if client is None:
        result = _starcal.montecarlo(*args, threads=_count("threads", threads), **kw)
    else:
        ranges = [(a, min(a + chunk, trials)) for a in range(0, trials, chunk)]
        futures = client.map(_montecarlo_chunk, ranges, args=args, kw=kw, pure=True)
        parts = client.gather(futures)
        keys = parts[0].keys()
        merged = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in keys}
        order = np.lexsort((merged["trial"], merged["cell"]))
        result = {k: (v[order] if isinstance(v, np.ndarray) else v) for k, v in merged.items()}
    if out is not None:
        _starcal.write_montecarlo(os.fspath(out), result, int(frames), int(seed))
    return result


def _montecarlo_stream(args, kw, chunk, threads, client, out):
    """``montecarlo(collect=False)``: pieces of (one cell, a trial range) in the order of the
    grid (noise, stars, temperature range, model, the last fastest, as ``starcal montecarlo``)
    and of the trials; a one-cell grid draws the same trials as the cell in the full grid (a
    trial's stream depends on its cell's settings, not on its index)."""
    noise, stars, temps, models = args
    trials = kw["trials"]
    pieces = [(([n], [s], [t], [m]), (a, min(a + chunk, trials)))
              for n, s, t, m in itertools.product(noise, stars, temps, models)
              for a in range(0, trials, chunk)]
    writer = _starcal.MontecarloWriter(out, kw["frames"], kw["seed"])
    if client is None:
        for cell, rng in pieces:
            writer.write(_starcal.montecarlo(*cell, threads=threads, trial_range=rng, **kw))
    else:
        window = 2 * max(1, len(client.scheduler_info().get("workers", {}))) + 2
        todo = iter(pieces)
        flight = collections.deque()
        for cell, rng in itertools.islice(todo, window):
            flight.append(client.submit(_montecarlo_chunk, rng, cell, kw, pure=False))
        while flight:
            part = flight.popleft().result()
            writer.write(part)
            del part
            nxt = next(todo, None)
            if nxt is not None:
                flight.append(client.submit(_montecarlo_chunk, nxt[1], nxt[0], kw, pure=False))
    return {"path": out, "trials": writer.close()}


def _montecarlo_chunk(trial_range, args, kw):
    """One chunk of trials of the grid ``args`` (one cell of it when streaming) on a worker
    (single-threaded there; the cluster parallelises)."""
    return _starcal.montecarlo(*args, threads=1, trial_range=tuple(trial_range), **kw)
