"""The laser tracker in the joint adjustment (`vantage.core.joint_adjustment`): tracker_from_base and the SMR point
as unknowns beside the hand-eye chain (eye-to-hand).

The tracker reads the SMR (spherically mounted retroreflector) fixed to the board at every stop. In the chain the
board is carried by the flange, so the reading of stop i is predicted as

    p_i = tracker_from_base · F̃_i · flange_from_board · s

with F̃_i the stop's reported base_from_flange (corrected by the robot's prior where the adjustment corrects it),
s the SMR point in the board frame (mm; its start the board centre, the point the sequential registration
assumes), tracker_from_base = (Rod(ω)·R₀, t₀ + δt) (ω rad in the tracker frame, δt mm). Residual of a reading:
(predicted − read) · corner_px / σ_tracker per axis, so it counts in px of corner noise as the robot's priors do and
the covariance's one scale s² covers corners, priors and readings alike.

Observability (`observability`): the readings determine tracker_from_base only when the SMR points span a plane
(collinear stops leave the rotation about their line free), and the SMR offset only when the board turns between
stops (a constant orientation makes the offset indistinguishable from a translation of tracker_from_base). Both are
read from the normalised singular values of the readings' Jacobian with respect to those 9 unknowns at the start:
rotation columns times the points' RMS radius about their centroid (mm per rad) so every column is mm per mm. The
smallest over the largest below `MIN_SINGULAR_RATIO` means the readings cannot determine them; the adjustment
then leaves the tracker out and the sequential registration's numbers stand, with the reason as a warning.

Frames and units: tracker frame and robot base frame mm, board frame mm (OpenCV object points), rotations rad.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vantage.core.registration import COLLINEAR_RATIO, kabsch
from vantage.errors import InvalidInputError

F64 = NDArray[np.float64]
#: Smallest normalised singular value (over the largest) of the readings' Jacobian that still determines
#: tracker_from_base and the SMR point (registration's own collinearity ratio).
MIN_SINGULAR_RATIO = COLLINEAR_RATIO
#: Fewest readings the tracker block needs (9 unknowns, 3 residuals each, and a plane to span).
MIN_READINGS = 4
AXES = ("ωx", "ωy", "ωz", "x", "y", "z")
#: The readings' σ per axis the adjustment assumes, mm (a laser tracker's few-metre figure; the simulator's default).
TRACKER_SIGMA_MM = 0.02


@dataclass
class TrackerData:
    """The tracker's readings in the adjustment.

    `stops` (n,) ids; `points_mm` (n, 3) the SMR read at each, tracker frame mm; `base_from_flange` (n, 4, 4) mm the
    robot's reported flange pose of each stop; `sigma_mm` the readings' σ per axis (mm); `corner_px` the corners' σ
    (px) the readings are weighed against; `smr_board0_mm` (3,) the SMR start in the board frame (mm; the board
    centre); `tracker_from_base0` (4, 4) mm the start, or None (`start_transform` of the chain's start)."""

    stops: tuple[str, ...]
    points_mm: F64
    base_from_flange: F64
    sigma_mm: float
    corner_px: float
    smr_board0_mm: F64
    tracker_from_base0: F64 | None = None

    def __post_init__(self) -> None:
        n = len(self.stops)
        if np.shape(self.points_mm) != (n, 3) or np.shape(self.base_from_flange) != (n, 4, 4):
            raise InvalidInputError(f"tracker: {n} stops with readings of shape {np.shape(self.points_mm)} and "
                                    f"flange poses of shape {np.shape(self.base_from_flange)}")
        if not (self.sigma_mm > 0 and self.corner_px > 0):
            raise InvalidInputError(f"tracker and corner σ must be positive, got {self.sigma_mm} mm, "
                                    f"{self.corner_px} px")
        if n < MIN_READINGS:
            raise InvalidInputError(f"the tracker block needs at least {MIN_READINGS} readings of chained stops, "
                                    f"got {n}")


@dataclass
class TrackerAdjusted:
    """The tracker block after the adjustment. `source` "joint" (its numbers from the adjustment) or "sequential"
    (the tracker was left out: `message` says why; the sequential registration's numbers stand). With "joint":
    tracker_from_base (4, 4) mm, σ of its rotation (3,) deg and translation (3,) mm (tracker frame), σ of the
    predicted SMR positions (RMS over the stops of √trace of their 3×3 covariance, mm), the SMR point (3,) board
    frame mm and its σ (3,) mm, and the residuals (n, 3) mm (predicted − read, tracker frame). Always: the
    normalised singular values of the observability check (`observability`) and the σ the readings were given."""

    source: Literal["joint", "sequential"]
    stops: list[str]
    sigma_mm: float
    singular_ratios: list[float]
    message: str | None = None
    tracker_from_base: F64 | None = None
    sd_rotation_deg: F64 | None = None
    sd_translation_mm: F64 | None = None
    sd_at_points_mm: float | None = None
    smr_board_mm: F64 | None = None
    sd_smr_mm: F64 | None = None
    residuals_mm: F64 | None = None
    warnings: list[str] = field(default_factory=list)


def smr_points(tracker_from_base: F64, base_from_flange: F64, flange_from_board: F64, smr_board_mm: F64) -> F64:
    """(…, n, 3) predicted readings, tracker frame mm: tracker_from_base (…, 4, 4) · base_from_flange (…, n, 4, 4) ·
    flange_from_board (…, 4, 4) · s, s (…, 3) the SMR point in the board frame, mm (leading axes broadcast)."""
    s = np.concatenate([np.asarray(smr_board_mm, dtype=np.float64), np.ones(np.shape(smr_board_mm)[:-1] + (1,))],
                       axis=-1)
    q = np.asarray(flange_from_board) @ s[..., None]  # (…, 4, 1), flange frame
    p: F64 = (np.asarray(tracker_from_base)[..., None, :, :] @ np.asarray(base_from_flange) @ q[..., None, :, :])
    return p[..., :3, 0]


def start_transform(base_from_flange: F64, flange_from_board: F64, smr_board_mm: F64, points_mm: F64) -> F64:
    """tracker_from_base (4, 4) mm by Kabsch from the chain's SMR points (base frame, `smr_points` with the identity)
    to the readings `points_mm` (n, 3) tracker frame: the sequential registration, the adjustment's start."""
    q = smr_points(np.eye(4), base_from_flange, flange_from_board, smr_board_mm)
    R, t = kabsch(q, np.asarray(points_mm, dtype=np.float64))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def perturbed_transform(T0: F64, p: F64) -> F64:
    """T0 (4, 4) with rotation Rod(ω)·R₀ and translation t₀ + δt; p (…, 6) = (ω rad, δt mm) → (…, 4, 4)."""
    p = np.asarray(p, dtype=np.float64)
    T = np.broadcast_to(np.asarray(T0, dtype=np.float64), p.shape[:-1] + (4, 4)).copy()
    T[..., :3, :3] = Rotation.from_rotvec(p[..., :3].reshape(-1, 3)).as_matrix().reshape(p.shape[:-1] + (3, 3)) \
        @ T[..., :3, :3]
    T[..., :3, 3] += p[..., 3:]
    return T


def observability(data: TrackerData, flange_from_board: F64, tracker_from_base: F64) -> tuple[F64, str | None]:
    """(normalised singular values (9,) largest first, None or a sentence naming what the readings cannot
    determine) of the readings' Jacobian w.r.t. (ω, δt of tracker_from_base, δs of the SMR point) at the given
    chain (module docstring). Frames and units as `smr_points`."""
    p = smr_points(tracker_from_base, data.base_from_flange, flange_from_board, data.smr_board0_mm)
    # the rotation taken about the points' centroid (the same freedom as about the tracker's origin, plus a
    # translation), so a null direction reads as the rotation or the offset it is
    lever = p - p.mean(axis=0)
    radius = max(float(np.sqrt(np.mean(np.sum(lever**2, axis=1)))), 1e-9)
    n = len(p)
    J = np.zeros((n, 3, 9))
    skew = np.zeros((n, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -lever[:, 2], lever[:, 1], -lever[:, 0]
    skew -= np.swapaxes(skew, 1, 2)
    J[:, :, :3] = -skew / radius  # ∂(Rod(ω)·v)/∂ω = −[v]×, per radius mm
    J[:, :, 3:6] = np.eye(3)
    R_board = tracker_from_base[:3, :3] @ data.base_from_flange[:, :3, :3] @ flange_from_board[:3, :3]
    J[:, :, 6:] = R_board
    _, sv, Vt = np.linalg.svd(J.reshape(3 * n, 9), full_matrices=False)
    ratios = sv / sv[0]
    if ratios[-1] >= MIN_SINGULAR_RATIO:
        return ratios, None
    v = Vt[-1]
    rotation = float(np.linalg.norm(v[:3]))
    what = (f"the rotation of tracker_from_base about {np.round(v[:3] / rotation, 3).tolist()} (tracker frame) "
            "through the SMR points: the stops are (nearly) collinear, and a rotation about their line moves no "
            "reading" if rotation > 0.5 else
            "the SMR point's offset on the board apart from a translation of tracker_from_base: the board keeps "
            "(nearly) one orientation between the stops")
    return ratios, (f"the tracker readings cannot determine {what} (normalised singular values down to "
                    f"{ratios[-1]:.2g}, below {MIN_SINGULAR_RATIO:g}); the joint adjustment leaves the tracker out "
                    "and the registration falls back to the sequential one")


def residuals(data: TrackerData, tracker_from_base: F64, base_from_flange: F64, flange_from_board: F64,
              smr_board_mm: F64) -> F64:
    """(3n,) weighted residuals (px of corner noise): (predicted − read) · corner_px / σ_tracker, tracker frame;
    `base_from_flange` (n, 4, 4) mm the (corrected) flange poses of the readings' stops."""
    p = smr_points(tracker_from_base, base_from_flange, flange_from_board, smr_board_mm)
    r: F64 = ((p - data.points_mm) * (data.corner_px / data.sigma_mm)).ravel()
    return r
