"""The session report: everything the session page shows, as one typed document (`report_model.Report`).

Lengths mm, angles degrees (display), f in mm of ΔY per cm of travel *and* per mm (both labelled).
ΔY figures are the **mean** over a location's views unless a key says `sum`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from vantage.core import evidence as evidence_core
from vantage.core import prediction as pred
from vantage.core import recommendation as rec_core
from vantage.core import stop_effects
from vantage.errors import VantageError
from vantage.services import geometric
from vantage.services.report_base import read_stored
from vantage.services.report_location import (
    filters_view,
    frame_choice,
    frames_of,
    primary_registration,
    public_uncertainty,
    shared_model_warnings,
)
from vantage.services.report_location import location_report as location_report  # the location route's
from vantage.services.report_model import (
    AveragingBest,
    Consistency,
    Estimate,
    Evidence,
    EvidenceMessage,
    FrameProcessing,
    GeometricPrediction,
    Recommendation,
    Report,
    ReportBoard,
    ReportCamera,
    ReportIntrinsics,
    ReportLocation,
    ReportPrediction,
    ReportSession,
    ReportTracker,
    ReportUnits,
    SessionAnalysis,
    SharedIntrinsics,
    StopSet,
)
from vantage.services.sessions import get_session
from vantage.store.models import CameraLocation
from vantage.store.models import Session as SessionRow


def _rows(p: pred.Prediction) -> list[dict[str, Any]]:
    return [
        {"location": r.label, "d_mm": r.d_mm, "d_cm": r.d_mm / 10, "predicted_delta_y_mm": r.predicted_delta_y_mm,
         "measured_delta_y_mm": r.measured_delta_y_mm, "residual_mm": r.residual_mm,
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
            if v.detected and not v.excluded and v.delta_y_mm is not None:
                per.setdefault(v.stop_id, []).append(float(v.delta_y_mm))
        if not per:
            return None
        table[loc.label] = {s: float(np.mean(x)) for s, x in per.items()}
    if len(table) < 2:
        return None
    try:
        ss = stop_effects.stop_set_delta_y(table)
    except VantageError:
        return None
    # a complete location keeps its stored ΔY to the last bit (the same figure as its row in the table)
    ss.delta_y_mm.update({loc.label: _measured_delta_y(loc) for loc in located if not ss.missing.get(loc.label)
                     and ss.method != "common stops"})
    return ss


def stop_set_doc(ss: stop_effects.StopSet | None) -> StopSet | None:
    """The report's `prediction.stop_set`: which stops every compared ΔY refers to and what is missing."""
    if ss is None:
        return None
    return StopSet(stops=list(ss.stops), method=ss.method, delta_y_mm=dict(ss.delta_y_mm),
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
    out: dict[str, Any] = {"delta_y_basis": "mean over views", "two_point": None, "lstsq": None, "message": None}
    reference = next((loc for loc in located if loc.is_reference), None)
    if reference is None or len(located) < 2:
        out["message"] = "the predictor needs the reference and at least one other analysed location"
        return out
    ss = stop_set(session)
    out["stop_set"] = stop_set_doc(ss)
    if ss is not None and ss.incomplete:
        out["delta_y_basis"] = f"mean over views, compared over the same stops ({ss.method})"
    data = [pred.LocationDeltaY(loc.label, loc.d_mm, ss.delta_y_mm[loc.label] if ss else _measured_delta_y(loc))
            for loc in located]
    others = sorted((loc for loc in located if not loc.is_reference), key=lambda x: abs(x.d_mm - reference.d_mm))
    partner = with_label or others[0].label
    try:
        two = pred.predict_locations(data, reference.label, with_label=partner)
        out["two_point"] = {
            "reference": reference.label, "with": partner, "f_mm_per_mm": two.f_mm_per_mm,
            "f_mm_per_cm": pred.f_per_cm(two.f_mm_per_mm), "delta_y_ref_mm": two.delta_y_ref_mm, "d0_mm": two.d0_mm,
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


def _bracket(data: list[pred.LocationDeltaY], reference: CameraLocation) -> dict[str, Any] | None:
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
                                       f"{len(rows)} {'has' if len(rows) == 1 else 'have'} one") if rows else None
    try:
        ev = evidence_core.evidence_check(
            labels=[r[0] for r in rows], d_mm=[r[1] for r in rows], delta_y_mm=[r[2] for r in rows],
            error_mm=[r[3] for r in rows], d0_mm=d0_mm, error_source=source,
        )
    except VantageError as exc:
        return EvidenceMessage(message=str(exc))
    return Evidence(**dataclasses.asdict(ev), statements=_statements(ev),
                    least_error_at_least_abs_delta_y=ev.least_error_at_least_abs_delta_y)


def _statements(ev: evidence_core.Evidence) -> list[str]:
    """The evidence's sentences, the one about d0 with its lengths along the rail in cm to 0.1 cm as every
    sentence of the analysis gives d (so the page and the document show it in the reader's unit of d)."""
    out = ev.facts()
    if ev.least_error_to_d0_mm is not None and ev.d0_mm is not None:
        out = [s for s in out if not s.startswith("The least-error location is")]
        out.append(f"The least-error location is {ev.least_error_to_d0_mm / 10:.1f} cm from the predicted optimum "
                   f"d0 = {ev.d0_mm / 10:.1f} cm (nearest location to d0: {ev.nearest_d0_label}).")
    return out


def filter_for_spot(locations: list[ReportLocation], d_mm: float | None) -> FrameProcessing | None:
    """The frame processing (filter and N together) for a camera at `d_mm` along the rail (mm; None: at the
    reference location), from the report's locations (`location_report`): `vantage.core.recommendation.
    recommend_frames` over their decided filter studies."""
    if not locations:
        return None
    if d_mm is None:
        ref = next((loc for loc in locations if loc.is_reference), locations[0])
        d_mm = ref.d_mm
    inputs = [rec_core.LocationInput(label=loc.label, d_mm=loc.d_mm, delta_y_mm=0.0,
                                     frames=frames_of(loc.filters)) for loc in locations]
    return _frame_processing(rec_core.recommend_frames(inputs, d_mm))


def _frame_processing(frames: dict[str, Any] | None) -> FrameProcessing | None:
    """`vantage.core.recommendation.recommend_frames`' answer, typed."""
    return None if frames is None else FrameProcessing(**frames)


def _measured_delta_y(loc: CameraLocation) -> float:
    """ΔY mean (mm) of a location the caller kept because it has one."""
    if loc.delta_y_mean_mm is None:
        raise ValueError(f"location {loc.label} has no ΔY yet")
    return loc.delta_y_mean_mm


def _location_input(loc: CameraLocation, ss: stop_effects.StopSet | None = None) -> rec_core.LocationInput:
    """The recommendation's view of one stored location (σ from `camera_location.uncertainty`); with `ss`
    its ΔY over the session's stop set and σ(ΔY) widened by what that adds (`vantage.core.stop_effects`)."""
    u = loc.uncertainty or {}
    delta_y, sigma = _measured_delta_y(loc), u.get("delta_y_mean_sigma_mm")
    if ss is not None:
        delta_y = ss.delta_y_mm[loc.label]
        added = ss.sigma_added_mm.get(loc.label, 0.0)
        if sigma is not None and added:
            sigma = math.hypot(sigma, added)
    reg = primary_registration(loc)
    # a location solved with its own intrinsics: its ΔY does not rest on the shared model it is compared with
    check = (u.get("consistency") or {}) if u.get("intrinsics_mode") != "per_location" else {}
    return rec_core.LocationInput(
        label=loc.label, d_mm=loc.d_mm, delta_y_mm=delta_y,
        delta_y_sigma_mm=sigma, error_mm=loc.overall_error_mm,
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


def geometric_of(session: SessionRow) -> dict[str, Any]:
    """The report's `prediction_geometric`, fitted to the ΔY the line and the recommendation use: with a stop
    some location lacks, every location's ΔY over the session's one stop set (`stop_set`)."""
    located = [loc for loc in session.locations if loc.delta_y_mean_mm is not None]
    ss = stop_set(session) if len(located) >= 2 else None
    if ss is None or not ss.incomplete:
        return geometric.geometric_dict(session)
    return geometric.geometric_dict(session, ss.delta_y_mm, f"mean over views, compared over the same stops "
                                                           f"({ss.method})")


def recommendation_dict(session: SessionRow) -> dict[str, Any] | None:
    """`recommendation_of` as JSON-able data (the sessions page's positions)."""
    r = recommendation_of(session)
    return None if r is None else r.model_dump(mode="json")


def intrinsics_of(session: SessionRow) -> ReportIntrinsics:
    """Which intrinsics mode produced the numbers, the shared model (px, read from the locations' stored
    uncertainty), and each location's consistency check."""
    mode = (session.analysis or {}).get("intrinsics", "per_location")
    per = {loc.label: (loc.uncertainty or {}) for loc in session.locations}
    shared = next(((public_uncertainty(u) or {})["shared_intrinsics"] for u in per.values()
                   if u.get("shared_intrinsics")), None)
    return ReportIntrinsics(
        mode=mode,
        shared=None if shared is None else read_stored(SharedIntrinsics, shared, "the shared intrinsics"),
        by_location={label: u.get("intrinsics_mode") for label, u in per.items()},
        consistency=[read_stored(Consistency, u["consistency"], f"the intrinsics consistency of location {label}")
                     for label, u in per.items() if u.get("consistency")],
        inconsistent=[label for label, u in per.items() if (u.get("consistency") or {}).get("flagged")],
        warnings=next((w for w in map(shared_model_warnings, session.locations) if w), []),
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
                              else read_stored(SessionAnalysis, session.analysis, "the analysis options")),
        camera=ReportCamera(name=c.name, width_px=c.width_px, height_px=c.height_px,
                            pixel_size_um=c.pixel_size_um, lens_mm=c.lens_mm),
        board=ReportBoard(cols=b.cols, rows=b.rows, square_mm=b.square_mm, pairing=b.pairing.value,
                          use_outline=b.use_outline, outline_width_mm=b.outline_width_mm,
                          outline_height_mm=b.outline_height_mm,
                          width_mm=(b.cols - 1) * b.square_mm, height_mm=(b.rows - 1) * b.square_mm),
        tracker=ReportTracker(n_readings=len(session.tracker_readings)),
        locations=locations,
        prediction=prediction,
        prediction_geometric=GeometricPrediction.model_validate(geometric_of(session)),
        averaging_best=best_n,
        evidence=evidence_of(session, prediction.d0_mm),
        recommendation=recommendation,
        # the image filter for the recommended position (the reference's when there is none)
        filter_recommendation=recommendation.filter if recommendation else filter_for_spot(locations, None),
        intrinsics=intrinsics_of(session),
        units=ReportUnits(length="mm", angle="deg", f="mm of ΔY per cm of travel (f_mm_per_cm)",
                          delta_y="mean over views unless the key says sum"),
    )
