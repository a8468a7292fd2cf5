from dataclasses import dataclass
import os
from typing import Any, Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from ._starcal import Camera as Camera, Lens as Lens, StarcalError as StarcalError

__all__ = ["Camera", "Ekf", "Lens", "StarcalError", "fit_angle_model", "QuestResult", "QuestBatchResult", "CalibrationResult", "quest", "quest_batch", "qmethod", "attitude_covariance",
           "attitude_matrix", "ypr_deg", "calibrate", "calibrate_file", "simulate", "read_obs",
           "diagnose", "montecarlo", "plot_quiver", "plot_radial_profile", "plot_trend", "plot_effects"]

class QuestResult(NamedTuple):
    quaternion: np.ndarray
    lambda_max: float
    loss: float
    @property
    def matrix(self) -> np.ndarray: ...

@dataclass(frozen=True)
class CalibrationResult:
    camera: Camera
    params: Dict[str, float]
    sigma: Dict[str, float]
    free: List[str]
    correlation: np.ndarray
    covariance: np.ndarray
    frames: List[int]
    quaternions: np.ndarray
    attitude_sigma_arcsec: np.ndarray
    n_stars: List[int]
    before: Dict[str, float]
    after: Dict[str, float]
    sigma0_eq18_arcsec: float
    noise_px_estimate: float
    iterations: int
    converged: bool
    rejected: List[int]

def quest(body: np.ndarray, inertial: np.ndarray, weights: Optional[Sequence[float]] = ...) -> QuestResult: ...
@dataclass(frozen=True)
class QuestBatchResult:
    quaternion: np.ndarray
    lambda_max: np.ndarray
    loss: np.ndarray

def quest_batch(body: np.ndarray, inertial: np.ndarray, weights: Optional[np.ndarray] = ...) -> QuestBatchResult: ...
def qmethod(body: np.ndarray, inertial: np.ndarray, weights: Optional[Sequence[float]] = ...) -> np.ndarray: ...
def attitude_covariance(body: np.ndarray, sigma_rad: np.ndarray | float) -> np.ndarray: ...
def attitude_matrix(q: np.ndarray) -> np.ndarray: ...
def ypr_deg(q: np.ndarray) -> tuple: ...
def calibrate(frame: np.ndarray, x_px: np.ndarray, y_px: np.ndarray, ra_deg: np.ndarray, dec_deg: np.ndarray,
              camera: Camera, fix: Sequence[str] = ..., formulation: str = ..., solver: str = ...,
              temp_c: Optional[np.ndarray] = ..., free: Sequence[str] = ..., robust: bool = ...) -> CalibrationResult: ...
def calibrate_file(obs_path: str, camera_path: str, **kw: object) -> CalibrationResult: ...
def simulate(camera: Camera, n_frames: int = ..., n_stars: int = ..., mag_limit: float = ..., noise_px: float = ...,
             seed: Optional[int] = ..., epoch: float = ...) -> dict: ...
def read_obs(path: str) -> dict: ...
def fit_angle_model(alpha_rad: np.ndarray, beta_rad: np.ndarray, temp_c: np.ndarray, thermal: bool = ...) -> Tuple[np.ndarray, float]: ...

class Ekf:
    def __init__(self, camera: Camera, centroid_sigma_rad: float, p0_sigma: Optional[np.ndarray] = ...,
                 q_sigma: Optional[np.ndarray] = ..., form: str = ..., gate: float = ...) -> None: ...
    def update(self, frame: object, y_px: Optional[np.ndarray] = ..., ra_deg: Optional[np.ndarray] = ...,
               dec_deg: Optional[np.ndarray] = ..., temp_c: Optional[object] = ...) -> dict: ...
    def update_batch(self, frame: object, x_px: Optional[np.ndarray] = ..., y_px: Optional[np.ndarray] = ...,
                     ra_deg: Optional[np.ndarray] = ..., dec_deg: Optional[np.ndarray] = ...,
                     temp_c: Optional[object] = ...) -> dict: ...
    @property
    def x(self) -> np.ndarray: ...
    @property
    def sigma(self) -> np.ndarray: ...
    @property
    def covariance(self) -> np.ndarray: ...
    @property
    def frames(self) -> int: ...
    def camera(self) -> Camera: ...

def diagnose(obs: Union[str, os.PathLike[str], Mapping[str, Any]], camera: Union[str, os.PathLike[str], Camera],
             noise_px: Optional[float] = ..., free: Sequence[str] = ..., effects: Sequence[str] = ...,
             folds: int = ..., alpha: float = ..., threads: int = ..., report: Optional[str] = ...) -> Dict[str, Any]: ...
def plot_quiver(diag: Mapping[str, Any], which: str = ..., bins: int = ..., ax: Any = ...) -> Any: ...
def plot_radial_profile(diag: Mapping[str, Any], which: str = ..., bins: int = ..., ax: Any = ...) -> Any: ...
def plot_trend(diag: Mapping[str, Any], var: str = ..., which: str = ..., ax: Any = ...) -> Any: ...
def plot_effects(diag: Mapping[str, Any], ax: Any = ...) -> Any: ...
def montecarlo(noise_px: Sequence[float] = ..., stars: Sequence[int] = ..., temps: Sequence[Sequence[float]] = ...,
               models: Sequence[str] = ..., frames: int = ..., trials: int = ..., seed: int = ...,
               thermal_ppm_per_c: float = ..., threads: int = ..., client: Any = ..., chunk: int = ...,
               out: Optional[Union[str, "os.PathLike[str]"]] = ...) -> Dict[str, Any]: ...
