"""The session report as a document to hand over: one self-contained HTML file (inline CSS, every chart an
inline SVG, no script, no external resource) and a PDF of it (WeasyPrint).

It carries the recommendation with its interval and caveats, the locations table, the charts, the quality
checks, the registration to the tracker, the hand-eye result (4×4, roll/pitch/yaw, quaternion, σ), the
averaging and filter studies, the inputs (camera, board, options, software version, a SHA-256 over the
stored inputs) and a signature block. Lengths mm unless a header says otherwise; d (along the rail) in the
unit the caller chooses (mm or cm), stated in every header; angles degrees; pixels OpenCV's.

The document is a pure function of the stored session: no generation time or other clock reading is
written into it, so the same stored inputs give the same bytes (HTML and PDF). The HTML pieces (numbers, tables,
d's unit) are `services.report_html`; each location's section is `services.report_location_doc`; the frame
averaging and filter-study sections `services.report_study_doc`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib.metadata import version

from sqlalchemy.orm import Session

from vantage import __version__
from vantage.services import report as report_svc
from vantage.services.report_charts import PALETTE, Series, xy_chart
from vantage.services.report_html import D_UNITS, JSONObject, Units, check_d_unit, d_prose, esc, num, section, table
from vantage.services.report_location_doc import location_section
from vantage.services.report_study_doc import averaging_section, filters_section
from vantage.services.sessions import get_session
from vantage.store.models import Session as SessionRow

__all__ = ["D_UNITS", "LIBRARIES", "ReportDocument", "build_document", "check_d_unit", "inputs_sha256", "render_html",
           "render_pdf", "stored_inputs"]

#: Libraries whose version is printed under "Inputs": the ones the numbers come from.
LIBRARIES = ("numpy", "scipy", "opencv-python-headless")


@dataclass(frozen=True)
class ReportDocument:
    """A rendered report: the HTML text, the SHA-256 (hex) over the stored inputs, and a file-name stem."""

    html: str
    inputs_sha256: str
    filename_stem: str


# --- the inputs and their hash -------------------------------------------------------------------------------


def stored_inputs(session: SessionRow) -> JSONObject:
    """What the results are computed from, as stored: camera, board, analysis options, each location's rail
    position and views (image SHA-256, excluded or not, burst frames), imported calibrations, tracker
    readings (mm) and robot poses (mm, rad). Names, notes and ids are not inputs and are left out."""
    b, c = session.board_spec, session.camera
    locations = []
    for loc in sorted(session.locations, key=lambda x: x.label):
        cal = loc.calibration
        imported = None
        if cal is not None and cal.source.value == "imported":
            imported = {"format": cal.source_format, "fx": cal.fx, "fy": cal.fy, "cx": cal.cx, "cy": cal.cy,
                        "skew": cal.skew, "dist_model": cal.dist_model, "dist": list(cal.dist),
                        "image_size": [cal.image_width, cal.image_height]}
        locations.append({
            "label": loc.label, "d_mm": loc.d_mm, "is_reference": loc.is_reference,
            "board": [loc.board_cols, loc.board_rows, loc.board_square_mm],
            "views": sorted(([v.stop_id, v.image.sha256 if v.image else None, v.excluded] for v in loc.views),
                            key=lambda v: str(v[0])),
            "burst_frames": sorted([f.stop_id, f.frame_index, f.image.sha256] for f in loc.burst_frames),
            "imported_calibration": imported,
        })
    return {
        "camera": {"name": c.name, "width_px": c.width_px, "height_px": c.height_px,
                   "pixel_size_um": c.pixel_size_um, "lens_mm": c.lens_mm},
        "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm, "pairing": b.pairing.value,
                  "use_outline": b.use_outline, "outline_width_mm": b.outline_width_mm,
                  "outline_height_mm": b.outline_height_mm},
        "analysis": session.analysis,
        "locations": locations,
        "tracker_mm": sorted([t.stop_id, t.x_mm, t.y_mm, t.z_mm] for t in session.tracker_readings),
        "robot": {"rotation": session.robot_rotation,
                  "poses": sorted([p.stop_id, p.x_mm, p.y_mm, p.z_mm, list(p.rvec)] for p in session.robot_poses)},
    }


def inputs_sha256(inputs: JSONObject) -> str:
    """SHA-256 (hex) of the canonical JSON of `stored_inputs` (sorted keys, no spaces, floats as repr)."""
    text = json.dumps(inputs, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


# --- formatting ----------------------------------------------------------------------------------------------


# --- sections ------------------------------------------------------------------------------------------------


def _caveats(r: JSONObject) -> list[str]:
    """Everything that limits how far the recommendation can be trusted, as plain sentences."""
    out = [str(c) for c in ((r.get("recommendation") or {}).get("conflicts") or [])]
    g = r.get("prediction_geometric") or {}
    if g.get("caveat"):
        out.append(f"Geometric ΔY model: {g['caveat']}.")
    for loc in r["locations"]:
        reg = loc.get("registration")
        if reg and reg.get("degenerate"):
            out.append(f"{loc['label']}: the robot stops are (nearly) collinear, so the registration to the tracker "
                       "is degenerate and its errors understate the real ones.")
        checks = ((loc.get("calibration") or {}).get("checks") or {}).get("checks") or []
        bad = [c["name"] for c in checks if c.get("status") == "bad"]
        if bad:
            out.append(f"{loc['label']}: the calibration fails the check(s) {', '.join(bad)}.")
        he = loc.get("handeye") or {}
        out.extend(f"{loc['label']} hand-eye: {w}" for w in he.get("warnings") or [])
    for label in (r.get("intrinsics") or {}).get("inconsistent") or []:
        out.append(f"{label}: its intrinsics disagree with the other locations' (intrinsics consistency check).")
    fr = r.get("filter_recommendation")
    if fr and not fr.get("decisive"):
        out.append(f"The image filter choice ({fr['filter']}) is not decisive: {fr['basis']}.")
    return list(dict.fromkeys(out))


def _recommendation(r: JSONObject, u: Units) -> str:
    rec, p = r.get("recommendation"), r["prediction"]
    parts = []
    if rec and rec.get("d_mm") is not None:
        move = rec.get("move_mm")
        if move is not None:
            direction = "along the rail" if move >= 0 else "back along the rail (before the reference)"
            parts.append(f'<p class="headline" id="doc-move">Move the camera {u.d(abs(move), True)} from '
                         f"{esc(rec.get('from_location'))} {direction}.</p>")
        conf = rec.get("confidence")
        iv = rec.get("interval_mm")
        interval = (f"{u.d(iv[0])} … {u.d(iv[1], True)}" if iv else "unbounded")
        parts.append(f'<p id="doc-recommendation">{esc(d_prose(rec.get("summary"), u.name))}</p>')
        parts.append(table(["quantity", "value"], [
            [f"position d from the reference ({u.name})", u.d(rec["d_mm"])],
            [f"{round(100 * conf) if conf is not None else '—'} % interval ({u.name})", interval],
            ["basis", esc(str(rec.get("basis") or "—").replace("_", " "))],
            ["nearest measured location", esc(rec.get("nearest_location") or "—")],
            ["frames to average per stop", esc(f"N = {rec['averaging']['n_frames']} ({rec['averaging'].get('basis')})"
                                              if isinstance(rec.get("averaging"), dict) else "no burst study")],
            ["intrinsics", esc(str((r.get("intrinsics") or {}).get("mode", "")).replace("_", " "))],
            ["image filter for the spot", esc(r["filter_recommendation"]["filter"]) if r.get("filter_recommendation")
             else "no filter study"],
        ], cls="recommendation-table kv"))
        est = rec.get("estimates") or {}
        rows = []
        names = {"bracket": "between the bracketing locations", "weighted_lsq": "least-squares line",
                 "two_point": "two-point f (the paper's way)"}
        for key, name in names.items():
            e = est.get(key)
            if e:
                eiv = e.get("interval_mm")
                rows.append([esc(name) + (f" ({esc(' and '.join(e['between']))})" if e.get("between") else ""),
                             u.d(e.get("d_mm")), f"{u.d(eiv[0])} … {u.d(eiv[1])}" if eiv else "not bounded"])
        if rows:
            parts.append(table(["estimate of d0", f"d0 ({u.name})", f"interval ({u.name})"], rows, cls="estimates"))
    elif rec:
        parts.append(f'<p class="headline" id="doc-recommendation">{esc(d_prose(rec.get("summary"), u.name))}</p>')
    else:
        parts.append(f'<p class="headline" id="doc-recommendation">{esc(p.get("message") or "No prediction yet.")}'
                     "</p>")
    caveats = [d_prose(c, u.name) for c in _caveats(r)]  # their d in the document's unit, as the page's
    parts.append("<h3>Caveats</h3>" + ('<ul class="caveats" id="doc-caveats">' + "".join(
        f"<li>{esc(c)}</li>" for c in caveats) + "</ul>" if caveats else '<p id="doc-caveats">None found.</p>'))
    return section("doc-answer", "Recommendation", "".join(parts))


def _verdict(loc: JSONObject) -> str:
    judged = (loc.get("calibration") or {}).get("checks")
    if not judged:
        return "— (imported)" if loc.get("calibration") else "—"
    checks = judged.get("checks") or []
    bad = [c["name"] for c in checks if c.get("status") == "bad"]
    advice = [c["name"] for c in checks if c.get("status") == "advice"]
    if bad:
        return "failed: " + ", ".join(bad)
    return "good · advice: " + ", ".join(advice) if advice else "good"


def _shared_model_warnings(r: JSONObject) -> str:
    """The shared camera model's warnings, once (each location's section lists only its own)."""
    warnings = (r.get("intrinsics") or {}).get("warnings") or []
    if not warnings:
        return ""
    return section("doc-shared-model", "Shared camera model",
                   "".join(f'<p class="warn">warning: {esc(w)}</p>' for w in warnings))


def _locations(r: JSONObject, u: Units) -> str:
    head = ["Location", f"d ({u.name})", "ΔY mean (mm)", "ΔY Σ (mm)", "Overall error (mm)", "Ex (mm)", "Ey (mm)",
            "Ez (mm)", "Reprojection RMS (px)", "Views used", "Verdict"]
    rows = [[esc(loc["label"]) + (" (reference)" if loc["is_reference"] else ""), u.d(loc["d_mm"]),
             num(loc["delta_y_mean_mm"], 3), num(loc["delta_y_sum_mm"], 2), num(loc["overall_error_mm"], 3),
             num(loc["ex_mm"], 3), num(loc["ey_mm"], 3), num(loc["ez_mm"], 3), num(loc["rms_px"], 3),
             f"{loc['n_views'] or 0} / {loc['n_images']}", esc(_verdict(loc))] for loc in r["locations"]]
    return section("doc-locations", "Locations", table(head, rows, cls="locations") +
                    '<p class="meta">ΔY is the mean of the views’ Δy unless marked Σ; the overall error is the mean '
                    "‖e‖ of the board centres against the tracker after registration.</p>")


def _delta_y_chart(r: JSONObject, u: Units) -> str:
    locs = [loc for loc in r["locations"] if loc["delta_y_mean_mm"] is not None]
    if not locs:
        return "<p>No location analysed yet.</p>"
    ref = next((loc for loc in locs if loc["is_reference"]), locs[0])
    xs = [u.dv(loc["d_mm"]) or 0.0 for loc in locs]
    series = [Series("measured ΔY (mean over views)", xs, [loc["delta_y_mean_mm"] for loc in locs],
                     labels=[loc["label"] for loc in locs])]
    p = r["prediction"]
    span = [min(xs), max(xs)]
    rec = r.get("recommendation") or {}
    if rec.get("d_mm") is not None:
        span += [u.dv(ref["d_mm"] + rec["d_mm"]) or 0.0]
    grid = [min(span) + (max(span) - min(span)) * k / 20 for k in range(21)]

    def line(f_mm_per_mm: float, at_ref_mm: float) -> list[float]:
        return [at_ref_mm + f_mm_per_mm * (g * u.per - ref["d_mm"]) for g in grid]

    if p.get("lstsq"):
        ls = p["lstsq"]
        series.append(Series(f"least squares over {ls['n']} locations", grid, line(ls["f_mm_per_mm"],
                                                                                   ls["intercept_mm"]),
                             kind="line", color=PALETTE[1]))
    if p.get("two_point"):
        two = p["two_point"]
        series.append(Series(f"two-point line {two['reference']}–{two['with']}", grid,
                             line(two["f_mm_per_mm"], two["delta_y_ref_mm"]), kind="line", color=PALETTE[4], dash=True))
    if rec.get("d_mm") is not None:
        iv = rec.get("interval_mm")
        x = u.dv(ref["d_mm"] + rec["d_mm"]) or 0.0
        err = [(u.dv(ref["d_mm"] + iv[0]) or 0.0, u.dv(ref["d_mm"] + iv[1]) or 0.0)] if iv else []
        conf = rec.get("confidence")
        series.append(Series("recommended position" + (f", bar = {round(100 * conf)} % interval" if iv and conf
                                                       else ""), [x], [0.0], color=PALETTE[2], marker="star",
                             xerr=err))
    return xy_chart("ΔY along the rail", f"d along the rail ({u.name})", "ΔY, mean over views (mm)", series,
                    zero_line=True)


def _prediction_table(r: JSONObject, u: Units) -> str:
    p = r["prediction"]
    two = p.get("two_point")
    if not two:
        return ""
    ls = p.get("lstsq")
    head = ["Location", f"d ({u.name})", "Predicted ΔY, two-point (mm)", "Measured ΔY (mm)", "Residual (mm)"]
    if ls:
        head += ["LSQ predicted (mm)", f"{round(100 * ls['confidence'])} % prediction interval (mm)"]
    rows = []
    for i, row in enumerate(two["rows"]):
        cells = [esc(row["location"]), u.d(row["d_mm"]), num(row["predicted_delta_y_mm"], 3),
                 num(row["measured_delta_y_mm"], 3), num(row["residual_mm"], 3)]
        if ls and i < len(ls["rows"]):
            lr = ls["rows"][i]
            cells += [num(lr["predicted_delta_y_mm"], 3), f"{num(lr['pi_low_mm'], 2)} … {num(lr['pi_high_mm'], 2)}"]
        rows.append(cells)
    text = (f"<p>Two-point f from {esc(two['reference'])} and {esc(two['with'])}: "
            f"{num(two['f_mm_per_cm'], 4)} mm of ΔY per cm of travel")
    if ls:
        text += (f"; least squares over {ls['n']} locations: {num(ls['f_mm_per_cm'], 4)} ± "
                 f"{num(ls['f_se_mm_per_cm'], 4)} mm per cm (1σ), R² = {num(ls['r2'], 4)}")
    return text + ".</p>" + _stop_set_note(r) + table(head, rows, cls="prediction")


def _stop_set_note(r: JSONObject) -> str:
    """Where a location lacks a stop: the prediction's measured ΔY (mm) is the stop set's, not the locations
    table's own mean; both figures, as the session page gives them."""
    p = r["prediction"]
    missing = (p.get("stop_set") or {}).get("missing") or {}
    if not missing:
        return ""
    pairs = "; ".join(f"{esc(loc['label'])} {num(p['stop_set']['delta_y_mm'][loc['label']], 3)} mm here against "
                      f"{num(loc['delta_y_mean_mm'], 3)} mm" for loc in r["locations"] if loc["label"] in missing)
    return (f'<p id="doc-prediction-basis">Measured ΔY below is the {esc(p["delta_y_basis"])}, the ΔY every '
            "estimate uses; where a location lacks a stop it differs from the Locations table's mean over its own "
            f"views: {pairs}.</p>")


