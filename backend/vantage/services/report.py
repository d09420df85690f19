"""The session report: everything the session page shows, as one typed document (`report_model.Report`).

Lengths mm, angles degrees (display), f in mm of ΔY per cm of travel *and* per mm (both labelled).
ΔY figures are the **mean** over a location's views unless a key says `sum`.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from vantage.core import evidence as evidence_core
from vantage.core import filters as filt
from vantage.core import prediction as pred
from vantage.core import quality, stop_effects
from vantage.core import recommendation as rec_core
from vantage.core.result import LocationResult, ViewResult
from vantage.errors import VantageError
from vantage.services import analysis, geometric, location_details
from vantage.services import handeye as handeye_svc
from vantage.services.report_model import (
    AveragingBest,
    AveragingTrial,
    CalibrationChecks,
    Consistency,
    Estimate,
    Evidence,
    EvidenceMessage,
    ExportFormat,
    FilterStudy,
    FrameProcessing,
    GeometricPrediction,
    HandEyeReport,
    NoVerdict,
    Recommendation,
    RegistrationGeometry,
    Report,
    ReportBoard,
    ReportCalibration,
    ReportCamera,
    ReportIntrinsics,
    ReportLocation,
    ReportPrediction,
    ReportRegistration,
    ReportSession,
    ReportTracker,
    ReportUnits,
    ReportView,
    SessionAnalysis,
    SharedIntrinsics,
    StopError,
    StopSet,
    Uncertainty,
    Verdict,
)
from vantage.services.sessions import get_session
from vantage.store.models import CalibrationSource, CameraLocation, Registration, View
from vantage.store.models import Session as SessionRow
from vantage.store.results import location_result, view_result


def _primary_registration(loc: CameraLocation) -> Registration | None:
    return next((r for r in loc.registrations if r.n_frames == 1), None)


def _registration(r: Registration) -> ReportRegistration:
    """A stored registration row (tracker_from_cam: angles rad → deg, mm) as the report shows it."""
    return ReportRegistration(
        method=r.method, n_frames=r.n_frames,
        alpha_deg=math.degrees(r.alpha_rad), beta_deg=math.degrees(r.beta_rad),
        gamma_deg=math.degrees(r.gamma_rad), x_mm=r.x_mm, y_mm=r.y_mm, z_mm=r.z_mm,
        ex_mm=r.ex_mm, ey_mm=r.ey_mm, ez_mm=r.ez_mm, overall_mm=r.overall_mm, rms_mm=r.rms_mm,
        max_mm=r.max_mm, loo_overall_mm=r.loo_overall_mm, degenerate=r.degenerate,
        singular_values_mm=r.singular_values, per_stop=[StopError.model_validate(e) for e in r.per_stop],
    )


def _public_uncertainty(u: dict[str, Any] | None) -> dict[str, Any] | None:
    """The stored uncertainty without the jackknife replicates' K and distortion (kept for re-solving only)."""
    if not u:
        return u
    out = dict(u)
    if isinstance(out.get("shared_intrinsics"), dict):
        out["shared_intrinsics"] = {k: v for k, v in out["shared_intrinsics"].items() if k != "replicates"}
    return out


def _view(v: ViewResult, row: View) -> ReportView:
    return ReportView(stop=v.stop, detected=v.detected, failure_reason=v.failure_reason, excluded=v.excluded,
                      rms_px=v.rms_px, dy_mm=v.dy_mm, image_sha256=row.image.sha256 if row.image else None,
                      rvec=_floats(v.rvec), tvec_mm=_floats(v.tvec_mm))


def _floats(a: Any) -> list[float] | None:
    return None if a is None else [float(x) for x in a]


def _solve_views(loc: CameraLocation, result: LocationResult) -> tuple[int, int]:
    """(views, locations) of the solve the location's intrinsics come from: under shared intrinsics the joint
    solve over every image-based location's used views, else the location's own."""
    if (loc.uncertainty or {}).get("intrinsics_mode") != "shared":
        return result.n_views, 1
    joint = [x for x in loc.session.locations if x.calibration is not None and x.n_views
             and x.calibration.source == CalibrationSource.IMAGES]
    return sum(int(x.n_views or 0) for x in joint), len(joint)


