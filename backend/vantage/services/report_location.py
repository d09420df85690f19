"""One location of the session report (`report_model.ReportLocation`), built from its stored rows: its result
(`store.results.location_result`), registration, calibration checks, export formats, frame-processing studies
and hand-eye document. Units as in the report: lengths mm, angles degrees, pixels px.
"""

from __future__ import annotations

import copy
import math
from typing import Any

from vantage.core import filters as filt
from vantage.core import quality
from vantage.core import recommendation as rec_core
from vantage.core.result import LocationResult, ViewResult
from vantage.errors import VantageError
from vantage.services import analysis, location_details
from vantage.services import handeye as handeye_svc
from vantage.services.report_base import read_stored
from vantage.services.report_model import (
    AveragingTrial,
    CalibrationChecks,
    ExportFormat,
    FilterStudy,
    HandEyeReport,
    NoVerdict,
    RegistrationGeometry,
    ReportCalibration,
    ReportLocation,
    ReportRegistration,
    ReportView,
    StopError,
    Uncertainty,
    Verdict,
)
from vantage.store.models import CalibrationSource, CameraLocation, Registration, View
from vantage.store.results import location_result, view_result


def primary_registration(loc: CameraLocation) -> Registration | None:
    """The location's own tracker registration (N = 1; the averaging study's are N > 1), None without one."""
    return next((r for r in loc.registrations if r.n_frames == 1), None)


def _registration(r: Registration, label: str) -> ReportRegistration:
    """A stored registration row (tracker_from_cam: angles rad → deg, mm) of location `label` as the report
    shows it."""
    return ReportRegistration(
        method=r.method, n_frames=r.n_frames,
        alpha_deg=math.degrees(r.alpha_rad), beta_deg=math.degrees(r.beta_rad),
        gamma_deg=math.degrees(r.gamma_rad), x_mm=r.x_mm, y_mm=r.y_mm, z_mm=r.z_mm,
        ex_mm=r.ex_mm, ey_mm=r.ey_mm, ez_mm=r.ez_mm, overall_mm=r.overall_mm, rms_mm=r.rms_mm,
        max_mm=r.max_mm, loo_overall_mm=r.loo_overall_mm, degenerate=r.degenerate,
        singular_values_mm=r.singular_values,
        per_stop=[read_stored(StopError, e, f"the registration of location {label}") for e in r.per_stop],
    )


def public_uncertainty(u: dict[str, Any] | None) -> dict[str, Any] | None:
    """The stored uncertainty without the jackknife replicates' K and distortion (kept for re-solving only)."""
    if not u:
        return u
    out = dict(u)
    if isinstance(out.get("shared_intrinsics"), dict):
        out["shared_intrinsics"] = {k: v for k, v in out["shared_intrinsics"].items() if k != "replicates"}
    return out


def _view(v: ViewResult, row: View) -> ReportView:
    return ReportView(stop=v.stop, detected=v.detected, failure_reason=v.failure_reason, excluded=v.excluded,
                      rms_px=v.rms_px, delta_y_mm=v.delta_y_mm, image_sha256=row.image.sha256 if row.image else None,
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


def shared_model_warnings(loc: CameraLocation) -> list[str]:
    """The warnings of the shared camera model among `loc`'s stored verdict (the joint solve's, the same at
    every location; not its own detection notes nor a view count), [] when its intrinsics are its own."""
    if (loc.uncertainty or {}).get("intrinsics_mode") != "shared" or loc.calibration is None:
        return []
    verdict = loc.calibration.verdict or {}
    notes = set(verdict.get("notes") or ())
    return [w for w in quality.solve_warnings(list(verdict.get("warnings") or []), 0) if w not in notes]


def _calibration(loc: CameraLocation, result: LocationResult) -> ReportCalibration:
    cal, m = loc.calibration, result.model
    assert cal is not None
    n_solve, n_locs = _solve_views(loc, result)
    checks = location_details.calibration_checks(cal, n_solve, result.uncertainty.get("std_resampled"))
    verdict = dict(result.verdict)
    warnings = quality.solve_warnings(list(verdict.get("warnings") or []), n_solve)
    if checks is not None:  # its n_views check states this count against the range: not again as a warning
        warnings = [w for w in warnings if w != quality.views_warning(n_solve)]
    shared = shared_model_warnings(loc)  # said once for the session (`ReportIntrinsics.warnings`)
    warnings = [w for w in warnings if w not in shared]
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
        verdict=(read_stored(Verdict, verdict, f"the calibration verdict of location {loc.label}") if verdict
                 else NoVerdict()),
        checks=None if checks is None else CalibrationChecks.model_validate(checks),
    )


def _handeye(loc: CameraLocation) -> HandEyeReport | None:
    """The location's stored hand-eye document (`services.handeye.report_dict`), typed."""
    doc = handeye_svc.report_dict(loc)
    return None if doc is None else read_stored(HandEyeReport, doc, f"the hand-eye result of location {loc.label}")


def _position_mm(loc: CameraLocation) -> list[float] | None:
    """The location's measured optical centre (tracker frame, mm), None before a registration."""
    x, y, z = loc.position_x_mm, loc.position_y_mm, loc.position_z_mm
    return None if x is None or y is None or z is None else [x, y, z]


