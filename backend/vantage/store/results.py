"""A location's analysis (`vantage.core.location_analysis.LocationAnalysis`: its `LocationResult`, tracker
registration and burst study) to and from its rows: the one place they meet (`put_location_analysis`).

Rows: `camera_location` (ΔY, n_views, RMS, uncertainty), its `calibration` (the camera model, σ, verdict, the
digest of its own solve's inputs) and its `view`s (pose, corners, residuals, Δy); its `registration`s (N = 1:
the location's; N > 1: the averaging study's), `averaging_trial`s and `filter_study`; its `hand_eye` row
(`put_handeye`, `handeye_of`); a `registration` row back into the core's tracker registration
(`registration_of`). Units and frames stay those of the result (mm, px, cam_from_board; README "Conventions");
arrays are stored as JSON lists of floats, which read back exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from vantage.core import averaging as avg
from vantage.core import filters as filt
from vantage.core import registration as reg_core
from vantage.core.camera_model import CameraModel, DistortionModel, ViewPose
from vantage.core.location_analysis import LocationAnalysis
from vantage.core.result import FloatArray, LocationResult, ViewResult
from vantage.core.rotation import matrix_from_zyx
from vantage.errors import InvalidInputError
from vantage.store.models import (
    AveragingTrial,
    Calibration,
    CalibrationSource,
    CameraLocation,
    HandEye,
    Registration,
    View,
)


def _list(a: FloatArray | None) -> list[Any] | None:
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def _points(a: FloatArray | None) -> Any:
    """An (N, 2) px array for a `PointArray` column as it is (the column stores an array's bytes as a list's)."""
    return None if a is None else np.asarray(a, dtype=np.float64)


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
        corners_cam_mm=_array(row.corners_cam_mm, (4, 3)), delta_y_mm=row.delta_y_mm,
    )


def stored_model(location: CameraLocation) -> CameraModel:
    """The stored calibration of `location` with the cam_from_board (mm) of its posed views."""
    cal = location.calibration
    if cal is None:
        raise InvalidInputError(f"location {location.label} has no calibration yet")
    return camera_model(cal, poses([view_result(v) for v in location.views]))


def location_result(location: CameraLocation, views: Sequence[ViewResult] | None = None) -> LocationResult:
    """The `LocationResult` the rows of `location` hold (no images needed). Its `replicates` are None: the
    store keeps the jackknife's σ (in `uncertainty`), not its replicates. `views`: its view rows already read
    (the viewer's one query for a whole session), else `location.views` is loaded."""
    cal = location.calibration
    if cal is None:
        raise InvalidInputError(f"location {location.label} has no calibration yet")
    read = (view_result(v) for v in location.views) if views is None else views
    ordered = tuple(sorted(read, key=lambda v: v.stop))
    model = camera_model(cal, poses(ordered))
    return LocationResult(
        label=location.label, image_size=(cal.image_width, cal.image_height), model=model,
        source="images" if cal.source == CalibrationSource.IMAGES else "imported", views=ordered,
        delta_y_sum_mm=location.delta_y_sum_mm or 0.0, delta_y_mean_mm=location.delta_y_mean_mm or 0.0,
        n_views=location.n_views or 0, std=dict(cal.std or {}), verdict=dict(cal.verdict or {}),
        source_format=cal.source_format, uncertainty=dict(location.uncertainty or {}),
        own_solve_digest=cal.own_solve_digest,
    )


def put_location_result(location: CameraLocation, result: LocationResult,
                        image_ids: dict[str, int] | None = None, *, stored_corners: bool = False) -> None:
    """Write `result` into `location`'s row, its calibration and its views (replacing earlier results; a view
    row of a stop the result does not name is left as it is). `image_ids` (stop → image row id) links the
    views to their stored images. A view without corners (an imported calibration's) keeps stored ones.
    `stored_corners`: the result was solved from the rows' own corners (a re-solve), so an existing view row keeps
    them as they are (nothing to write), and the residuals are written as arrays (`PointArray` takes them)."""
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
    cal.own_solve_digest = result.own_solve_digest
    existing = {v.stop_id: v for v in location.views}
    for vo in result.views:
        row = existing.get(vo.stop)
        if row is None:
            row = View(stop_id=vo.stop)
            location.views.append(row)
        if image_ids and vo.stop in image_ids:
            row.image_id = image_ids[vo.stop]
        row.detected, row.failure_reason, row.excluded = vo.detected, vo.failure_reason, vo.excluded
        if vo.corners_px is not None and not (stored_corners and row.id is not None):
            row.corners_px = _list(vo.corners_px)
        row.rvec, row.tvec_mm, row.rms_px = _list(vo.rvec), _list(vo.tvec_mm), vo.rms_px
        row.residuals_px = _points(vo.residuals_px) if stored_corners else _list(vo.residuals_px)
        row.corners_cam_mm, row.delta_y_mm = _list(vo.corners_cam_mm), vo.delta_y_mm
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


# --- registrations and studies ---------------------------------------------------------------------------


def registration_row(r: reg_core.Registration, n_frames: int = 1) -> Registration:
    a, b, g = r.angles_rad
    per_stop = [
        {"stop": s, "ex_mm": float(e[0]), "ey_mm": float(e[1]), "ez_mm": float(e[2]),
         "norm_mm": float(np.linalg.norm(e)),
         "loo_mm": None if r.loo_errors_mm is None else float(r.loo_errors_mm[i])}
        for i, (s, e) in enumerate(zip(r.stops, r.errors_mm, strict=True))
    ]
    return Registration(
        n_frames=n_frames, method=r.method, alpha_rad=a, beta_rad=b, gamma_rad=g,
        x_mm=float(r.t_mm[0]), y_mm=float(r.t_mm[1]), z_mm=float(r.t_mm[2]), ex_mm=r.ex_mm, ey_mm=r.ey_mm,
        ez_mm=r.ez_mm, overall_mm=r.overall_mm, rms_mm=r.rms_mm, max_mm=r.max_mm, loo_overall_mm=r.loo_overall_mm,
        degenerate=r.degenerate, singular_values=[float(x) for x in r.singular_values_mm], per_stop=per_stop,
    )


def filter_study_dict(study: filt.FilterStudy) -> dict[str, Any]:
    """The JSON stored with a location (and served in its report as `filters`): lengths mm, pixels px,
    costs ms per 1280×960 frame; each row's difference from the leader (`vs_leader_*`, mm) with the paired
    interval that decided its mark, and the stops every candidate was scored on (`common_stops`, of `stops`)."""
    rows = []
    for r in study.results:
        reg = r.registration
        rows.append({
            "filter": r.spec.name, "kind": r.spec.kind, "params": r.spec.params, "n_frames": r.spec.n_frames,
            "groups": r.groups, "detected": r.detected,
            "ex_mm": reg.ex_mm if reg else None, "ey_mm": reg.ey_mm if reg else None,
            "ez_mm": reg.ez_mm if reg else None, "overall_mm": reg.overall_mm if reg else None,
            "criterion_value": r.criterion_value, "criterion_sigma": r.criterion_sigma,
            "corner_scatter_px": r.corner_scatter_px, "pose_scatter_mm": r.pose_scatter_mm,
            "rms_px": r.reproj_rms_px, "corner_shift_px": r.corner_shift_px,
            "cost_ms": r.cost_ms, "cost_ratio": r.cost_ratio, "within_noise": r.within_noise_of_leader,
            "is_best": study.best == r.spec, "is_leader": study.leader == r.spec, "note": r.note,
            "vs_leader_mm": r.vs_leader_mm,
            "vs_leader_low_mm": None if r.vs_leader_interval_mm is None else r.vs_leader_interval_mm[0],
            "vs_leader_high_mm": None if r.vs_leader_interval_mm is None else r.vs_leader_interval_mm[1],
            "vs_leader_draws": r.vs_leader_draws,
        })
    return {
        "criterion": study.criterion, "reference": study.reference,
        "best": None if study.best is None else {"filter": study.best.name, "kind": study.best.kind,
                                                  "params": study.best.params},
        "leader": None if study.leader is None else study.leader.name,
        "decisive": study.decisive, "basis": study.basis, "decode_ms": study.decode_ms,
        "resamples": study.resamples, "confidence": study.confidence, "rows": rows,
        "common_stops": list(study.common_stops), "stops": list(study.stops),
    }


def apply_filters(location: CameraLocation, study: filt.FilterStudy) -> None:
    """Store the filter study on the location (`filter_study` JSON, `best_filter` for the placements query)."""
    location.filter_study = filter_study_dict(study)
    location.best_filter = study.best.name if study.best is not None else None


def _put_registration(location: CameraLocation, row: Registration) -> None:
    """Insert or update (in place: the unit of work would insert before it deletes) the row for its N."""
    existing = next((x for x in location.registrations if x.n_frames == row.n_frames), None)
    if existing is None:
        location.registrations.append(row)
        return
    for column in Registration.__table__.columns.keys():
        if column not in ("id", "location_id"):
            setattr(existing, column, getattr(row, column))


def apply_registration(location: CameraLocation, r: reg_core.Registration | None) -> None:
    if r is None:
        location.registrations[:] = [x for x in location.registrations if x.n_frames != 1]
        location.overall_error_mm = None
        return
    _put_registration(location, registration_row(r, 1))
    location.overall_error_mm = r.overall_mm


def apply_averaging(location: CameraLocation, study: avg.AveragingStudy) -> None:
    """Replace the location's averaging trials (and their N > 1 registrations) with `study`'s.

    Rows are updated in place by N: the unit of work inserts before it deletes, so a clear-and-append
    would break the (location, N) unique keys.
    """
    by_n = {t.n_frames: t for t in location.averaging_trials}
    produced: set[int] = set()
    for level in study.levels:
        r = level.registration
        row = by_n.get(level.n_frames)
        if row is None:
            row = AveragingTrial(n_frames=level.n_frames)
            location.averaging_trials.append(row)
        row.ex_mm, row.ey_mm, row.ez_mm = (r.ex_mm, r.ey_mm, r.ez_mm) if r else (None, None, None)
        row.overall_mm = r.overall_mm if r else None
        row.corner_scatter_px, row.pose_scatter_mm = level.corner_scatter_px, level.pose_scatter_mm
        row.rms_px, row.criterion, row.is_best = level.reproj_rms_px, study.criterion, level.n_frames == study.best_n
        produced.add(level.n_frames)
        if level.n_frames != 1:
            if r is not None:
                _put_registration(location, registration_row(r, level.n_frames))
            else:
                location.registrations[:] = [x for x in location.registrations if x.n_frames != level.n_frames]
    location.averaging_trials[:] = [t for t in location.averaging_trials if t.n_frames in produced]
    location.registrations[:] = [x for x in location.registrations if x.n_frames == 1 or x.n_frames in produced]


def put_location_analysis(location: CameraLocation, analysis: LocationAnalysis,
                          image_ids: dict[str, int] | None = None, *, stored_corners: bool = False) -> None:
    """Write a location's analysis into its rows: the result (calibration, views; `image_ids` stop → image
    row id for new views), the registration at N = 1 (or its removal), and, when the analysis has one, the
    burst study (averaging trials and their registrations, the filter study). The hand-eye row is written by
    `put_handeye`, which the use cases call through `vantage.services.handeye.apply`. `stored_corners`: as
    `put_location_result`'s (a re-solve's write)."""
    put_location_result(location, analysis.result, image_ids, stored_corners=stored_corners)
    apply_registration(location, analysis.registration)
    if analysis.study is not None:
        apply_averaging(location, analysis.study.averaging)
        apply_filters(location, analysis.study.filters)


def put_handeye(location: CameraLocation, result: dict[str, Any] | None) -> None:
    """Write a hand-eye result (`vantage.services.handeye.solve`'s JSON-safe document: base_from_cam or
    flange_from_cam 4×4 mm, the robot-based detection errors mm) into the location's `hand_eye` row, its error
    columns and the location's `handeye_overall_mm` (the placements query's); None removes an earlier one."""
    if result is None:
        location.hand_eye = None
        location.handeye_overall_mm = None
        return
    if location.hand_eye is None:
        location.hand_eye = HandEye(result={})
    row = location.hand_eye
    row.result = result
    row.overall_mm, row.rms_mm = result.get("overall_mm"), result.get("rms_mm")
    row.max_mm, row.loo_overall_mm = result.get("max_mm"), result.get("loo_overall_mm")
    location.handeye_overall_mm = row.overall_mm


def handeye_of(location: CameraLocation) -> dict[str, Any] | None:
    """The stored hand-eye document of a location (a copy; as `put_handeye` wrote it), None without one."""
    return None if location.hand_eye is None else dict(location.hand_eye.result)