def _calibration(loc: CameraLocation, result: LocationResult) -> ReportCalibration:
    cal, m = loc.calibration, result.model
    assert cal is not None
    n_solve, n_locs = _solve_views(loc, result)
    checks = location_details.calibration_checks(cal, n_solve, result.uncertainty.get("std_resampled"))
    verdict = dict(result.verdict)
    warnings = quality.solve_warnings(list(verdict.get("warnings") or []), n_solve)
    if verdict.get("warnings") is not None:
        verdict["warnings"] = warnings
    if checks is not None:
        checks["warnings"] = warnings
        if n_locs > 1:  # the count is the joint solve's: say so beside this location's own
            for c in checks["checks"]:
                if c["name"] == "n_views":
                    c["message"] += (f" in the joint solve over {n_locs} locations (shared intrinsics; "
                                     f"{result.n_views} of them at {loc.label})")
    return ReportCalibration(
        source=result.source, source_format=result.source_format, fx=m.fx, fy=m.fy,
        cx=m.cx, cy=m.cy, skew=m.skew, dist=m.dist.tolist(), dist_model=m.dist_model,
        image_size=list(result.image_size), rms_px=m.rms_px, std=dict(result.std),
        verdict=Verdict.model_validate(verdict) if verdict else NoVerdict(),
        checks=None if checks is None else CalibrationChecks.model_validate(checks),
    )


def _handeye(loc: CameraLocation) -> HandEyeReport | None:
    """The location's stored hand-eye document (`services.handeye.report_dict`), typed."""
    doc = handeye_svc.report_dict(loc)
    return None if doc is None else HandEyeReport.model_validate(doc)


def _position_mm(loc: CameraLocation) -> list[float] | None:
    """The location's measured optical centre (tracker frame, mm), None before a registration."""
    x, y, z = loc.position_x_mm, loc.position_y_mm, loc.position_z_mm
    return None if x is None or y is None or z is None else [x, y, z]


def location_report(loc: CameraLocation) -> ReportLocation:
    """One location of the report, from its result (`location_result`) and its stored rows."""
    reg = _primary_registration(loc)
    result = location_result(loc) if loc.calibration is not None else None
    rows = {v.stop_id: v for v in loc.views}
    views = result.views if result is not None else tuple(view_result(v) for v in loc.views)
    filters = filters_view(loc.filter_study)
    board = analysis.board_from_spec(loc.session.board_spec)
    return ReportLocation(
        id=loc.id, label=loc.label, d_mm=loc.d_mm, d_cm=loc.d_mm / 10.0, is_reference=loc.is_reference,
        position_mm=_position_mm(loc),
        delta_y_mean_mm=loc.delta_y_mean_mm, delta_y_sum_mm=loc.delta_y_sum_mm, n_views=loc.n_views,
        n_images=len(loc.views), rms_px=loc.rms_px, overall_error_mm=loc.overall_error_mm,
        ex_mm=reg.ex_mm if reg else None, ey_mm=reg.ey_mm if reg else None, ez_mm=reg.ez_mm if reg else None,
        calibration=None if result is None else _calibration(loc, result),
        registration=_registration(reg) if reg else None,
        uncertainty=None if loc.uncertainty is None else Uncertainty.model_validate(
            _public_uncertainty(loc.uncertainty)),
        registration_geometry=(RegistrationGeometry(**location_details.registration_geometry(reg))
                               if reg else None),
        export_formats=[ExportFormat(**f) for f in location_details.export_formats(loc, board)],
        averaging=averaging_view(loc, filters),
        filters=None if filters is None else FilterStudy.model_validate(filters),
        best_filter=filters["best"]["filter"] if filters and filters.get("best") else None,
        views=[_view(v, rows[v.stop]) for v in views],
        handeye=_handeye(loc),
    )


