"""`vantage report ID` as text: what the session page shows, from the typed report (`services.report_model`).

Lengths mm (d also in cm, as the page shows it), angles degrees, ΔY the mean over a location's views unless
a column says Σ. A value with a known uncertainty is rounded to it (two significant digits of the
uncertainty); other values keep the digits the page shows for their kind.
"""

from __future__ import annotations

import math
from typing import Any

from vantage.core.filter_text import vs_leader_text
from vantage.services.report_html import d_prose
from vantage.services.report_model import Evidence, Report, ReportLocation, Verdict

#: Digits after the point for values without an uncertainty, by kind (as the session page shows them).
DIGITS = {"mm": 3, "cm": 1, "px": 3, "deg": 3, "delta_y": 3, "delta_y_sum": 2, "f": 4, "position": 2}


def _vs_leader(delta: float | None, low: float | None, high: float | None, draws: int | None, leader: bool,
               behind: str | None) -> str:
    """A filter-study row's "vs leader" cell (`vantage.core.filter_text.vs_leader_text`), mm."""
    return vs_leader_text(delta, None if low is None or high is None else (low, high), draws, leader, behind)


def fixed(value: float | None, digits: int, unit: str = "") -> str:
    """`value` with `digits` decimals and its unit; '—' for a missing or non-finite value."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    text = f"{value:.{digits}f}"
    return f"{text} {unit}" if unit else text


def with_uncertainty(value: float, sigma: float | None, unit: str = "") -> str:
    """'value ± sigma unit', both rounded to the decimal of the uncertainty's second significant digit."""
    if sigma is None or not math.isfinite(sigma) or sigma <= 0:
        return fixed(value, 3, unit)
    digits = max(0, 1 - math.floor(math.log10(sigma)))
    text = f"{value:.{digits}f} ± {sigma:.{digits}f}"
    return f"{text} {unit}" if unit else text


#: mm per unit of d, and the decimals d is shown with in that unit.
D_UNITS = {"mm": (1.0, 0), "cm": (10.0, 1)}


def d_text(mm: float | None, unit: str, with_unit: bool = True) -> str:
    """A length along the rail (given in mm) in `unit` ('mm' or 'cm'), with its digits and unit."""
    per, digits = D_UNITS[unit]
    return fixed(None if mm is None else mm / per, digits, unit if with_unit else "")


def _table(head: list[str], rows: list[list[str]], left: frozenset[int] = frozenset({0})) -> list[str]:
    """Columns padded to their widest cell; the columns in `left` left-aligned, the others (numbers) right."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i in left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths,
                                                                                               strict=True))).rstrip()

    return [line(head), *(line(r) for r in rows)]


def _recommendation(rec: dict[str, Any], unit: str = "mm", prose: str = "cm") -> list[str]:
    """The `recommendation` block (when the report has one): where to put the camera, with its interval; its
    figures of d in `unit`, its sentences' in `prose`."""
    lines = ["Recommendation"]
    if rec.get("summary"):
        lines.append(f"  {d_prose(rec['summary'], prose)}")
    if rec.get("d_mm") is not None:
        interval = rec.get("interval_mm")
        conf = rec.get("confidence")
        span = (f", {round(100 * conf)} % interval {d_text(interval[0], unit, False)} … {d_text(interval[1], unit)}"
                if interval and conf is not None else (f", interval {d_text(interval[0], unit, False)} … "
                                                       f"{d_text(interval[1], unit)}" if interval else ""))
        lines.append(f"  d = {d_text(rec['d_mm'], unit)} from the reference{span}"
                     + (f" (basis: {rec['basis']})" if rec.get("basis") else ""))
    if rec.get("move_mm") is not None:
        origin = f" from {rec['from_location']}" if rec.get("from_location") else ""
        lines.append(f"  move {d_text(rec['move_mm'], unit)}{origin}"
                     + (f"; nearest measured location {rec['nearest_location']}" if rec.get("nearest_location")
                        else ""))
    averaging = rec.get("averaging")
    if isinstance(averaging, dict) and averaging.get("n_frames") is not None:
        basis = f" ({str(averaging['basis']).rstrip('.')})" if averaging.get("basis") else ""
        lines.append(f"  averaging: N = {averaging['n_frames']} frames per stop{basis}.")
    elif averaging:
        lines.append(f"  averaging: {averaging if isinstance(averaging, str) else _short(averaging)}")
    for conflict in rec.get("conflicts") or []:
        lines.append(f"  ! {d_prose(conflict if isinstance(conflict, str) else _short(conflict), prose)}")
    return lines


