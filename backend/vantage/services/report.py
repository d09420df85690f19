"""The session report: everything the session page shows, as one typed document (`report_model.Report`).

Lengths mm, angles degrees (display), f in mm of ΔY per cm of travel *and* per mm (both labelled).
ΔY figures are the **mean** over a location's views unless a key says `sum`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from sqlalchemy.orm import Session

from vantage.core import evidence as evidence_core
from vantage.core import prediction as pred
from vantage.core import recommendation as rec_core
from vantage.core.result import LocationResult, ViewResult
from vantage.errors import VantageError
from vantage.services import analysis, geometric, location_details
from vantage.services import handeye as handeye_svc
from vantage.services.report_model import Report, ReportLocation
from vantage.services.sessions import get_session
from vantage.store.models import CameraLocation, Registration, View
from vantage.store.models import Session as SessionRow
from vantage.store.results import location_result, view_result


def _primary_registration(loc: CameraLocation) -> Registration | None:
    return next((r for r in loc.registrations if r.n_frames == 1), None)


def _registration_dict(r: Registration) -> dict[str, Any]:
    return {
        "method": r.method, "n_frames": r.n_frames,
        "alpha_deg": math.degrees(r.alpha_rad), "beta_deg": math.degrees(r.beta_rad),
        "gamma_deg": math.degrees(r.gamma_rad), "x_mm": r.x_mm, "y_mm": r.y_mm, "z_mm": r.z_mm,
        "ex_mm": r.ex_mm, "ey_mm": r.ey_mm, "ez_mm": r.ez_mm, "overall_mm": r.overall_mm, "rms_mm": r.rms_mm,
        "max_mm": r.max_mm, "loo_overall_mm": r.loo_overall_mm, "degenerate": r.degenerate,
        "singular_values_mm": r.singular_values, "per_stop": r.per_stop,
    }


def _public_uncertainty(u: dict[str, Any] | None) -> dict[str, Any] | None:
    """The stored uncertainty without the jackknife replicates' K and distortion (kept for re-solving only)."""
    if not u:
        return u
    out = dict(u)
    if isinstance(out.get("shared_intrinsics"), dict):
        out["shared_intrinsics"] = {k: v for k, v in out["shared_intrinsics"].items() if k != "replicates"}
    return out


def _view_dict(v: ViewResult, row: View) -> dict[str, Any]:
    return {"stop": v.stop, "detected": v.detected, "failure_reason": v.failure_reason, "excluded": v.excluded,
            "rms_px": v.rms_px, "dy_mm": v.dy_mm, "image_sha256": row.image.sha256 if row.image else None,
            "rvec": _floats(v.rvec), "tvec_mm": _floats(v.tvec_mm)}


def _floats(a: Any) -> list[float] | None:
    return None if a is None else [float(x) for x in a]


def _calibration_dict(loc: CameraLocation, result: LocationResult) -> dict[str, Any]:
    cal, m = loc.calibration, result.model
    assert cal is not None
    return {
        "source": result.source, "source_format": result.source_format, "fx": m.fx, "fy": m.fy,
        "cx": m.cx, "cy": m.cy, "skew": m.skew, "dist": m.dist.tolist(), "dist_model": m.dist_model,
        "image_size": list(result.image_size), "rms_px": m.rms_px, "std": dict(result.std),
        "verdict": dict(result.verdict), "checks": location_details.calibration_checks(
            cal, result.n_views, result.uncertainty.get("std_resampled")),
    }


def location_dict(loc: CameraLocation) -> dict[str, Any]:
    """One location of the report (`report_model.ReportLocation`), from its result (`location_result`)."""
    reg = _primary_registration(loc)
    result = location_result(loc) if loc.calibration is not None else None
    rows = {v.stop_id: v for v in loc.views}
    views = result.views if result is not None else tuple(view_result(v) for v in loc.views)
    return {
        "id": loc.id, "label": loc.label, "d_mm": loc.d_mm, "d_cm": loc.d_mm / 10.0, "is_reference": loc.is_reference,
        "position_mm": ([loc.position_x_mm, loc.position_y_mm, loc.position_z_mm]
                        if loc.position_x_mm is not None else None),
        "delta_y_mean_mm": loc.delta_y_mean_mm, "delta_y_sum_mm": loc.delta_y_sum_mm, "n_views": loc.n_views,
        "n_images": len(loc.views), "rms_px": loc.rms_px, "overall_error_mm": loc.overall_error_mm,
        "ex_mm": reg.ex_mm if reg else None, "ey_mm": reg.ey_mm if reg else None, "ez_mm": reg.ez_mm if reg else None,
        "calibration": None if result is None else _calibration_dict(loc, result),
        "registration": _registration_dict(reg) if reg else None,
        "uncertainty": _public_uncertainty(loc.uncertainty),
        "registration_geometry": location_details.registration_geometry(reg) if reg else None,
        "export_formats": location_details.export_formats(loc, analysis.board_from_spec(loc.session.board_spec)),
        "averaging": [
            {"n_frames": t.n_frames, "ex_mm": t.ex_mm, "ey_mm": t.ey_mm, "ez_mm": t.ez_mm,
             "overall_mm": t.overall_mm, "corner_scatter_px": t.corner_scatter_px,
             "pose_scatter_mm": t.pose_scatter_mm, "rms_px": t.rms_px, "criterion": t.criterion,
             "is_best": t.is_best}
            for t in loc.averaging_trials
        ],
        "filters": loc.filter_study,
        "best_filter": loc.best_filter,
        "views": [_view_dict(v, rows[v.stop]) for v in views],
        "handeye": handeye_svc.report_dict(loc),
    }


