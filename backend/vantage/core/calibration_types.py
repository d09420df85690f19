"""The calibration's types: what the solver may vary, one view's input and solved pose, and the result.

Frames and units as `vantage.core.calibration`: image points px, object points board frame mm, poses
cam_from_board (rvec rad, tvec mm). Kept apart so that the solvers (`calibration`, `skew_refinement`) both
build results without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.camera_model import DIST_FREE, DIST_LENGTH, CameraModel, DistortionModel, ViewPose
from vantage.errors import InvalidInputError

#: Names of OpenCV's stdDeviationsIntrinsics entries, in its order.
_STD_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


@dataclass(frozen=True)
class CalibrationOptions:
    """What the solver may vary. `dist_model` per `camera_model.DIST_FREE`.

    `fix_aspect_ratio` keeps fx = fy; `fix_principal_point` keeps (cx, cy) at OpenCV's initial image
    centre ((w − 1)/2, (h − 1)/2) px; `zero_tangential` forces p1 = p2 = 0 whatever the model.
    """

    dist_model: DistortionModel = "k1k2p1p2k3"
    fix_aspect_ratio: bool = False
    fix_principal_point: bool = False
    zero_tangential: bool = False
    #: Estimate Zhang's skew γ = K[0, 1] (px): OpenCV's solve, then `vantage.core.skew_refinement`.
    skew: bool = False
    #: The model chosen by the data: with `dist_model` k1k2p1p2k3, a k3 whose σ exceeds |k3| is dropped and
    #: the views re-solved with k1k2p1p2 (`vantage.core.calibration.calibrate`); the result's options then
    #: name the model solved, with this False.
    drop_undetermined_k3: bool = False

    def __post_init__(self) -> None:
        if self.dist_model not in DIST_LENGTH:
            raise InvalidInputError(f"distortion model {self.dist_model!r} is not one of {sorted(DIST_LENGTH)}")

    def cv_flags(self) -> int:
        free = set(DIST_FREE[self.dist_model])
        flags = cv2.CALIB_RATIONAL_MODEL if self.dist_model == "rational" else 0
        if 4 not in free:
            flags |= cv2.CALIB_FIX_K3
        if self.zero_tangential or not {2, 3} <= free:
            flags |= cv2.CALIB_ZERO_TANGENT_DIST
        if self.fix_aspect_ratio:
            flags |= cv2.CALIB_FIX_ASPECT_RATIO
        if self.fix_principal_point:
            flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
        return flags

    def fixed(self) -> set[str]:
        """Names of parameters this configuration holds fixed (their σ is reported as None)."""
        free = set(DIST_FREE[self.dist_model])
        if self.zero_tangential:
            free -= {2, 3}
        out = {_DIST_NAMES[i] for i in range(DIST_LENGTH[self.dist_model]) if i not in free}
        if self.fix_principal_point:
            out |= {"cx", "cy"}
        return out


@dataclass(frozen=True)
class ViewCorrespondence:
    """One view's input: `image_points_px` (n, 2) px and `object_points_mm` (n, 3) board frame, mm."""

    name: str
    image_points_px: NDArray[np.float64]
    object_points_mm: NDArray[np.float64]


@dataclass(frozen=True)
class ViewResult:
    """One solved view: pose cam_from_board (rvec rad, tvec mm) with σ, RMS px, residuals (n, 2) px."""

    name: str
    rvec: NDArray[np.float64]
    tvec_mm: NDArray[np.float64]
    std_rvec: NDArray[np.float64]
    std_tvec_mm: NDArray[np.float64]
    rms_px: float
    residuals_px: NDArray[np.float64]
    image_points_px: NDArray[np.float64]
    tilt_rad: float  # angle between the board normal and the line of sight to the board's centroid


@dataclass
class CalibrationResult:
    """Intrinsics (px), distortion (OpenCV order), σ of each parameter, views, and the inputs to re-solve.

    `std` maps parameter names (fx fy cx cy k1 …) to one standard deviation in the parameter's unit, or
    None when the parameter is fixed. `excluded` lists the names left out of this solve.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    skew: float
    dist: NDArray[np.float64]
    dist_model: DistortionModel
    image_size: tuple[int, int]
    rms_px: float
    std: dict[str, float | None]
    views: list[ViewResult]
    options: CalibrationOptions
    correspondences: list[ViewCorrespondence] = field(repr=False)
    excluded: list[str] = field(default_factory=list)
    board: Board | None = None
    seconds: float = 0.0
    #: (k3, σ_k3), unitless, of the k1k2p1p2k3 solve this k1k2p1p2 result replaced because σ_k3 > |k3|
    #: (`CalibrationOptions.drop_undetermined_k3`); None when the model was solved as asked.
    k3_dropped: tuple[float, float] | None = None

    @property
    def K(self) -> NDArray[np.float64]:
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def view(self, name: str) -> ViewResult:
        for v in self.views:
            if v.name == name:
                return v
        raise InvalidInputError(f"no view named {name!r}; views are {[v.name for v in self.views]}")

    def camera_model(self) -> CameraModel:
        """The shared CameraModel, with the board poses as ViewPose (tvec mm)."""
        return CameraModel(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy, dist=self.dist.copy(),
                           dist_model=self.dist_model, image_size=self.image_size, skew=self.skew,
                           rms_px=self.rms_px,
                           views=[ViewPose(v.name, v.rvec.copy(), v.tvec_mm.copy(), v.rms_px) for v in self.views])


def view_tilt(rvec: NDArray[np.float64], tvec: NDArray[np.float64], obj: NDArray[np.float64]) -> float:
    """Angle (rad) between the board normal and the line of sight to the centroid of `obj` (board frame, mm)
    for the pose cam_from_board (rvec rad, tvec mm)."""
    R = cv2.Rodrigues(rvec)[0]
    centre = R @ obj.mean(axis=0) + tvec
    cosang = abs(R[:, 2] @ centre) / max(np.linalg.norm(centre), 1e-12)
    return float(np.arccos(np.clip(cosang, 0.0, 1.0)))
