"""The result of one camera location, in one typed shape every layer derives from.

A location's result is its camera model (from its own images or an imported calibration), every stop it
saw (`ViewResult`: detected or not, excluded or not, the board pose and what it implies) and the
location's ΔY (paper eq. 2) with its uncertainty. The store maps it to and from its rows
(`vantage.store.results`), the analysis produces it, the report, the viewer and the CLI read it.

Frames and units (README "Conventions"): pixels are OpenCV's (centre of the top-left pixel at (0, 0));
a view's pose is `cam_from_board`, X_cam = R(rvec)·X_board + tvec, with `rvec` a Rodrigues vector in
radians and `tvec_mm` in mm, in the OpenCV camera frame (x right, y down, z forward); the board frame is
OpenCV's object-point frame (origin at the first inner corner, z = 0 on the board).

Results are frozen: a step that changes one (the shared intrinsics re-posing every view, the σ of the
detection error) returns a new one (`dataclasses.replace`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vantage.core.camera_model import CameraModel
from vantage.core.resampling import IntrinsicsReplicates
from vantage.core.rotation import matrix_from_rvec

FloatArray = NDArray[np.float64]
#: Where a location's camera model came from: its own board images, or an imported calibration file.
ResultSource = Literal["images", "imported"]


def same(a: object, b: object) -> bool:
    """Deep equality of result values: arrays by shape and exact value, dataclasses field by field (only the
    fields that take part in comparison), mappings and sequences element-wise."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        return a.shape == b.shape and bool(np.array_equal(a, b))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        if type(a) is not type(b):
            return False
        return all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a) if f.compare)
    if isinstance(a, Mapping):
        return isinstance(b, Mapping) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@dataclass(frozen=True, eq=False)
class ViewResult:
    """One robot stop seen from one location.

    `detected`: the board was found (else `failure_reason` says why); `excluded`: left out of the
    calibration by the user. The pose and everything after it are None for a view without one:

    * `corners_px` (cols·rows, 2) px: the detected inner corners in canonical order (None for views of
      an imported calibration, which brings poses only);
    * `rvec` (3,) rad and `tvec_mm` (3,) mm: cam_from_board (module docstring);
    * `rms_px`: the view's reprojection RMS, px; `residuals_px` (cols·rows, 2) px: reprojected − detected;
    * `corners_cam_mm` (4, 3) mm: the labelled corners p1…p4 in the camera frame (README "Conventions");
    * `delta_y_mm`: Δy of the view (paper eq. 1), `(y_p1 + y_p2) − (y_p3 + y_p4)` in camera y, mm.
    """

    stop: str
    detected: bool = True
    failure_reason: str | None = None
    excluded: bool = False
    corners_px: FloatArray | None = None
    rvec: FloatArray | None = None
    tvec_mm: FloatArray | None = None
    rms_px: float | None = None
    residuals_px: FloatArray | None = None
    corners_cam_mm: FloatArray | None = None
    delta_y_mm: float | None = None

    def __eq__(self, other: object) -> bool:  # arrays inside, so also not hashable
        return same(self, other)

    @property
    def posed(self) -> bool:
        """Detected, not excluded and with a board pose: a view ΔY and the registration use."""
        return self.detected and not self.excluded and self.rvec is not None and self.tvec_mm is not None

    @property
    def cam_from_board(self) -> FloatArray:
        """(4, 4) homogeneous cam_from_board, translation in mm; ValueError for a view without a pose."""
        if self.rvec is None or self.tvec_mm is None:
            raise ValueError(f"stop {self.stop!r} has no board pose")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = matrix_from_rvec(self.rvec), np.asarray(self.tvec_mm, dtype=np.float64).reshape(3)
        return T


@dataclass(frozen=True, eq=False)
class LocationResult:
    """The analysed result of one camera location.

    `image_size` (width, height) px; `model` the camera model ΔY and the poses were computed with (its
    `views` are the posed views' cam_from_board); `source` where the model came from (`source_format`:
    the imported file's format); `views` every stop, sorted by stop id.

    `std`: the analytic 1σ of the model's parameters (fx, fy, cx, cy px, distortion coefficients);
    `verdict`: the quality verdict (`vantage.core.quality`, as JSON: checks, warnings, notes).
    `delta_y_sum_mm`, `delta_y_mean_mm`: ΔY of the location (paper eq. 2) as the sum and the mean of
    the posed views' Δy, mm, over `n_views` views. `uncertainty`: σ(ΔY), σ of the detection error,
    the resampled intrinsics σ, the intrinsics mode and the consistency check (JSON).
    `replicates`: the jackknife of the location's own calibration (None: resampling off, too few
    views, or a result read back from the store, which keeps only its σ). `own_solve_digest`: the digest of
    the inputs of the location's own calibration (`vantage.services.solve_digest`; None: not computed, or
    an imported calibration), kept through every stage after it, so a re-solve can tell a stored own solve
    whose inputs did not change.
    """

    label: str
    image_size: tuple[int, int]
    model: CameraModel
    source: ResultSource
    views: tuple[ViewResult, ...]
    delta_y_sum_mm: float
    delta_y_mean_mm: float
    n_views: int
    std: Mapping[str, Any] = field(default_factory=dict)
    verdict: Mapping[str, Any] = field(default_factory=dict)
    source_format: str | None = None
    uncertainty: Mapping[str, Any] = field(default_factory=dict)
    replicates: IntrinsicsReplicates | None = field(default=None, repr=False, compare=False)
    own_solve_digest: str | None = field(default=None, compare=False)

    def __eq__(self, other: object) -> bool:  # arrays inside, so also not hashable
        return same(self, other)

    def used_views(self) -> list[ViewResult]:
        """The posed views (detected, not excluded, with a pose), in stop order."""
        return [v for v in self.views if v.posed]

    def view(self, stop: str) -> ViewResult:
        """The view of `stop`; KeyError naming the location when it has none."""
        for v in self.views:
            if v.stop == stop:
                return v
        raise KeyError(f"location {self.label} has no view of stop {stop!r}")

    def with_uncertainty(self, **entries: Any) -> LocationResult:
        """This result with `entries` added to (or replacing those of) its `uncertainty`."""
        return dataclasses.replace(self, uncertainty={**self.uncertainty, **entries})