def _evidence(r: JSONObject, u: Units) -> str:
    ev = r.get("evidence")
    if not ev:
        body = "<p>Needs the detection error (tracker readings) at three or more locations.</p>"
    elif ev.get("message"):
        body = f"<p>{esc(ev['message'])}</p>"
    else:
        body = "<ul>" + "".join(f"<li>{esc(d_prose(s, u.name))}</li>" for s in ev.get("statements") or []) + "</ul>"
    return section("doc-evidence", "Does ΔY ≈ 0 coincide with the least error?", body)


def _inputs(r: JSONObject, session: SessionRow, digest: str, inputs: JSONObject) -> str:
    c, b = r["camera"], r["board"]
    n_images = sum(len(loc["views"]) for loc in inputs["locations"])
    n_burst = sum(len(loc["burst_frames"]) for loc in inputs["locations"])
    libs = ", ".join(f"{name} {_safe_version(name)}" for name in LIBRARIES)
    rows = [
        ["camera", esc(f"{c['name']}, {c['width_px']} × {c['height_px']} px, pixel "
                      f"{num(c['pixel_size_um'], 2, 'µm')}, lens {num(c['lens_mm'], 1, 'mm')}")],
        ["board", esc(f"{b['cols']} × {b['rows']} inner corners, {num(b['square_mm'], 3, 'mm')} squares "
                     f"(extent {num(b['width_mm'], 1)} × {num(b['height_mm'], 1)} mm), pairing {b['pairing']}, "
                     f"outline {'used' if b['use_outline'] else 'not used'}")],
        ["locations", esc(f"{len(inputs['locations'])}; {n_images} views, {n_burst} burst frames")],
        ["tracker readings", str(len(inputs["tracker_mm"]))],
        ["robot poses", str(len(inputs["robot"]["poses"]))],
        ["analysis options", f"<code>{esc(json.dumps(r['session']['analysis'], sort_keys=True))}</code>"],
        ["software", esc(f"Vantage {__version__}; {libs}")],
        ["SHA-256 of the stored inputs", f'<code id="doc-inputs-sha256">{digest}</code>'],
    ]
    return section("doc-inputs", "Inputs", table(["input", "value"], rows, cls="inputs kv") + (
        '<p class="meta">The SHA-256 is taken over the canonical JSON (sorted keys) of: camera, board, analysis '
        "options, each location's label, rail position d (mm), reference flag, board, views (stop, image SHA-256, "
        "excluded), burst frames (stop, index, image SHA-256) and imported calibration, the tracker readings (mm) "
        "and the robot poses (mm, rad). The same stored inputs give the same hash and the same report.</p>"))


