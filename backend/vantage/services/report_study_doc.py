"""The report document's frame-processing sections (`services.report_document`): the frame-averaging table (the
filter study's mean×N rows) and the image-filter study, each row with its criterion ± σ (mm), its difference
from the leader with the paired interval that decides "within the noise" (`vantage.core.filter_text`, the cell
the page and `vantage report` print), and the stops every candidate was scored on.
"""

from __future__ import annotations

from vantage.core.filter_text import vs_leader_text
from vantage.services.report_charts import PALETTE, Bars, Series, bar_chart, xy_chart
from vantage.services.report_html import JSONObject, esc, num, section, table


def _criterion(t: JSONObject) -> str:
    """An averaging row's criterion with its paired-bootstrap σ (mm), as the filter study prints it."""
    value = num(t.get("criterion_value"), 4)
    return value + (f" ± {num(t['criterion_sigma'], 4)}" if t.get("criterion_sigma") is not None else "")


def averaging_section(r: JSONObject) -> str:
    """The "Frame averaging" section: each location's mean×N rows of its filter study, chart and table."""
    locs = [loc for loc in r["locations"] if loc["averaging"]]
    if not locs:
        return ""
    series, tables = [], []
    for i, loc in enumerate(locs):
        leader = f" {esc((loc.get('filters') or {}).get('leader'))}" if (loc.get("filters") or {}).get("leader") else ""
        tracker = any(t["overall_mm"] is not None for t in loc["averaging"])
        ys = [t["overall_mm"] if tracker else t["pose_scatter_mm"] for t in loc["averaging"]]
        pts = [(t["n_frames"], y) for t, y in zip(loc["averaging"], ys, strict=True) if y is not None]
        series.append(Series(f"{loc['label']}: {'overall error' if tracker else 'pose scatter'} (mm)",
                             [x for x, _ in pts], [y for _, y in pts], kind="lines+markers",
                             color=PALETTE[i % len(PALETTE)]))
        rows = [[f"{t['n_frames']}{' ★ recommended' if t['is_best'] else ''}", num(t["ex_mm"]), num(t["ey_mm"]),
                 num(t["ez_mm"]), num(t["overall_mm"]), _criterion(t), esc(_vs_leader(t)),
                 "yes" if t.get("within_noise") else ("no" if t.get("within_noise") is not None else "—"),
                 num(t["corner_scatter_px"], 4), num(t["pose_scatter_mm"], 4)] for t in loc["averaging"]]
        tables.append(table(["frames averaged N", "Ex (mm)", "Ey (mm)", "Ez (mm)", "overall (mm)",
                              "criterion ± σ (mm)", f"vs leader{leader} (mm)", "within noise",
                              "corner scatter (px)", "pose scatter (mm)"],
                            rows, cls="averaging",
                             caption=f"{esc(loc['label'])}: criterion {esc(loc['averaging'][0]['criterion'])}"))
    chart = xy_chart("Frame averaging: error against frames averaged per stop", "frames averaged per stop, N "
                     "(log scale)", "error (mm)", series, x_log=True)
    return section("doc-averaging", "Frame averaging", chart + "".join(tables))


def _vs_leader(row: JSONObject) -> str:
    """A filter-study row's "vs leader" cell (`vantage.core.filter_text.vs_leader_text`): Δ mm and its interval."""
    low, high = row.get("vs_leader_low_mm"), row.get("vs_leader_high_mm")
    return vs_leader_text(row.get("vs_leader_mm"), None if low is None or high is None else (low, high),
                          row.get("vs_leader_draws"), bool(row.get("is_leader")), row.get("vs_leader_behind"))


def filters_section(r: JSONObject) -> str:
    """The "Image filter study" section: each location's chart and table, its recommendation and stops note."""
    locs = [loc for loc in r["locations"] if loc.get("filters") and loc["filters"].get("rows")]
    if not locs:
        return section("doc-filters", "Image filter study", "<p>No filter study in this session.</p>")
    parts = []
    for loc in locs:
        fs = loc["filters"]
        rows = fs["rows"]
        unit = "mm" if "mm" in fs["criterion"] else ("px" if "px" in fs["criterion"] else "as the criterion")
        parts.append(bar_chart(f"{loc['label']}: filter study, {fs['criterion']}", "filter (no bar: not computed)",
                               f"criterion ± 1 σ, bootstrap ({unit})", [x["filter"] for x in rows],
                               [Bars("criterion value", [x["criterion_value"] for x in rows], color=PALETTE[0],
                                     err=[x["criterion_sigma"] for x in rows])]))
        best = fs.get("best") or {}
        parts.append(table(
            ["filter", "images (detected)", "Ex (mm)", "Ey (mm)", "Ez (mm)", "criterion ± σ", "corner shift (px)",
             "cost (ms / frame)", "cost (× decode)", f"vs leader (mm, {fs['confidence']:.0%} paired interval)",
             "within noise"],
            [[esc(x["filter"]) + (" ★" if x["is_best"] else ""), f"{x['groups']} ({x['detected']})",
              num(x["ex_mm"]), num(x["ey_mm"]), num(x["ez_mm"]),
              num(x["criterion_value"], 4) + (f" ± {num(x['criterion_sigma'], 4)}"
                                               if x.get("criterion_sigma") is not None else ""),
              num(x["corner_shift_px"], 4), num(x["cost_ms"], 1), num(x["cost_ratio"], 2), esc(_vs_leader(x)),
              "yes" if x["within_noise"] else "no"] for x in rows], cls="filter-study",
            caption=(f"{esc(loc['label'])}: recommended {esc(best.get('filter', 'none'))}: {esc(fs['basis'])}. "
                     f"{esc(fs['stops_note'])}")))
    return section("doc-filters", "Image filter study", "".join(parts))