def _short(value: Any) -> str:
    if isinstance(value, dict):
        text = value.get("message") or value.get("summary") or value.get("sentence")
        return str(text) if text else ", ".join(f"{k} {v}" for k, v in value.items())
    return str(value)


def _prediction(p: dict[str, Any], unit: str = "cm") -> list[str]:
    lines = ["Answer"]
    lines.append(f"  {d_prose(p.get('sentence') or p.get('message') or 'no prediction yet', unit)}")
    if p.get("bracket"):
        b = p["bracket"]
        lines.append(f"  between {b['between'][0]} and {b['between'][1]} (ΔY changes sign): d0 = "
                     f"{d_text(b['d0_mm'], unit)}" + (f", local f = {fixed(b['f_mm_per_cm'], DIGITS['f'])} mm/cm"
                                                         if b.get("f_mm_per_cm") is not None else ""))
    ls = p.get("lstsq")
    per = D_UNITS[unit][0]
    if ls:
        interval = ls.get("d0_interval_mm")
        span = (f", {round(100 * ls['confidence'])} % interval {d_text(interval[0], unit, False)} … "
                f"{d_text(interval[1], unit)}" if interval else "; the data do not bound it at "
                f"{round(100 * ls['confidence'])} %")
        lines.append(f"  least squares over {ls['n']} locations: d0 = "
                     f"{with_uncertainty(ls['d0_mm'] / per, (ls.get('d0_se_mm') or 0) / per, unit)} (1σ){span}; "
                     f"f = {with_uncertainty(ls['f_mm_per_cm'], ls.get('f_se_mm_per_cm'), 'mm/cm')}, "
                     f"R² = {fixed(ls['r2'], 4)}")
    elif p.get("lstsq_message"):
        lines.append(f"  least squares: {p['lstsq_message']}")
    two = p.get("two_point")
    if two:
        lines.append(f"  two-point f from {two['reference']} and {two['with']} (the paper's way): d0 = "
                     f"{d_text(two['d0_mm'], unit)}, f = {fixed(two['f_mm_per_cm'], DIGITS['f'])} mm/cm")
    return lines


def _verdict_cell(loc: ReportLocation) -> str:
    checks = _checks(loc)
    bad = [c["name"] for c in checks if c.get("status") == "bad"]
    if bad:
        return "check " + ", ".join(bad)
    return "good" if checks else "—"


def _checks(loc: ReportLocation) -> list[dict[str, Any]]:
    verdict = loc.calibration.verdict if loc.calibration else None
    return [c.model_dump() for c in verdict.checks] if isinstance(verdict, Verdict) else []


def _locations(locations: list[ReportLocation], unit: str = "cm") -> list[str]:
    head = ["location", f"d {unit}", "ΔY mm", "ΔY Σ mm", "error mm", "Ex mm", "Ey mm", "Ez mm", "RMS px", "views",
            "verdict"]
    rows = []
    for loc in locations:
        rows.append([
            loc.label + (" (ref)" if loc.is_reference else ""), d_text(loc.d_mm, unit, False),
            fixed(loc.delta_y_mean_mm, DIGITS["delta_y"]), fixed(loc.delta_y_sum_mm, DIGITS["delta_y_sum"]),
            fixed(loc.overall_error_mm, DIGITS["mm"]), fixed(loc.ex_mm, DIGITS["mm"]),
            fixed(loc.ey_mm, DIGITS["mm"]), fixed(loc.ez_mm, DIGITS["mm"]),
            fixed(loc.rms_px, DIGITS["px"]), f"{loc.n_views or 0}/{loc.n_images}",
            _verdict_cell(loc),
        ])
    table = _table(head, rows, left=frozenset({0, 10}))
    return ["Locations (ΔY mean over views; error = mean ‖e‖ against the tracker)", *("  " + line for line in table)]