def _safe_version(name: str) -> str:
    try:
        return version(name)
    except Exception:  # a library installed without metadata: its version is unknown, not an error
        return "unknown"


SIGNATURE = ('<section id="doc-signature"><h2>Sign-off</h2><table class="signature"><thead><tr><th>role</th>'
             "<th>name</th><th>date</th><th>signature</th></tr></thead><tbody>"
             + "".join(f"<tr><td>{role}</td><td></td><td></td><td></td></tr>" for role in
                       ("Measured by", "Checked by", "Approved by (customer)"))
             + "</tbody></table></section>")

CSS = """
@page { size: A4; margin: 14mm 12mm 16mm; @bottom-right { content: "page " counter(page) " of " counter(pages);
  font: 8pt sans-serif; color: #555; } }
body { font: 10pt/1.4 sans-serif; color: #1d2430; margin: 1.5rem auto; max-width: 190mm; }
h1 { font-size: 16pt; margin: 0 0 .2rem; } h2 { font-size: 13pt; border-bottom: 1px solid #ccd; margin-top: 1.4rem; }
h3 { font-size: 11pt; margin: 1rem 0 .3rem; }
table.data { border-collapse: collapse; margin: .4rem 0 1rem; font-size: 8.5pt; width: 100%; }
table.data th, table.data td { border-bottom: 1px solid #d9dee5; padding: .15rem .35rem; text-align: right;
  vertical-align: top; }
table.data th:first-child, table.data td:first-child { text-align: left; }
table.data caption { text-align: left; font-weight: bold; padding: .2rem 0; }
table.locations td:last-child, table.checks td:last-child, table.kv td:last-child { text-align: left; }
table.inputs code, .hash { word-break: break-all; font-size: 8pt; }
thead { display: table-header-group; } tr { break-inside: avoid; }
svg.chart { width: 100%; height: auto; break-inside: avoid; margin: .3rem 0 .8rem; }
svg.chart .axis-title { font-weight: bold; }
.headline { font-size: 13pt; font-weight: bold; }
.meta { color: #5b6675; font-size: 9pt; } .warn { color: #8a4b00; }
ul.caveats li { color: #6b3d00; }
section.location { break-before: page; }
table.signature { width: 100%; border-collapse: collapse; margin-top: .6rem; }
table.signature td, table.signature th { border: 1px solid #999; padding: .9rem .4rem; text-align: left; }
"""


