"""One location's part of the report document (`services.report_document`): its quality checks, intrinsics,
views (reprojection RMS per view, px; image coverage), registration to the tracker (tracker_from_cam, errors
mm in the tracker frame) and hand-eye result (base_from_cam: 4×4 with translation mm, roll/pitch/yaw and
σ in degrees, quaternion). d in the reader's unit (`report_html.Units`), other lengths mm.
"""

from __future__ import annotations

import math

import numpy as np

from vantage.core.rotation import zyx_from_matrix
from vantage.services.report_charts import PALETTE, Bars, bar_chart, heatmap
from vantage.services.report_html import JSONObject, Units, esc, num, table

RMS_LIMIT_PX = 0.5  # the reprojection-RMS check's limit (vantage.core.quality), drawn on the per-view charts


def location_section(loc: JSONObject, u: Units) -> str:
    """The section of location `loc` (a `ReportLocation` as JSON), on a page of its own in print."""
    return (f'<section class="location" id="doc-location-{esc(loc["label"])}"><h2>Location {esc(loc["label"])}'
            f"{' (reference)' if loc['is_reference'] else ''}, d = {u.d(loc['d_mm'], True)}</h2>"
            "<h3>Quality checks</h3>" + _checks(loc) + _intrinsics(loc) + "<h3>Views</h3>" + _view_charts(loc)
            + "<h3>Registration to the tracker</h3>" + _registration(loc) + handeye_html(loc) + "</section>")


def _checks(loc: JSONObject) -> str:
    cal = loc.get("calibration")
    if not cal:
        return "<p>No calibration.</p>"
    judged = cal.get("checks")
    if not judged:
        return f"<p>Imported calibration ({esc(cal.get('source_format'))}): not judged.</p>"
    rows = [[esc(c["name"]), esc(c["kind"]), esc(c["status"]), num(c.get("value"), 3), num(c.get("threshold"), 3),
             esc(c["message"]) + (f": <em>{esc(c['action'])}</em>" if c.get("action") else "")]
            for c in judged["checks"]]
    warnings = "".join(f'<p class="warn">warning: {esc(w)}</p>' for w in judged.get("warnings") or [])
    return table(["check", "kind", "status", "value", "limit", "message"], rows, cls="checks") + warnings


def _intrinsics(loc: JSONObject) -> str:
    c = loc.get("calibration")
    if not c:
        return ""
    std = c.get("std") or {}
    rows = [[f"{k} (px)", num(c[k], 3), num(std.get(k), 3)] for k in ("fx", "fy", "cx", "cy")]
    names = [k for k in std if k not in ("fx", "fy", "cx", "cy")]
    for i, value in enumerate(c["dist"]):
        name = names[i] if i < len(names) else f"dist[{i}]"
        rows.append([esc(name), num(value, 5), num(std.get(name), 5)])
    return (table(["parameter", "value", "σ"], rows, cls="params",
                   caption=f"Intrinsics ({esc(c['source'])}; model {esc(c['dist_model'])}; image "
                           f"{c['image_size'][0]} × {c['image_size'][1]} px; RMS {num(c.get('rms_px'), 3, 'px')})"))


def _view_charts(loc: JSONObject) -> str:
    used = sorted((v for v in loc["views"] if v["detected"] and not v["excluded"] and v["rms_px"] is not None),
                  key=lambda v: -v["rms_px"])
    out = []
    if used:
        out.append(bar_chart(f"{loc['label']}: reprojection error per view, worst first", "stop (view)",
                             "RMS reprojection error (px)", [v["stop"] for v in used],
                             [Bars("RMS of a view in the solve (px)", [v["rms_px"] for v in used])],
                             limit=(RMS_LIMIT_PX, f"limit {RMS_LIMIT_PX} px (the RMS check)")))
    counts = ((loc.get("calibration") or {}).get("verdict") or {}).get("coverage_counts")
    if counts:
        w, h = loc["calibration"]["image_size"]
        out.append(heatmap(f"{loc['label']}: image coverage by corners ({len(counts[0])} × {len(counts)} cells)",
                           "image u (px)", "image v (px, top = 0)", counts, w, h))
    views = [[esc(v["stop"]), "yes" if v["detected"] else esc(f"no ({v['failure_reason']})"),
              "yes" if v["excluded"] else "no", num(v["rms_px"], 3), num(v["delta_y_mm"], 3),
              f'<span class="hash">{esc((v["image_sha256"] or "—")[:16])}</span>'] for v in loc["views"]]
    out.append(table(["stop", "board found", "excluded", "RMS (px)", "Δy (mm)", "image SHA-256 (first 16)"], views,
                      cls="views"))
    return "".join(out)


