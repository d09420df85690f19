"""One camera across locations: a joint calibration, poses under a given model, and the consistency check.

The camera is one physical device moved along the rail, so its intrinsics are one unknown. `joint_calibrate`
solves Zhang/Levenberg–Marquardt once over the views of every location — one K and distortion, one pose
per view — which constrains the model far better than a location's own views (the robot's stops cover
the image centre only). `poses_under_model` poses views with a fixed model (an intrinsics file or a
dedicated intrinsics image set): `solvePnP`, then LM refinement. `consistency` compares a location's own
intrinsics with the shared ones, in units of their combined σ, to catch a focus or zoom change.

Frames and units: image points px (OpenCV pixel centres), object points board frame mm, poses
cam_from_board (rvec rad, tvec mm), intrinsics px.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions, CalibrationResult, ViewCorrespondence, calibrate
from vantage.core.reposing import project_pose
from vantage.core.resampling import pose_std, solve_pose
from vantage.errors import InvalidInputError

MODES = ("per_location", "shared", "file")
#: Separator of location and stop in a joint solve's view names (location labels cannot contain it).
SEP = "/"
#: A location whose intrinsics differ from the shared ones by more than this many combined σ is flagged.
CONSISTENCY_SIGMAS = 3.0
_KEYS = ("fx", "fy", "cx", "cy")


def joint_calibrate(views_by_location: Mapping[str, Sequence[ViewCorrespondence]], image_size: tuple[int, int],
                    options: CalibrationOptions | None = None, board: Board | None = None,
                    workers: int = 1) -> CalibrationResult:
    """One calibration over the views of all locations (label → its used views); view names in the result
    are `label/stop`. Solved by the sparse Levenberg–Marquardt (`calibrate`'s `sparse`: the pose blocks
    eliminated, O(views) a step; OpenCV's minimum to ≈ 1e-9 of K). Raises `InvalidInputError` for a label holding
    the separator, `CalibrationError` as `calibrate` does (`workers`: its threads, the same result)."""
    joined: list[ViewCorrespondence] = []
    for label, views in views_by_location.items():
        if SEP in label:
            raise InvalidInputError(f"location label {label!r} contains {SEP!r}")
        joined += [ViewCorrespondence(f"{label}{SEP}{v.name}", v.image_points_px, v.object_points_mm) for v in views]
    return calibrate(joined, image_size, options, board=board, workers=workers, sparse=True)


def split_views(result: CalibrationResult, label: str) -> list[tuple[str, NDArray[np.float64], NDArray[np.float64]]]:
    """(stop, rvec rad, tvec mm) of `label`'s views in a joint result, in the result's order."""
    prefix = f"{label}{SEP}"
    return [(v.name[len(prefix):], v.rvec, v.tvec_mm) for v in result.views if v.name.startswith(prefix)]


@dataclass(frozen=True)
class PosedView:
    """A view posed under a fixed camera model: cam_from_board (rvec rad, tvec mm), RMS px, residuals (n, 2) px."""

    name: str
    rvec: NDArray[np.float64]
    tvec_mm: NDArray[np.float64]
    rms_px: float
    residuals_px: NDArray[np.float64]


def poses_under_model(views: Sequence[ViewCorrespondence], K: NDArray[np.float64],
                      dist: NDArray[np.float64]) -> list[PosedView]:
    """Each view's pose with the camera model `K` (3×3 px), `dist` (OpenCV order) held fixed."""
    out = []
    for v in views:
        r, t = solve_pose(v, K, dist)
        proj, _ = project_pose(v.object_points_mm, r, t, K, dist)  # K[0, 1] honoured
        resid = v.image_points_px - proj
        _, rms = pose_std(v, K, dist, r, t)
        out.append(PosedView(v.name, r, t, rms, resid))
    return out


@dataclass(frozen=True)
class Consistency:
    """A location's own intrinsics against the shared ones: `z` per parameter = |own − shared| / √(σ_own² +
    σ_shared²) (None where a σ is unknown or the parameter fixed), `worst` the largest, `flagged` when it is
    above `CONSISTENCY_SIGMAS`."""

    label: str
    own: dict[str, float]
    shared: dict[str, float]
    z: dict[str, float | None]
    worst_key: str | None
    worst_z: float | None
    flagged: bool

    def as_dict(self) -> dict[str, object]:
        return {"label": self.label, "own": self.own, "shared": self.shared, "z": self.z,
                "worst": self.worst_key, "worst_z": self.worst_z, "flagged": self.flagged,
                "limit_sigmas": CONSISTENCY_SIGMAS, "message": self.message()}

    def message(self) -> str:
        if self.worst_key is None:
            return f"{self.label}: no σ to compare its intrinsics with the shared ones"
        k = self.worst_key
        text = (f"{self.label}: own {k} = {self.own[k]:.1f} px vs shared {self.shared[k]:.1f} px, "
                f"{self.worst_z:.1f}σ")
        return text + (" — focus or zoom changed here?" if self.flagged else " (consistent)")


def consistency(label: str, own: Mapping[str, float], own_std: Mapping[str, float | None],
                shared: Mapping[str, float], shared_std: Mapping[str, float | None]) -> Consistency:
    """Compare fx, fy, cx, cy (px) of one location with the shared model; σ in px. An unknown own σ (None)
    leaves that parameter unchecked; an unknown shared σ (a file without one) counts as exact (0)."""
    z: dict[str, float | None] = {}
    for k in _KEYS:
        a, b = own_std.get(k), shared_std.get(k)
        b = 0.0 if b is None else b
        if a is None or not (math.isfinite(a) and math.isfinite(b)) or a + b <= 0:
            z[k] = None
            continue
        z[k] = abs(float(own[k]) - float(shared[k])) / math.hypot(a, b)
    known = {k: v for k, v in z.items() if v is not None}
    worst = max(known, key=lambda k: known[k]) if known else None
    wz = known[worst] if worst else None
    return Consistency(label, {k: float(own[k]) for k in _KEYS}, {k: float(shared[k]) for k in _KEYS}, z, worst,
                       wz, bool(wz is not None and wz > CONSISTENCY_SIGMAS))