def location_report(loc: CameraLocation) -> ReportLocation:
    """One location of the report, from its result (`location_result`) and its stored rows."""
    reg = primary_registration(loc)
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
        registration=_registration(reg, loc.label) if reg else None,
        uncertainty=None if loc.uncertainty is None else read_stored(
            Uncertainty, public_uncertainty(loc.uncertainty), f"the uncertainty of location {loc.label}"),
        registration_geometry=(RegistrationGeometry(**location_details.registration_geometry(reg))
                               if reg else None),
        export_formats=[ExportFormat(**f) for f in location_details.export_formats(loc, board)],
        averaging=averaging_view(loc, filters),
        filters=(None if filters is None
                 else read_stored(FilterStudy, filters, f"the filter study of location {loc.label}")),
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
    point = {specs[r["filter"]]: r.get("criterion_value") for r in known}
    intervals = _stored_marks(known, specs, leader)
    close = [specs[r["filter"]] for r in known if r.get("within_noise") and r.get("criterion_value") is not None]
    best, decisive, basis = filt.choose(leader, close, point, fs.get("criterion", "least criterion"),
                                        float(fs.get("confidence", 0.95)), int(fs.get("resamples", 0)) > 0,
                                        intervals)
    for row in rows:
        row["is_best"] = best is not None and specs.get(row["filter"]) == best
    fs["best"] = None if best is None else {"filter": best.name, "kind": best.kind, "params": best.params,
                                            "n_frames": best.n_frames}
    fs["decisive"], fs["basis"] = decisive, basis
    fs["within_noise"] = [c.name for c in close]
    fs["common_stops"], fs["stops"] = fs.get("common_stops"), fs.get("stops")  # None: stored before they were kept
    fs["stops_note"] = filt.stops_note(fs["common_stops"], fs["stops"])
    return fs


def _stored_marks(known: list[dict[str, Any]], specs: dict[str, filt.FilterSpec], leader: filt.FilterSpec | None
                  ) -> dict[filt.FilterSpec, tuple[float, float] | None] | None:
    """The paired intervals (mm) of a stored study's rows (`known`, edited in place), and each row's "within the
    noise" mark decided again from them by `vantage.core.filters.marks` (down the order of criterion, then cost),
    so a mark and the interval printed beside it cannot disagree; a row not within although its own interval
    reaches 0 names the candidate above it shown worse (`vs_leader_behind`). A study stored before the intervals were
    kept (rows without `vs_leader_mm`) keeps its stored marks, its rows' `vs_leader_*` None; returns None."""
    if not known or any("vs_leader_mm" not in r for r in known):
        for r in known:
            r["vs_leader_mm"] = r["vs_leader_low_mm"] = r["vs_leader_high_mm"] = r["vs_leader_draws"] = None
            r["vs_leader_behind"] = None
        return None
    scored = [r for r in known if r.get("criterion_value") is not None]
    intervals = {specs[r["filter"]]: (None if r.get("vs_leader_low_mm") is None or r.get("vs_leader_high_mm") is None
                                      else (float(r["vs_leader_low_mm"]), float(r["vs_leader_high_mm"])))
                 for r in scored}
    order = [specs[r["filter"]] for r in sorted(scored, key=lambda r: (r["criterion_value"], r["cost_ops_per_px"]))]
    within = filt.marks(order, leader, intervals)
    first = filt.first_shown_worse(order, leader, intervals)
    for r in known:
        spec = specs[r["filter"]]
        r["within_noise"] = within.get(spec, False)
        iv = intervals.get(spec)
        # a row whose own interval reaches 0 but that is ranked below one shown worse: the cell says which
        r["vs_leader_behind"] = (first.name if first is not None and not r["within_noise"] and spec != first
                                 and iv is not None and iv[0] <= 0.0 else None)
    return intervals


def averaging_view(loc: CameraLocation, filters: dict[str, Any] | None) -> list[AveragingTrial]:
    """The frame-averaging table: the mean×N family of the location's filter study (the same images and
    criterion as every other candidate, each row with its bootstrap σ and its difference from the study's leader
    with the paired interval that decides its mark; ★ only on the study's recommendation, which is never a
    winner by noise). A location stored before the family existed shows its old averaging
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
            images=r.get("detected"), filter=r["filter"], is_leader=bool(r.get("is_leader")),
            vs_leader_mm=r.get("vs_leader_mm"), vs_leader_low_mm=r.get("vs_leader_low_mm"),
            vs_leader_high_mm=r.get("vs_leader_high_mm"), vs_leader_draws=r.get("vs_leader_draws"),
            vs_leader_behind=r.get("vs_leader_behind")) for r in family]
    return [AveragingTrial(n_frames=t.n_frames, ex_mm=t.ex_mm, ey_mm=t.ey_mm, ez_mm=t.ez_mm,
                           overall_mm=t.overall_mm, corner_scatter_px=t.corner_scatter_px,
                           pose_scatter_mm=t.pose_scatter_mm, rms_px=t.rms_px, criterion=t.criterion, is_best=None)
            for t in loc.averaging_trials]


def frames_of(study: FilterStudy | None) -> rec_core.FrameChoice | None:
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
        decisive=bool(filters["decisive"]), basis=str(filters["basis"]),
        leader=None if filters.get("leader") is None else str(filters["leader"]))