def filters_view(stored: dict[str, Any] | None) -> dict[str, Any] | None:
    """A location's stored filter study as the report shows it: every row's cost from the cost model
    (`vantage.core.filters.cost_ops_per_px`, the version in `cost_model`) and the recommendation decided
    again from the stored rows by `vantage.core.filters.choose` — the cheapest (by the model) of the leader and
    the candidates within its noise — so the report is a pure function of the stored study, whatever machine
    or clock ran it. `within_noise` lists those candidates; `best` carries its N (`n_frames`)."""
    if not stored:
        return stored
    fs = copy.deepcopy(stored)
    rows = fs.get("rows") or []
    specs: dict[str, filt.FilterSpec] = {}
    for row in rows:
        try:
            spec = filt.spec_from_dict({"kind": row["kind"], **(row.get("params") or {})})
        except VantageError:
            continue
        specs[row["filter"]] = spec
        row["n_frames"] = spec.n_frames
        row["cost_ops_per_px"] = filt.cost_ops_per_px(spec)
        row["cost_ms"] = filt.cost_reference_ms(spec)
        row["cost_ratio"] = row["cost_ms"] / filt.decode_reference_ms()
    fs["decode_ms"], fs["cost_model"] = filt.decode_reference_ms(), filt.COST_MODEL
    known = [r for r in rows if r["filter"] in specs]
    leader = next((specs[r["filter"]] for r in known if r.get("is_leader")), None)
    close = [specs[r["filter"]] for r in known if r.get("within_noise") and r.get("criterion_value") is not None]
    point = {specs[r["filter"]]: r.get("criterion_value") for r in known}
    best, decisive, basis = filt.choose(leader, close, point, fs.get("criterion", "least criterion"),
                                        float(fs.get("confidence", 0.95)), int(fs.get("resamples", 0)) > 0)
    for row in rows:
        row["is_best"] = best is not None and specs.get(row["filter"]) == best
    fs["best"] = None if best is None else {"filter": best.name, "kind": best.kind, "params": best.params,
                                            "n_frames": best.n_frames}
    fs["decisive"], fs["basis"] = decisive, basis
    fs["within_noise"] = [c.name for c in close]
    return fs


def averaging_view(loc: CameraLocation, filters: dict[str, Any] | None) -> list[AveragingTrial]:
    """The frame-averaging table: the mean×N family of the location's filter study (the same images and
    criterion as every other candidate, each row with its bootstrap σ; ★ only on the study's recommendation,
    which is never a winner by noise). A location stored before the family existed shows its old averaging
    trials without σ and without a best."""
    family = sorted((r for r in (filters or {}).get("rows", []) if r.get("kind") == "mean"),
                    key=lambda r: r["n_frames"])
    if family:
        assert filters is not None
        return [AveragingTrial(
            n_frames=r["n_frames"], ex_mm=r.get("ex_mm"), ey_mm=r.get("ey_mm"), ez_mm=r.get("ez_mm"),
            overall_mm=r.get("overall_mm"), corner_scatter_px=r.get("corner_scatter_px"),
            pose_scatter_mm=r.get("pose_scatter_mm"), rms_px=r.get("rms_px"), criterion=filters.get("criterion"),
            is_best=bool(r.get("is_best")), criterion_value=r.get("criterion_value"),
            criterion_sigma=r.get("criterion_sigma"), within_noise=bool(r.get("within_noise")),
            images=r.get("detected"), filter=r["filter"]) for r in family]
    return [AveragingTrial(n_frames=t.n_frames, ex_mm=t.ex_mm, ey_mm=t.ey_mm, ez_mm=t.ez_mm,
                           overall_mm=t.overall_mm, corner_scatter_px=t.corner_scatter_px,
                           pose_scatter_mm=t.pose_scatter_mm, rms_px=t.rms_px, criterion=t.criterion, is_best=None)
            for t in loc.averaging_trials]


def _frames_of(study: FilterStudy | None) -> rec_core.FrameChoice | None:
    """The recommendation's view of a location's decided filter study in the report."""
    return None if study is None else frame_choice(study.model_dump())


def frame_choice(filters: dict[str, Any] | None) -> rec_core.FrameChoice | None:
    """The recommendation's view of a location's decided filter study (`filters_view`), None without one."""
    best = (filters or {}).get("best")
    if not best:
        return None
    assert filters is not None
    return rec_core.FrameChoice(
        filter=best["filter"], kind=best["kind"], params=tuple(sorted(best["params"].items())),
        n_frames=int(best["n_frames"]), within_noise=tuple(filters.get("within_noise", [])),
        decisive=bool(filters["decisive"]), basis=str(filters["basis"]))


def _rows(p: pred.Prediction) -> list[dict[str, Any]]:
    return [
        {"location": r.label, "d_mm": r.d_mm, "d_cm": r.d_mm / 10, "predicted_dY_mm": r.predicted_dY_mm,
         "measured_dY_mm": r.measured_dY_mm, "residual_mm": r.residual_mm,
         "pi_low_mm": r.pi_low_mm, "pi_high_mm": r.pi_high_mm}
        for r in p.rows
    ]


