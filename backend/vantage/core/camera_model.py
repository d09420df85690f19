"""The camera model every part of Vantage exchanges: pinhole intrinsics, OpenCV distortion, extrinsics.

Pixel coordinates: OpenCV's, the centre of the top-left pixel is (0, 0). Distortion coefficients in
OpenCV order k1 k2 p1 p2 k3 [k4 k5 k6]. Per-view extrinsics are cam_from_board (X_cam = R·X_board + t)
with t in mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from vantage.errors import InvalidInputError

#: Widest (and highest) image a model may describe, px: larger than any sensor, and far inside the database's
#: 32-bit integers.
MAX_IMAGE_SIDE_PX = 100_000

DistortionModel = Literal["k1k2", "k1k2p1p2", "k1k2p1p2k3", "rational"]
#: Length of the stored coefficient vector per model (OpenCV accepts 5 and 8).
DIST_LENGTH: dict[str, int] = {"k1k2": 5, "k1k2p1p2": 5, "k1k2p1p2k3": 5, "rational": 8}
#: Indices of coefficients each model leaves free; the others are stored as exact zeros.
DIST_FREE: dict[str, tuple[int, ...]] = {
    "k1k2": (0, 1),
    "k1k2p1p2": (0, 1, 2, 3),
    "k1k2p1p2k3": (0, 1, 2, 3, 4),
    "rational": tuple(range(8)),
}


@dataclass
class ViewPose:
    """cam_from_board of one view: `rvec` (3,) radians, `tvec_mm` (3,) mm; `name` is the stop id."""

    name: str
    rvec: NDArray[np.float64]
    tvec_mm: NDArray[np.float64]
    rms_px: float | None = None


@dataclass
class CameraModel:
    """Pinhole + OpenCV distortion; `image_size` is (width, height) in px."""

    fx: float
    fy: float
    cx: float
    cy: float
    dist: NDArray[np.float64]
    dist_model: DistortionModel
    image_size: tuple[int, int]
    skew: float = 0.0
    rms_px: float | None = None
    views: list[ViewPose] = field(default_factory=list)
    #: ROS camera_info's rectification R (3×3) and projection P (3×4, px) and camera name, carried
    #: between ROS files; None = not given (then R = I and P = [K | 0], a camera rectified to itself).
    rectification: NDArray[np.float64] | None = None
    projection: NDArray[np.float64] | None = None
    camera_name: str | None = None

    def __post_init__(self) -> None:
        self.dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if self.dist_model not in DIST_LENGTH:
            raise InvalidInputError(
                f"distortion model {self.dist_model!r} is not one of {sorted(DIST_LENGTH)}"
            )
        n = DIST_LENGTH[self.dist_model]
        if self.dist.size < n:
            self.dist = np.concatenate([self.dist, np.zeros(n - self.dist.size)])
        if self.dist.size != n:
            raise InvalidInputError(
                f"distortion model {self.dist_model} takes {n} coefficients, got {self.dist.size}"
            )
        values = [self.fx, self.fy, self.cx, self.cy, self.skew, *self.dist]
        if not np.all(np.isfinite(values)):
            raise InvalidInputError("camera model contains NaN or inf")
        if self.fx <= 0 or self.fy <= 0:
            raise InvalidInputError(f"focal lengths must be positive px, got fx={self.fx}, fy={self.fy}")
        w, h = self.image_size
        if w <= 0 or h <= 0:
            raise InvalidInputError(f"image size must be positive, got {w}×{h}")
        if w > MAX_IMAGE_SIDE_PX or h > MAX_IMAGE_SIDE_PX:
            raise InvalidInputError(f"image size {w}×{h} px is over {MAX_IMAGE_SIDE_PX} px a side")
        self.image_size = (int(w), int(h))
        for name, shape in (("rectification", (3, 3)), ("projection", (3, 4))):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value, dtype=np.float64)
                if value.shape != shape or not np.all(np.isfinite(value)):
                    raise InvalidInputError(f"{name} matrix must be finite {shape[0]}×{shape[1]}, got {value.shape}")
                setattr(self, name, value)

    def rectification_or_identity(self) -> NDArray[np.float64]:
        """R (3×3) of a rectified image: the given one, else I."""
        return np.eye(3) if self.rectification is None else self.rectification

    def projection_or_own(self) -> NDArray[np.float64]:
        """P (3×4, px) of a rectified image: the given one, else [K | 0]."""
        return np.hstack([self.K, np.zeros((3, 1))]) if self.projection is None else self.projection

    @property
    def K(self) -> NDArray[np.float64]:
        """3×3 camera matrix, px."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