def render_html(r: JSONObject, session: SessionRow, d_unit: str = "mm") -> tuple[str, str]:
    """(the HTML document, SHA-256 of the stored inputs) of report `r` (`build_report(...).model_dump`)."""
    u = Units(d_unit)
    inputs = stored_inputs(session)
    digest = inputs_sha256(inputs)
    s = r["session"]
    head = (f'<header><h1 id="doc-title">Camera placement report: {esc(s["name"])}</h1><p class="meta">Session '
            f"{s['id']} · {len(r['locations'])} locations · d (along the rail) in {u.name}, other lengths in mm · "
            f"ΔY is the mean over a location's views unless marked Σ · Vantage {esc(__version__)} · inputs SHA-256 "
            f"{digest[:16]}…</p>" + (f'<p class="notes">{esc(s["notes"])}</p>' if s.get("notes") else "")
            + "</header>")
    body = (head + _recommendation(r, u) + _locations(r, u)
            + section("doc-prediction", "ΔY along the rail", _delta_y_chart(r, u) + _prediction_table(r, u))
            + _evidence(r, u) + averaging_section(r) + filters_section(r) + _shared_model_warnings(r)
            + "".join(location_section(loc, u) for loc in r["locations"])
            + _inputs(r, session, digest, inputs) + SIGNATURE)
    html = ('<!doctype html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>Vantage report: {esc(s['name'])} (session {s['id']})</title>"
            '<meta name="generator" content="Vantage ' + esc(__version__) + '">'
            f"<style>{CSS}</style></head><body>{body}</body></html>\n")
    return html, digest


def build_document(db: Session, session_id: int, d_unit: str = "mm") -> ReportDocument:
    """The report document of session `session_id` (NotFoundError when there is none; InvalidInputError for a
    `d_unit` other than 'mm' or 'cm')."""
    check_d_unit(d_unit)
    report = report_svc.build_report(db, session_id).model_dump(mode="json", by_alias=True)
    session = get_session(db, session_id)
    html, digest = render_html(report, session, d_unit)
    return ReportDocument(html, digest, f"vantage-session-{session_id}-report")


def render_pdf(html: str) -> bytes:
    """The PDF of a report document (WeasyPrint; A4, the document's own print stylesheet). Deterministic: the
    same HTML gives the same bytes (no creation date is written)."""
    import weasyprint  # type: ignore[import-untyped]  # deferred: it loads Pango and fonts, which only the PDF needs

    return bytes(weasyprint.HTML(string=html).write_pdf())