def location_report(loc: CameraLocation) -> ReportLocation:
    """One location of the report, typed."""
    return ReportLocation.model_validate(location_dict(loc))


def _rows(p: pred.Prediction) -> list[dict[str, Any]]:
    return [
        {"location": r.label, "d_mm": r.d_mm, "d_cm": r.d_mm / 10, "predicted_dY_mm": r.predicted_dY_mm,
         "measured_dY_mm": r.measured_dY_mm, "residual_mm": r.residual_mm,
         "pi_low_mm": r.pi_low_mm, "pi_high_mm": r.pi_high_mm}
        for r in p.rows
    ]


def prediction_dict(session: SessionRow, with_label: str | None = None) -> dict[str, Any]:
    """Two-point (the paper's way) and least-squares predictors over the analysed locations."""
    located = [loc for loc in session.locations if loc.delta_y_mean_mm is not None]
    out: dict[str, Any] = {"dY_basis": "mean over views", "two_point": None, "lstsq": None, "message": None}
    reference = next((loc for loc in located if loc.is_reference), None)
    if reference is None or len(located) < 2:
        out["message"] = "the predictor needs the reference and at least one other analysed location"
        return out
    data = [pred.LocationDY(loc.label, loc.d_mm, _measured_dy(loc)) for loc in located]
    others = sorted((loc for loc in located if not loc.is_reference), key=lambda x: abs(x.d_mm - reference.d_mm))
    partner = with_label or others[0].label
    try:
        two = pred.predict_locations(data, reference.label, with_label=partner)
        out["two_point"] = {
            "reference": reference.label, "with": partner, "f_mm_per_mm": two.f_mm_per_mm,
            "f_mm_per_cm": pred.f_per_cm(two.f_mm_per_mm), "dY_ref_mm": two.dY_ref_mm, "d0_mm": two.d0_mm,
            "d0_cm": two.d0_mm / 10, "rows": _rows(two),
        }
    except VantageError as exc:
        out["message"] = str(exc)
    if len(located) >= 3:
        try:
            ls = pred.predict_locations(data, reference.label, lstsq=True)
            fit = ls.fit
            assert fit is not None
            interval = fit.d0_interval_mm()
            out["lstsq"] = {
                "f_mm_per_mm": fit.f_mm_per_mm, "f_mm_per_cm": pred.f_per_cm(fit.f_mm_per_mm),
                "f_se_mm_per_cm": pred.f_per_cm(fit.f_se_mm_per_mm), "intercept_mm": fit.intercept_mm,
                "r2": fit.r2, "n": fit.n, "confidence": fit.confidence, "s_mm": fit.s_mm,
                "d0_mm": fit.d0_mm, "d0_cm": fit.d0_mm / 10, "d0_se_mm": fit.d0_se_mm,
                "d0_interval_mm": list(interval) if interval else None, "rows": _rows(ls),
            }
        except VantageError as exc:
            out["lstsq_message"] = str(exc)
    out["bracket"] = _bracket(data, reference)
    basis = "bracket" if out["bracket"] else ("lstsq" if out["lstsq"] else ("two_point" if out["two_point"] else None))
    if basis is not None:
        d0_mm = out[basis]["d0_mm"]
        direction = "along the rail" if d0_mm >= 0 else "back along the rail (before the reference)"
        out["d0_mm"] = d0_mm
        out["basis"] = basis
        out["sentence"] = f"Move the camera {abs(d0_mm) / 10:.1f} cm from {reference.label} {direction}."
    return out