def _registration(loc: JSONObject) -> str:
    g = loc.get("registration")
    if not g:
        return "<p>Not registered to the tracker.</p>"
    geo = loc.get("registration_geometry") or {}
    stops = sorted(g["per_stop"], key=lambda s: -s["norm_mm"])
    chart = bar_chart(f"{loc['label']}: detection error per stop against the tracker, worst first", "stop",
                      "‖e‖ (mm)", [s["stop"] for s in stops],
                      [Bars("‖e‖ of the fit over all stops (mm)", [s["norm_mm"] for s in stops]),
                       Bars("leave-one-out ‖e‖ (mm)", [s["loo_mm"] for s in stops], color=PALETTE[1])])
    pose = table(["α (°)", "β (°)", "γ (°)", "x (mm)", "y (mm)", "z (mm)"],
                  [[num(g["alpha_deg"], 4), num(g["beta_deg"], 4), num(g["gamma_deg"], 4), num(g["x_mm"], 3),
                    num(g["y_mm"], 3), num(g["z_mm"], 3)]], cls="tracker-from-cam",
                  caption=f"tracker_from_cam ({esc(g['method'])}, {len(g['per_stop'])} stops): "
                          "R = Rz(α)·Ry(β)·Rx(γ), p_tracker = R·p_cam + t")
    summary = table(["figure", "value (mm)"], [
        ["Ex, Ey, Ez (mean |e| per axis)", f"{num(g['ex_mm'])}, {num(g['ey_mm'])}, {num(g['ez_mm'])}"],
        ["overall (mean ‖e‖)", num(g["overall_mm"])], ["RMS ‖e‖", num(g["rms_mm"])],
        ["max ‖e‖", num(g["max_mm"])], ["leave-one-out mean ‖e‖", num(g["loo_overall_mm"])],
        ["singular values of the centred stops", ", ".join(num(s, 1) for s in g["singular_values_mm"])],
    ], cls="registration-summary kv")
    per = table(["stop", "ex (mm)", "ey (mm)", "ez (mm)", "‖e‖ (mm)", "leave-one-out ‖e‖ (mm)"],
                 [[esc(s["stop"]), num(s["ex_mm"]), num(s["ey_mm"]), num(s["ez_mm"]), num(s["norm_mm"]),
                   num(s["loo_mm"])] for s in stops], cls="per-stop")
    note = f'<p class="{"warn" if g["degenerate"] else "meta"}">{esc(geo.get("geometry_note") or "")}</p>'
    return pose + summary + note + chart + per


def handeye_html(loc: JSONObject) -> str:
    """The hand-eye part of a location's section: base_from_cam as 4×4, rpy, quaternion and σ; "" without one."""
    h = loc.get("handeye")
    if not h:
        return ""
    if h.get("message"):
        return f"<h3>Hand-eye</h3><p>{esc(h['message'])}</p>"
    T = np.asarray(h["base_from_cam"], dtype=float)
    yaw, pitch, roll = (math.degrees(a) for a in zyx_from_matrix(T[:3, :3]))
    from scipy.spatial.transform import Rotation  # here: scipy.spatial costs every importer of the API ≈ 38 MB

    qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
    if qw < 0:  # one of the two equal quaternions: w ≥ 0
        qx, qy, qz, qw = -qx, -qy, -qz, -qw
    sd = h.get("base_from_cam_sd") or {}
    matrix = table(["", "col 1", "col 2", "col 3", "t (mm)"],
                    [[f"row {i + 1}", *(num(v, 6) for v in T[i, :3]), num(T[i, 3], 3)] for i in range(4)],
                    cls="matrix", caption="base_from_cam (4×4; rotation unitless, translation mm): "
                                          "p_base = R·p_cam + t")
    figures = table(["figure", "value"], [
        ["roll γ, pitch β, yaw α (°), R = Rz(α)·Ry(β)·Rx(γ)", f"{num(roll, 4)}, {num(pitch, 4)}, {num(yaw, 4)}"],
        ["quaternion (w, x, y, z)", ", ".join(num(float(q), 6) for q in (qw, qx, qy, qz))],
        ["σ translation x, y, z (mm, jackknife)", ", ".join(num(v, 3) for v in sd.get("translation_mm") or [])
         or "—"],
        ["σ rotation (°, jackknife)", num(sd.get("rotation_deg"), 4)],
        ["error overall / RMS / max / leave-one-out (mm)",
         " / ".join(num(h.get(k), 3) for k in ("overall_mm", "rms_mm", "max_mm", "loo_overall_mm"))],
        ["Ex / Ey / Ez (mm, robot base frame)", " / ".join(num(h.get(k), 3) for k in ("ex_mm", "ey_mm", "ez_mm"))],
        ["method, start, stops", esc(f"{h.get('method')}, {h.get('start')}, {h.get('n_stops')}")],
        ["reprojection RMS (px)", num(h.get("reprojection_rms_px"), 3)],
        ["rotation diversity (°)", num(h.get("rotation_diversity_deg"), 1)],
    ], cls="handeye-figures kv")
    stops = h.get("per_stop") or []
    chart = bar_chart(f"{loc['label']}: hand-eye error per stop (robot base frame)", "stop", "‖e‖ (mm)",
                      [s["stop"] for s in stops], [Bars("‖e‖ (mm)", [s["norm_mm"] for s in stops], color=PALETTE[3])]
                      ) if stops else ""
    warnings = "".join(f'<p class="warn">{esc(w)}</p>' for w in h.get("warnings") or [])
    return "<h3>Hand-eye: the camera in the robot base frame</h3>" + matrix + figures + warnings + chart