def _location_details(loc: ReportLocation) -> list[str]:
    lines = [loc.label]
    for check in _checks(loc):
        if check.get("status") not in ("good", "fixed"):
            lines.append(f"  {check.get('status')}: {check['name']}: {check.get('message', '')}")
    verdict = loc.calibration.verdict if loc.calibration else None
    for warning in verdict.warnings if isinstance(verdict, Verdict) else []:
        lines.append(f"  warning: {warning}")
    reg = loc.registration
    if reg:
        lines.append(f"  tracker_from_cam ({reg.method}): α {fixed(reg.alpha_deg, DIGITS['deg'])}°, "
                     f"β {fixed(reg.beta_deg, DIGITS['deg'])}°, γ {fixed(reg.gamma_deg, DIGITS['deg'])}°; "
                     f"x {fixed(reg.x_mm, DIGITS['position'])}, y {fixed(reg.y_mm, DIGITS['position'])}, "
                     f"z {fixed(reg.z_mm, DIGITS['position'], 'mm')}")
        lines.append(f"  errors: overall {fixed(reg.overall_mm, 3)}, RMS {fixed(reg.rms_mm, 3)}, "
                     f"max {fixed(reg.max_mm, 3)}, leave-one-out {fixed(reg.loo_overall_mm, 3, 'mm')}")
        if reg.degenerate:
            sv = ", ".join(fixed(s, 2) for s in reg.singular_values_mm)
            lines.append(f"  DEGENERATE: the stops are (nearly) collinear (singular values {sv} mm); the rotation "
                         "about their line is not observable and these errors understate the real ones")
    elif loc.overall_error_mm is None:
        lines.append("  no tracker registration (no tracker.csv, or too few matching stops)")
    trials = [t for t in loc.averaging if t.rms_px is not None]
    if trials:  # the mean×N rows of the filter study: the same criterion, σ and marks as its table below
        head = ["N", "error mm", "Ex mm", "Ey mm", "Ez mm", "criterion", "± σ", "corner σ px", "pose σ mm",
                "RMS px", "vs leader mm", ""]
        rows = [[str(t.n_frames), fixed(t.overall_mm, 3), fixed(t.ex_mm, 3), fixed(t.ey_mm, 3),
                 fixed(t.ez_mm, 3), fixed(t.criterion_value, 4), fixed(t.criterion_sigma, 4),
                 fixed(t.corner_scatter_px, 3), fixed(t.pose_scatter_mm, 3), fixed(t.rms_px, 3),
                 _vs_leader(t.vs_leader_mm, t.vs_leader_low_mm, t.vs_leader_high_mm, t.vs_leader_draws,
                            bool(t.is_leader), t.vs_leader_behind),
                 "recommended" if t.is_best else ("within noise" if t.within_noise else "")] for t in trials]
        lines.append("  averaging study (frames averaged per stop):")
        lines.extend("    " + line for line in _table(head, rows, left=frozenset({10, 11})))
    fs = loc.filters
    if fs and fs.rows:
        # images (found): a criterion over fewer found boards is not over the same images as the others'
        head = ["filter", "criterion", "± σ", "corner shift px", "ms/frame", "× decode", "images (found)",
                f"vs leader mm ({fs.confidence:.0%} paired)", ""]
        rows = [[r.filter, fixed(r.criterion_value, 4), fixed(r.criterion_sigma, 4),
                 fixed(r.corner_shift_px, 4), fixed(r.cost_ms, 1), fixed(r.cost_ratio, 2), f"{r.groups} ({r.detected})",
                 _vs_leader(r.vs_leader_mm, r.vs_leader_low_mm, r.vs_leader_high_mm, r.vs_leader_draws, r.is_leader,
                            r.vs_leader_behind),
                 "recommended" if r.is_best else ("within noise" if r.within_noise else "")]
                for r in fs.rows]
        lines.append(f"  filter study ({fs.criterion}):")
        lines.extend("    " + line for line in _table(head, rows, left=frozenset({0, 7, 8})))
        lines.append(f"    {fs.basis}")
        lines.append(f"    {fs.stops_note}")
    h = loc.handeye.model_dump() if loc.handeye else None  # the stored document's keys, as the page reads them
    if h:
        verdict = h.get("verdict")
        if isinstance(verdict, dict):  # the page's verdict line: what it is, why, and what would improve it
            action = verdict.get("action")
            lines.append(f"  hand-eye verdict: {verdict['verdict']} — {verdict['reason']}"
                         + (f"; what would improve it: {action}" if action and action != "none needed" else ""))
        if "message" in h:
            lines.append(f"  hand-eye: {h['message']}")
        else:
            key = h.get("camera_transform") or "base_from_cam"
            t = [row[3] for row in h[key][:3]]
            frame = "flange (tool0) frame" if key == "flange_from_cam" else "robot base"
            lines.append(f"  hand-eye (robot reference): {key}, camera at x {fixed(t[0], 1)}, y {fixed(t[1], 1)}, "
                         f"z {fixed(t[2], 1, 'mm')} in the {frame}; error overall {fixed(h.get('overall_mm'), 3)}, "
                         f"RMS {fixed(h.get('rms_mm'), 3)}, max {fixed(h.get('max_mm'), 3)}, leave-one-out "
                         f"{fixed(h.get('loo_overall_mm'), 3, 'mm')}")
            lines.extend(f"  hand-eye warning: {w}" for w in h.get("warnings") or [])
    return lines