def _bracket(data: list[pred.LocationDY], reference: CameraLocation) -> dict[str, Any] | None:
    """The zero crossing between the two neighbours where ΔY (mean) changes sign (`pred.zero_bracket`), with
    d0 measured from the reference (mm, cm) and the local f per cm."""
    b = pred.zero_bracket(data)
    if b is None:
        return None
    d0 = b.d_mm - reference.d_mm
    return {"between": list(b.between), "d0_mm": d0, "d0_cm": d0 / 10,
            "f_mm_per_cm": None if b.f_mm_per_mm is None else pred.f_per_cm(b.f_mm_per_mm)}


def evidence_dict(session: SessionRow, d0_mm: float | None) -> dict[str, Any] | None:
    rows = [(loc.label, loc.d_mm, loc.delta_y_mean_mm, loc.overall_error_mm) for loc in session.locations
            if loc.delta_y_mean_mm is not None and loc.overall_error_mm is not None]
    source = "tracker"
    if not any(loc.overall_error_mm is not None for loc in session.locations):  # no tracker: the robot's poses
        rows = [(loc.label, loc.d_mm, loc.delta_y_mean_mm, loc.handeye_overall_mm) for loc in session.locations
                if loc.delta_y_mean_mm is not None and loc.handeye_overall_mm is not None]
        source = "robot" if rows else source
    if len(rows) < 3:
        return {"message": f"the evidence check needs the detection error at 3 or more locations, "
                           f"{len(rows)} have one"} if rows else None
    try:
        ev = evidence_core.evidence_check(
            labels=[r[0] for r in rows], d_mm=[r[1] for r in rows], dY_mm=[r[2] for r in rows],
            error_mm=[r[3] for r in rows], d0_mm=d0_mm, error_source=source,
        )
    except VantageError as exc:
        return {"message": str(exc)}
    out = dataclasses.asdict(ev)
    out["statements"] = ev.facts()
    out["least_error_at_least_abs_dY"] = ev.least_error_at_least_abs_dY
    return out


def filter_for_spot(locations: list[dict[str, Any]], d_mm: float | None) -> dict[str, Any] | None:
    """The image filter for a camera at `d_mm` along the rail (mm; None: at the reference location), from the
    filter studies of the nearest studied location(s): the nearest one's choice; when the two locations either
    side of `d_mm` both have a study and choose differently, that is said in `basis` and the choice is
    marked not decisive."""
    studied = [loc for loc in locations if loc.get("filters") and loc["filters"].get("best")]
    if not studied:
        return None
    if d_mm is None:
        ref = next((loc for loc in locations if loc["is_reference"]), locations[0])
        d_mm = ref["d_mm"]
    nearest = sorted(studied, key=lambda loc: abs(loc["d_mm"] - d_mm))
    first = nearest[0]
    fs = first["filters"]
    out = {"filter": fs["best"]["filter"], "kind": fs["best"]["kind"], "params": fs["best"]["params"],
           "from_locations": [first["label"]], "decisive": bool(fs["decisive"]),
           "basis": f"at {first['label']}, the studied location nearest the spot: {fs['basis']}"}
    below = [loc for loc in studied if loc["d_mm"] <= d_mm]
    above = [loc for loc in studied if loc["d_mm"] > d_mm]
    if below and above:
        lo = max(below, key=lambda loc: loc["d_mm"])
        hi = min(above, key=lambda loc: loc["d_mm"])
        other = hi if lo is first else lo
        if other is not first:
            out["from_locations"].append(other["label"])
            if other["filters"]["best"]["filter"] != out["filter"]:
                out["decisive"] = False
                out["basis"] += (f"; {other['label']}, on the other side of the spot, recommends "
                                 f"{other['filters']['best']['filter']} instead, so the choice is not settled")
    return out


def _spot_mm(locations: list[dict[str, Any]], d0_mm: float | None) -> float | None:
    """The predicted optimum as a rail position (mm): d0 is measured from the reference location."""
    if d0_mm is None or not locations:
        return None
    ref = next((loc for loc in locations if loc["is_reference"]), locations[0])
    return ref["d_mm"] + d0_mm


def _measured_dy(loc: CameraLocation) -> float:
    """ΔY mean (mm) of a location the caller kept because it has one."""
    if loc.delta_y_mean_mm is None:
        raise ValueError(f"location {loc.label} has no ΔY yet")
    return loc.delta_y_mean_mm