def stop_set(session: SessionRow) -> stop_effects.StopSet | None:
    """The analysed locations' ΔY over one stop set (`vantage.core.stop_effects`), from their views' Δy
    (detected, not excluded); None when a location has no view with a Δy (an imported calibration without
    per-view extrinsics) or the stops cannot be compared: each location's stored ΔY is used as it is."""
    located = [loc for loc in session.locations if loc.delta_y_mean_mm is not None]
    table: dict[str, dict[str, float]] = {}
    for loc in located:
        per: dict[str, list[float]] = {}
        for v in loc.views:
            if v.detected and not v.excluded and v.dy_mm is not None:
                per.setdefault(v.stop_id, []).append(float(v.dy_mm))
        if not per:
            return None
        table[loc.label] = {s: float(np.mean(x)) for s, x in per.items()}
    if len(table) < 2:
        return None
    try:
        ss = stop_effects.stop_set_dY(table)
    except VantageError:
        return None
    # a complete location keeps its stored ΔY to the last bit (the same figure as its row in the table)
    ss.dY_mm.update({loc.label: _measured_dy(loc) for loc in located if not ss.missing.get(loc.label)
                     and ss.method != "common stops"})
    return ss


def stop_set_doc(ss: stop_effects.StopSet | None) -> StopSet | None:
    """The report's `prediction.stop_set`: which stops every compared ΔY refers to and what is missing."""
    if ss is None:
        return None
    return StopSet(stops=list(ss.stops), method=ss.method, dY_mm=dict(ss.dY_mm),
                   missing={k: list(v) for k, v in ss.missing.items() if v}, left_out=list(ss.left_out),
                   sigma_added_mm={k: v for k, v in ss.sigma_added_mm.items() if v},
                   residual_sd_mm=ss.residual_sd_mm)


def _stops_text(stops: list[str] | tuple[str, ...]) -> str:
    return ("stop " if len(stops) == 1 else "stops ") + ", ".join(stops)


def stop_caveat(ss: stop_effects.StopSet | None) -> str | None:
    """The caveat naming the stops some locations miss, how ΔY was compared and how much σ it added."""
    if ss is None or not ss.incomplete:
        return None
    lacking = "; ".join(f"{label} lacks {_stops_text(m)}" for label, m in ss.missing.items() if m)
    if ss.method == "common stops":
        return (f"Not every location saw every stop ({lacking}): ΔY is compared over the {len(ss.stops)} stops all "
                f"locations saw, leaving out {_stops_text(ss.left_out)} — a mean over another stop set would "
                "move ΔY by those stops' effect, not by the location.")
    widened = ", ".join(f"{label} by ± {ss.sigma_added_mm[label]:.3f} mm" for label, m in ss.missing.items() if m)
    return (f"Not every location saw every stop ({lacking}): every location's ΔY is compared over the same "
            f"{len(ss.stops)} stops by the stop-effect model Δy = location + stop (residual {ss.residual_sd_mm:.3f} "
            f"mm), and σ(ΔY) is widened for what is missing ({widened}).")


def prediction_dict(session: SessionRow, with_label: str | None = None) -> dict[str, Any]:
    """Two-point (the paper's way) and least-squares predictors over the analysed locations, their ΔY
    compared over one stop set (`stop_set`)."""
    located = [loc for loc in session.locations if loc.delta_y_mean_mm is not None]
    out: dict[str, Any] = {"dY_basis": "mean over views", "two_point": None, "lstsq": None, "message": None}
    reference = next((loc for loc in located if loc.is_reference), None)
    if reference is None or len(located) < 2:
        out["message"] = "the predictor needs the reference and at least one other analysed location"
        return out
    ss = stop_set(session)
    out["stop_set"] = stop_set_doc(ss)
    if ss is not None and ss.incomplete:
        out["dY_basis"] = f"mean over views, compared over the same stops ({ss.method})"
    data = [pred.LocationDY(loc.label, loc.d_mm, ss.dY_mm[loc.label] if ss else _measured_dy(loc))
            for loc in located]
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