def render_report(report: Report, d_unit: str | None = None) -> str:
    """The report of one session as the text `vantage report ID` prints; with `d_unit` ('mm' or 'cm') every
    length along the rail is in that unit (without: the recommendation in mm, the estimates and table in cm)."""
    s, c, b = report.session, report.camera, report.board
    data = report.model_dump(mode="json", by_alias=True)  # the blocks below read the JSON the page reads
    size = f" ({c.width_px}×{c.height_px} px)" if c.width_px and c.height_px else ""  # as declared in session.json
    lines = [f"{s.name} (session {s.id}, created {s.created_at[:16].replace('T', ' ')} UTC)",
             f"camera {c.name}{size} · board {b.cols}×{b.rows} inner "
             f"corners, {fixed(b.square_mm, 1, 'mm')} squares · {report.tracker.n_readings} tracker readings",
             ""]
    if report.recommendation:
        lines += [*_recommendation(data["recommendation"], d_unit or "mm", d_unit or "cm"), ""]
    lines += [*_prediction(data["prediction"], d_unit or "cm"), ""]
    fr = report.filter_recommendation
    if fr:
        lines += [f"Frame processing for the recommended spot: {fr.filter}, N = {fr.n_frames}"
                  f"{'' if fr.decisive else ' (not decisive)'} — {fr.basis}", ""]
    best = report.averaging_best
    if best:
        lines += ["Frame processing per location: " + ", ".join(f"{a.location} {a.filter} (N = {a.n_frames})"
                                                                for a in best)
                  + f" ({best[0].criterion})", ""]
    lines += [*_locations(report.locations, d_unit or "cm"), ""]
    if report.intrinsics.warnings:  # the joint solve's, said once (each location lists only its own)
        lines += ["Shared camera model (every location's intrinsics)",
                  *(f"  warning: {w}" for w in report.intrinsics.warnings), ""]
    for loc in report.locations:
        lines += [*_location_details(loc), ""]
    ev = report.evidence
    if ev:
        lines.append("Evidence")
        lines += [f"  {d_prose(text, d_unit or 'cm')}"
                  for text in (ev.statements if isinstance(ev, Evidence) else [ev.message])]
    return "\n".join(lines).rstrip() + "\n"