def _location_input(loc: CameraLocation) -> rec_core.LocationInput:
    """The recommendation's view of one stored location (σ from `camera_location.uncertainty`)."""
    u = loc.uncertainty or {}
    reg = _primary_registration(loc)
    check = u.get("consistency") or {}
    trials = [t for t in loc.averaging_trials]
    tracker_criterion = any(t.overall_mm is not None for t in trials)
    points = tuple(rec_core.AveragingPoint(t.n_frames, float(value)) for t in trials
                   if (value := t.overall_mm if tracker_criterion else t.pose_scatter_mm) is not None)
    return rec_core.LocationInput(
        label=loc.label, d_mm=loc.d_mm, dY_mm=_measured_dy(loc),
        dY_sigma_mm=u.get("dY_mean_sigma_mm"), error_mm=loc.overall_error_mm,
        error_sigma_mm=u.get("overall_error_sigma_mm") if loc.overall_error_mm is not None else None,
        error_source="tracker" if loc.overall_error_mm is not None else None, is_reference=loc.is_reference,
        degenerate_registration=bool(reg and reg.degenerate),
        intrinsics_message=check.get("message") if check.get("flagged") else None,
        averaging=points, averaging_criterion=trials[0].criterion if trials else None)


def recommendation_dict(session: SessionRow) -> dict[str, Any] | None:
    """The report's `recommendation` (vantage.core.recommendation), None before two analysed locations."""
    located = [loc for loc in session.locations if loc.delta_y_mean_mm is not None]
    r = rec_core.recommend([_location_input(loc) for loc in located])
    return r.as_dict() if r else None


def intrinsics_dict(session: SessionRow) -> dict[str, Any]:
    """Which intrinsics mode produced the numbers, the shared model, and each location's consistency check."""
    mode = (session.analysis or {}).get("intrinsics", "per_location")
    per = {loc.label: (loc.uncertainty or {}) for loc in session.locations}
    shared = next(((_public_uncertainty(u) or {})["shared_intrinsics"] for u in per.values()
                   if u.get("shared_intrinsics")), None)
    return {
        "mode": mode, "shared": shared,
        "by_location": {label: u.get("intrinsics_mode") for label, u in per.items()},
        "consistency": [u["consistency"] for u in per.values() if u.get("consistency")],
        "inconsistent": [label for label, u in per.items() if (u.get("consistency") or {}).get("flagged")],
    }


def _with_filter(rec: dict[str, Any] | None, locations: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The recommendation with the image filter for its position (`filter_for_spot`; None without studies)."""
    if rec is not None:
        rec["filter"] = filter_for_spot(locations, _spot_mm(locations, rec.get("d_mm")))
    return rec


def build_report(db: Session, session_id: int, with_label: str | None = None) -> Report:
    """The report of session `session_id` (NotFoundError when there is none)."""
    session = get_session(db, session_id)
    b, c = session.board_spec, session.camera
    prediction = prediction_dict(session, with_label)
    locations = [location_dict(loc) for loc in session.locations]
    recommendation = _with_filter(recommendation_dict(session), locations)
    best_n = [
        {"location": loc["label"], "n_frames": t["n_frames"], "criterion": t["criterion"]}
        for loc in locations for t in loc["averaging"] if t["is_best"]
    ]
    return Report.model_validate({
        "session": {
            "id": session.id, "name": session.name, "notes": session.notes,
            "created_at": session.created_at.isoformat(), "is_demo": session.is_demo, "analysis": session.analysis,
        },
        "camera": {"name": c.name, "width_px": c.width_px, "height_px": c.height_px,
                   "pixel_size_um": c.pixel_size_um, "lens_mm": c.lens_mm},
        "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm, "pairing": b.pairing.value,
                  "use_outline": b.use_outline, "outline_width_mm": b.outline_width_mm,
                  "outline_height_mm": b.outline_height_mm,
                  "width_mm": (b.cols - 1) * b.square_mm, "height_mm": (b.rows - 1) * b.square_mm},
        "tracker": {"n_readings": len(session.tracker_readings)},
        "locations": locations,
        "prediction": prediction,
        "prediction_geometric": geometric.geometric_dict(session),
        "averaging_best": best_n,
        "evidence": evidence_dict(session, prediction.get("d0_mm")),
        "recommendation": recommendation,
        # the image filter for the recommended position (the reference's when there is none)
        "filter_recommendation": recommendation["filter"] if recommendation else filter_for_spot(locations, None),
        "intrinsics": intrinsics_dict(session),
        "units": {"length": "mm", "angle": "deg", "f": "mm of ΔY per cm of travel (f_mm_per_cm)",
                  "dY": "mean over views unless the key says sum"},
    })