def evidence_of(session: SessionRow, d0_mm: float | None) -> Evidence | EvidenceMessage | None:
    """|ΔY| against the detection error (the tracker's, else the robot's) over the analysed locations, with
    d0 (mm from the reference) when the prediction has one; a message below 3 such locations."""
    rows = [(loc.label, loc.d_mm, loc.delta_y_mean_mm, loc.overall_error_mm) for loc in session.locations
            if loc.delta_y_mean_mm is not None and loc.overall_error_mm is not None]
    source = "tracker"
    if not any(loc.overall_error_mm is not None for loc in session.locations):  # no tracker: the robot's poses
        rows = [(loc.label, loc.d_mm, loc.delta_y_mean_mm, loc.handeye_overall_mm) for loc in session.locations
                if loc.delta_y_mean_mm is not None and loc.handeye_overall_mm is not None]
        source = "robot" if rows else source
    if len(rows) < 3:
        return EvidenceMessage(message=f"the evidence check needs the detection error at 3 or more locations, "
                                       f"{len(rows)} have one") if rows else None
    try:
        ev = evidence_core.evidence_check(
            labels=[r[0] for r in rows], d_mm=[r[1] for r in rows], dY_mm=[r[2] for r in rows],
            error_mm=[r[3] for r in rows], d0_mm=d0_mm, error_source=source,
        )
    except VantageError as exc:
        return EvidenceMessage(message=str(exc))
    return Evidence(**dataclasses.asdict(ev), statements=ev.facts(),
                    least_error_at_least_abs_dY=ev.least_error_at_least_abs_dY)


def filter_for_spot(locations: list[ReportLocation], d_mm: float | None) -> FrameProcessing | None:
    """The frame processing (filter and N together) for a camera at `d_mm` along the rail (mm; None: at the
    reference location), from the report's locations (`location_report`): `vantage.core.recommendation.
    recommend_frames` over their decided filter studies."""
    if not locations:
        return None
    if d_mm is None:
        ref = next((loc for loc in locations if loc.is_reference), locations[0])
        d_mm = ref.d_mm
    inputs = [rec_core.LocationInput(label=loc.label, d_mm=loc.d_mm, dY_mm=0.0,
                                     frames=_frames_of(loc.filters)) for loc in locations]
    return _frame_processing(rec_core.recommend_frames(inputs, d_mm))


def _frame_processing(frames: dict[str, Any] | None) -> FrameProcessing | None:
    """`vantage.core.recommendation.recommend_frames`' answer, typed."""
    return None if frames is None else FrameProcessing(**frames)


def _measured_dy(loc: CameraLocation) -> float:
    """ΔY mean (mm) of a location the caller kept because it has one."""
    if loc.delta_y_mean_mm is None:
        raise ValueError(f"location {loc.label} has no ΔY yet")
    return loc.delta_y_mean_mm


def _location_input(loc: CameraLocation, ss: stop_effects.StopSet | None = None) -> rec_core.LocationInput:
    """The recommendation's view of one stored location (σ from `camera_location.uncertainty`); with `ss`
    its ΔY over the session's stop set and σ(ΔY) widened by what that adds (`vantage.core.stop_effects`)."""
    u = loc.uncertainty or {}
    dY, sigma = _measured_dy(loc), u.get("dY_mean_sigma_mm")
    if ss is not None:
        dY = ss.dY_mm[loc.label]
        added = ss.sigma_added_mm.get(loc.label, 0.0)
        if sigma is not None and added:
            sigma = math.hypot(sigma, added)
    reg = _primary_registration(loc)
    check = u.get("consistency") or {}
    return rec_core.LocationInput(
        label=loc.label, d_mm=loc.d_mm, dY_mm=dY,
        dY_sigma_mm=sigma, error_mm=loc.overall_error_mm,
        error_sigma_mm=u.get("overall_error_sigma_mm") if loc.overall_error_mm is not None else None,
        error_source="tracker" if loc.overall_error_mm is not None else None, is_reference=loc.is_reference,
        degenerate_registration=bool(reg and reg.degenerate),
        intrinsics_message=check.get("message") if check.get("flagged") else None,
        frames=frame_choice(filters_view(loc.filter_study)))


