"""The joint adjustment's inputs and results (`vantage.core.joint_adjustment`, which explains the model): which
parameter blocks are free, the robot's repeatability, one location's observations and its adjusted numbers, the
whole result, and the rigid-transform helpers they share. Frames and units: image px, board and base frames mm,
camera frame OpenCV's; rotation perturbations rad in the transform's target frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vantage.core.joint_tracker import TrackerAdjusted
from vantage.errors import InvalidInputError

F64 = NDArray[np.float64]
Mat4 = NDArray[np.float64]
#: Scale of the soft-L1 loss, px: corner residuals well below it count fully, far beyond it as |r|.
F_SCALE_PX = 1.0
#: Floor of the corner σ that weighs the robot's priors, px (noise-free corners would make them weightless).
MIN_CORNER_SIGMA_PX = 0.01


@dataclass(frozen=True)
class Blocks:
    """Which parameter blocks are adjusted (mrcal's problem selections); a block off is held at its start.

    `skew` frees γ (with `intrinsics`); `distortion` frees the coefficients `dist_model` leaves free."""

    intrinsics: bool = True
    distortion: bool = True
    skew: bool = False
    poses: bool = True
    hand_eye: bool = True


@dataclass(frozen=True)
class RobotSigma:
    """The robot's repeatability, to adjust each reported flange pose as a measurement: σ per axis of position
    (mm, base frame) and orientation (deg), and the corner noise σ per image axis (px) that weighs the two."""

    position_mm: float
    rotation_deg: float
    corner_px: float

    def __post_init__(self) -> None:
        if not (self.position_mm > 0 and self.rotation_deg > 0 and self.corner_px > 0):
            raise InvalidInputError(f"robot and corner σ must be positive, got {self.position_mm} mm, "
                                    f"{self.rotation_deg} deg, {self.corner_px} px")


@dataclass
class LocationData:
    """One location's observations and start.

    `stops` (n,) ids; `image_points_px` per stop (n_i, 2) px; `corner_ids` per stop (n_i,) indices into the
    object points; `weights` per stop (n_i,) or None (all 1); `cam_from_board` (n, 4, 4) mm the start poses
    (the sequential path's); `base_from_flange` (n, 4, 4) mm the robot's reported poses (either mount) or None
    (no chain); `base_from_cam` (4, 4) mm the camera transform's start (needed with `base_from_flange`):
    base_from_cam eye-to-hand, flange_from_cam eye-in-hand."""

    label: str
    stops: tuple[str, ...]
    image_points_px: list[F64]
    corner_ids: list[NDArray[np.int64]]
    cam_from_board: F64
    weights: list[F64] | None = None
    base_from_flange: F64 | None = None
    base_from_cam: Mat4 | None = None


@dataclass
class LocationAdjusted:
    """One location after the adjustment: intrinsics (13,) and σ (13,) (None = held), view poses cam_from_board
    (n, 4, 4) mm, the camera's transform (4, 4) mm (base_from_cam eye-to-hand, flange_from_cam eye-in-hand) with
    σ of its rotation (3,) deg and translation (3,) mm in its target frame, RMS px."""

    label: str
    intrinsics: F64
    std_intrinsics: F64
    cam_from_board: F64
    rms_px: float
    base_from_cam: Mat4 | None = None
    sd_base_from_cam_rotation_deg: F64 | None = None
    sd_base_from_cam_translation_mm: F64 | None = None


@dataclass
class JointResult:
    """The adjustment: per location results, the shared board transform (4, 4) mm with σ (deg, mm) —
    flange_from_board eye-to-hand, base_from_board eye-in-hand (`mount`; `FRAMES[mount]`) —, the overall
    RMS px, s (px, the residuals' own scale), `source` ("joint" or "sequential": which one produced the
    numbers, the sequential start being the fallback), the covariance of the free parameters with their names,
    seconds, and warnings."""

    locations: list[LocationAdjusted]
    source: Literal["joint", "sequential"]
    rms_px: float
    sigma_px: float
    flange_from_board: Mat4 | None = None
    sd_flange_from_board_rotation_deg: F64 | None = None
    sd_flange_from_board_translation_mm: F64 | None = None
    covariance: F64 | None = None
    parameter_names: list[str] = field(default_factory=list)
    seconds: float = 0.0
    nfev: int = 0
    warnings: list[str] = field(default_factory=list)
    mount: str = "eye_to_hand"
    #: one intrinsics set for every location (else one per location)
    shared: bool = True
    #: parameter block → its columns in `covariance` ("intrinsics/s", "base_from_cam/k", "flange_from_board",
    #: "poses/k", "robot"), and the indices into the 13-vector of the intrinsics that were free
    slices: dict[str, slice] = field(default_factory=dict)
    free_intrinsics: list[int] = field(default_factory=list)
    #: with `RobotSigma`: the stop ids of the flange corrections (the "robot" block's order) and the corrections
    #: (len(robot_stops), 6) = (ω rad, δt mm), base frame: corrected = Rod(ω)·R, t + δt of the reported pose
    robot_stops: list[str] = field(default_factory=list)
    robot_correction: F64 | None = None
    #: with tracker readings (eye-to-hand): tracker_from_base and the SMR point (`vantage.core.joint_tracker`)
    tracker: TrackerAdjusted | None = None


def invert_rigid(T: F64) -> F64:
    """The inverse of rigid transforms T (…, 4, 4) mm."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def perturbed(T0: F64, p: F64) -> F64:
    """T0 (…, 4, 4) with rotation Rod(ω)·R₀ and translation t₀ + δt, p (…, 6) = (ω rad, δt mm)."""
    p = p.reshape(-1, 6)
    T = np.array(T0, dtype=np.float64).reshape(-1, 4, 4).copy()
    T[:, :3, :3] = Rotation.from_rotvec(p[:, :3]).as_matrix() @ T[:, :3, :3]
    T[:, :3, 3] += p[:, 3:]
    return T
