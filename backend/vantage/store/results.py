"""A location's result (`vantage.core.result.LocationResult`) to and from its rows: the one place they meet.

Rows: `camera_location` (ΔY, n_views, RMS, uncertainty), its `calibration` (the camera model, σ, verdict)
and its `view`s (pose, corners, residuals, Δy); a `registration` row back into the core's tracker
registration (`registration_of`). Units and frames stay those of the result (mm, px,
cam_from_board; README "Conventions"); arrays are stored as JSON lists of floats, which read back exactly.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np

from vantage.core import registration as reg_core
from vantage.core.camera_model import CameraModel, DistortionModel, ViewPose
from vantage.core.result import FloatArray, LocationResult, ViewResult
from vantage.core.rotation import matrix_from_zyx
from vantage.errors import InvalidInputError
from vantage.store.models import Calibration, CalibrationSource, CameraLocation, Registration, View


def _list(a: FloatArray | None) -> list[Any] | None:
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def _array(value: list[Any] | None, shape: tuple[int, ...]) -> FloatArray | None:
    return None if value is None else np.asarray(value, dtype=np.float64).reshape(shape)


def camera_model(cal: Calibration, views: list[ViewPose] | None = None) -> CameraModel:
    """The camera model of a calibration row (K px, OpenCV distortion, image size px), with `views`."""
    return CameraModel(fx=cal.fx, fy=cal.fy, cx=cal.cx, cy=cal.cy, skew=cal.skew,
                       dist=np.asarray(cal.dist, dtype=np.float64),
                       dist_model=cast(DistortionModel, cal.dist_model),  # CameraModel checks it
                       image_size=(cal.image_width, cal.image_height), rms_px=cal.rms_px, views=views or [])


def poses(views: tuple[ViewResult, ...] | list[ViewResult]) -> list[ViewPose]:
    """cam_from_board (rvec rad, tvec mm) of the posed views, for a `CameraModel`."""
    return [ViewPose(v.stop, v.rvec, v.tvec_mm, v.rms_px) for v in views
            if v.detected and not v.excluded and v.rvec is not None and v.tvec_mm is not None]


def view_result(row: View) -> ViewResult:
    """The `ViewResult` of one view row."""
    return ViewResult(
        stop=row.stop_id, detected=row.detected, failure_reason=row.failure_reason, excluded=row.excluded,
        corners_px=_array(row.corners_px, (-1, 2)), rvec=_array(row.rvec, (3,)), tvec_mm=_array(row.tvec_mm, (3,)),
        rms_px=row.rms_px, residuals_px=_array(row.residuals_px, (-1, 2)),
        corners_cam_mm=_array(row.corners_cam_mm, (4, 3)), dy_mm=row.dy_mm,
    )


def stored_model(location: CameraLocation) -> CameraModel:
    """The stored calibration of `location` with the cam_from_board (mm) of its posed views."""
    cal = location.calibration
    if cal is None:
        raise InvalidInputError(f"location {location.label} has no calibration yet")
    return camera_model(cal, poses([view_result(v) for v in location.views]))


def location_result(location: CameraLocation) -> LocationResult:
    """The `LocationResult` the rows of `location` hold (no images needed). Its `replicates` are None: the
    store keeps the jackknife's σ (in `uncertainty`), not its replicates."""
    cal = location.calibration
    if cal is None:
        raise InvalidInputError(f"location {location.label} has no calibration yet")
    views = tuple(sorted((view_result(v) for v in location.views), key=lambda v: v.stop))
    model = camera_model(cal, poses(views))
    return LocationResult(
        label=location.label, image_size=(cal.image_width, cal.image_height), model=model,
        source="images" if cal.source == CalibrationSource.IMAGES else "imported", views=views,
        delta_y_sum_mm=location.delta_y_sum_mm or 0.0, delta_y_mean_mm=location.delta_y_mean_mm or 0.0,
        n_views=location.n_views or 0, std=dict(cal.std or {}), verdict=dict(cal.verdict or {}),
        source_format=cal.source_format, uncertainty=dict(location.uncertainty or {}),
    )


def put_location_result(location: CameraLocation, result: LocationResult,
                        image_ids: dict[str, int] | None = None) -> None:
    """Write `result` into `location`'s row, its calibration and its views (replacing earlier results; a view
    row of a stop the result does not name is left as it is). `image_ids` (stop → image row id) links the
    views to their stored images. A view without corners (an imported calibration's) keeps stored ones."""
    m = result.model
    source = CalibrationSource.IMAGES if result.source == "images" else CalibrationSource.IMPORTED
    if location.calibration is None:
        location.calibration = Calibration(
            source=source, fx=m.fx, fy=m.fy, cx=m.cx, cy=m.cy, dist_model=m.dist_model, dist=[],
            image_width=m.image_size[0], image_height=m.image_size[1],
        )
    cal = location.calibration
    cal.source, cal.source_format = source, result.source_format
    cal.fx, cal.fy, cal.cx, cal.cy, cal.skew = m.fx, m.fy, m.cx, m.cy, m.skew
    cal.dist, cal.dist_model = m.dist.tolist(), m.dist_model
    cal.image_width, cal.image_height = result.image_size
    cal.rms_px, cal.std, cal.verdict = m.rms_px, dict(result.std), dict(result.verdict)
    existing = {v.stop_id: v for v in location.views}
    for vo in result.views:
        row = existing.get(vo.stop)
        if row is None:
            row = View(stop_id=vo.stop)
            location.views.append(row)
        if image_ids and vo.stop in image_ids:
            row.image_id = image_ids[vo.stop]
        row.detected, row.failure_reason, row.excluded = vo.detected, vo.failure_reason, vo.excluded
        if vo.corners_px is not None:
            row.corners_px = _list(vo.corners_px)
        row.rvec, row.tvec_mm, row.rms_px = _list(vo.rvec), _list(vo.tvec_mm), vo.rms_px
        row.residuals_px = _list(vo.residuals_px)
        row.corners_cam_mm, row.dy_mm = _list(vo.corners_cam_mm), vo.dy_mm
    location.delta_y_sum_mm, location.delta_y_mean_mm = result.delta_y_sum_mm, result.delta_y_mean_mm
    location.n_views, location.rms_px = result.n_views, m.rms_px
    location.uncertainty = dict(result.uncertainty) or None


def registration_of(row: Registration) -> reg_core.Registration:
    """The tracker registration a `registration` row holds: tracker_from_cam (R = Rz(α)·Ry(β)·Rx(γ), t mm)
    and the per-stop errors e (tracker frame, mm) it was fitted with. `reason` (the degeneracy's wording) is
    not stored: None."""
    stops = tuple(str(s["stop"]) for s in row.per_stop)
    errors = np.array([[s["ex_mm"], s["ey_mm"], s["ez_mm"]] for s in row.per_stop], dtype=np.float64).reshape(-1, 3)
    loo = [s.get("loo_mm") for s in row.per_stop]
    return reg_core.Registration(
        errors_mm=errors, loo_errors_mm=None if not loo or any(x is None for x in loo) else np.array(loo, float),
        method=cast(reg_core.Method, row.method), stops=stops,
        R=matrix_from_zyx(row.alpha_rad, row.beta_rad, row.gamma_rad),
        t_mm=np.array([row.x_mm, row.y_mm, row.z_mm], dtype=np.float64),
        singular_values_mm=np.asarray(row.singular_values, dtype=np.float64), degenerate=row.degenerate,
    )