def recommendation_of(session: SessionRow) -> Recommendation | None:
    """The report's `recommendation` (vantage.core.recommendation), None before two analysed locations. Its
    `filter` is the frame processing for its position: the same document as its `averaging` (one study, one
    answer: the filter and its N together; None without studies)."""
    located = [loc for loc in session.locations if loc.delta_y_mean_mm is not None]
    ss = stop_set(session) if len(located) >= 2 else None
    caveat = stop_caveat(ss)
    r = rec_core.recommend([_location_input(loc, ss) for loc in located], caveats=(caveat,) if caveat else (),
                           d_sigma_mm=rec_core.D_SIGMA_MM)
    if r is None:
        return None
    frames = _frame_processing(r.averaging)
    return Recommendation(
        d_sigma_mm=r.d_sigma_mm, d_mm=r.d_mm, interval_mm=list(r.interval_mm) if r.interval_mm else None,
        confidence=r.confidence, basis=r.basis, nearest_location=r.nearest_location, move_mm=r.move_mm,
        from_location=r.from_location, averaging=frames, conflicts=list(r.conflicts), summary=r.summary,
        estimates={name: Estimate(**e) for name, e in r.estimates.items()},
        stops_left_out=None if ss is None or not ss.incomplete else stop_set_doc(ss), filter=frames)


def recommendation_dict(session: SessionRow) -> dict[str, Any] | None:
    """`recommendation_of` as JSON-able data (the sessions page's positions)."""
    r = recommendation_of(session)
    return None if r is None else r.model_dump(mode="json")


def intrinsics_of(session: SessionRow) -> ReportIntrinsics:
    """Which intrinsics mode produced the numbers, the shared model (px, read from the locations' stored
    uncertainty), and each location's consistency check."""
    mode = (session.analysis or {}).get("intrinsics", "per_location")
    per = {loc.label: (loc.uncertainty or {}) for loc in session.locations}
    shared = next(((_public_uncertainty(u) or {})["shared_intrinsics"] for u in per.values()
                   if u.get("shared_intrinsics")), None)
    return ReportIntrinsics(
        mode=mode, shared=None if shared is None else SharedIntrinsics.model_validate(shared),
        by_location={label: u.get("intrinsics_mode") for label, u in per.items()},
        consistency=[Consistency.model_validate(u["consistency"]) for u in per.values() if u.get("consistency")],
        inconsistent=[label for label, u in per.items() if (u.get("consistency") or {}).get("flagged")],
    )


def build_report(db: Session, session_id: int, with_label: str | None = None) -> Report:
    """The report of session `session_id` (NotFoundError when there is none)."""
    session = get_session(db, session_id)
    b, c = session.board_spec, session.camera
    prediction = ReportPrediction.model_validate(prediction_dict(session, with_label))
    locations = [location_report(loc) for loc in session.locations]
    recommendation = recommendation_of(session)
    best_n = [
        AveragingBest(location=loc.label, n_frames=loc.filters.best.n_frames, criterion=loc.filters.criterion,
                      filter=loc.filters.best.filter)
        for loc in locations if loc.filters is not None and loc.filters.best is not None
    ]
    return Report(
        session=ReportSession(id=session.id, name=session.name, notes=session.notes,
                              created_at=session.created_at.isoformat(), is_demo=session.is_demo,
                              analysis=None if session.analysis is None
                              else SessionAnalysis.model_validate(session.analysis)),
        camera=ReportCamera(name=c.name, width_px=c.width_px, height_px=c.height_px,
                            pixel_size_um=c.pixel_size_um, lens_mm=c.lens_mm),
        board=ReportBoard(cols=b.cols, rows=b.rows, square_mm=b.square_mm, pairing=b.pairing.value,
                          use_outline=b.use_outline, outline_width_mm=b.outline_width_mm,
                          outline_height_mm=b.outline_height_mm,
                          width_mm=(b.cols - 1) * b.square_mm, height_mm=(b.rows - 1) * b.square_mm),
        tracker=ReportTracker(n_readings=len(session.tracker_readings)),
        locations=locations,
        prediction=prediction,
        prediction_geometric=GeometricPrediction.model_validate(geometric.geometric_dict(session)),
        averaging_best=best_n,
        evidence=evidence_of(session, prediction.d0_mm),
        recommendation=recommendation,
        # the image filter for the recommended position (the reference's when there is none)
        filter_recommendation=recommendation.filter if recommendation else filter_for_spot(locations, None),
        intrinsics=intrinsics_of(session),
        units=ReportUnits(length="mm", angle="deg", f="mm of ΔY per cm of travel (f_mm_per_cm)",
                          dY="mean over views unless the key says sum"),
    )
