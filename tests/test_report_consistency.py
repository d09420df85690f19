"""One report, one set of numbers: on the demo's scene (6 locations, 8 stops, tracker and robot: the robot
session, its hand-eye included) and on a burst session (the frame-processing study) every figure that appears
in two places — the session page, the report JSON, `vantage report` (JSON and text), the home page — is the
same number, and every interval or figure a sentence cites is the one printed beside it."""

from __future__ import annotations

import html
import json
import re

import pytest
from click.testing import CliRunner

from tests.sessions_support import wait_for_job
from tests.test_filter_choice import marks_break_the_rule
from vantage.cli.main import cli
from vantage.core.filter_text import vs_leader_text
from vantage.settings import get_settings

pytestmark = pytest.mark.slow

INTERVAL = re.compile(r"(-?\d+\.\d) … (-?\d+\.\d) cm")


def _cli(args: list[str]) -> str:
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


def _text(page: str, element_id: str, end: str = "(?:span|strong|p)") -> str:
    m = re.search(rf'id="{element_id}"[^>]*>(.*?)</{end}>', page, re.S)
    assert m is not None, element_id
    return html.unescape(re.sub(r"<[^>]+>", "", m.group(1))).strip()


@pytest.fixture
def demo(client, simulated, migrated, monkeypatch) -> tuple[int, dict]:
    _, zip_path = simulated(locations=6, stops=8, path="pickplace", robot=True)  # `vantage demo`'s scene
    r = client.post("/api/v1/sessions/import", files={"archive": ("demo.zip", zip_path.read_bytes(),
                                                                  "application/zip")})
    assert r.status_code == 202 and wait_for_job(client, r.json()["job_url"], timeout_s=900)["status"] == "done"
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.resolved_database_url)
    get_settings.cache_clear()
    yield r.json()["session_id"], client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()
    get_settings.cache_clear()


def test_every_figure_in_two_places_is_the_same_number(client, demo) -> None:
    sid, report = demo
    # the CLI's JSON is the API's document, number for number
    assert json.loads(_cli(["report", str(sid), "--json"])) == report
    page = client.get(f"/sessions/{sid}").text
    embedded = re.search(r'<script id="report-data" type="application/json">(.*?)</script>', page, re.S)
    assert embedded is not None and json.loads(embedded.group(1)) == report

    rec = report["recommendation"]
    assert rec is not None and rec["d_mm"] is not None and rec["interval_mm"] is not None
    lo, hi = rec["interval_mm"]
    printed = f"{lo / 10:.1f} … {hi / 10:.1f} cm"
    assert _text(page, "rec-d") == f"{rec['d_mm'] / 10:.1f} cm"
    assert _text(page, "rec-interval") == printed
    # the headline sentence cites the interval printed under it, which includes the stated σ of d
    assert INTERVAL.findall(rec["summary"]) == [tuple(printed.removesuffix(" cm").split(" … "))]
    assert f"± {rec['d_sigma_mm']:g} mm (1σ) for the measured d" in rec["summary"]
    assert rec["summary"] in html.unescape(page)
    assert rec["summary"] in " ".join(_cli(["report", str(sid)]).split()) or rec["summary"][:60] in _cli(
        ["report", str(sid)])
    # the home page shows the same position and interval beside the same headline
    home = html.unescape(client.get("/").text)
    assert f"{rec['d_mm'] / 10:.1f} cm from {rec['from_location']}, 95 % interval {printed}" in home
    assert rec["summary"] in home

    # every interval a caveat cites is one printed with the estimates (or the headline's)
    estimates = {f"{e['interval_mm'][0] / 10:.1f} … {e['interval_mm'][1] / 10:.1f} cm"
                 for e in rec["estimates"].values() if e.get("interval_mm")} | {printed}
    shown = " ".join(_text(page, "d0-estimates", "ul").split())
    for e in estimates - {printed}:
        assert e in shown, (e, shown)
    for caveat in rec["conflicts"]:
        for a, b in INTERVAL.findall(caveat):
            assert f"{a} … {b} cm" in estimates, (caveat, estimates)

    # the frame processing: one answer, the same in the recommendation, the report and the page
    if rec["averaging"] is not None:
        assert report["filter_recommendation"] == rec["averaging"]

    # check messages use the counts of the solve they describe; each warning once
    joint = sum(loc["n_views"] for loc in report["locations"] if loc["calibration"]
                and loc["calibration"]["source"] == "images")
    assert report["intrinsics"]["mode"] == "shared"
    for loc in report["locations"]:
        checks = (loc["calibration"] or {}).get("checks")
        if not checks:
            continue
        n_check = next(c for c in checks["checks"] if c["name"] == "n_views")
        assert n_check["value"] == joint and n_check["message"].startswith(f"{joint} views")
        assert f"{loc['n_views']} of them at {loc['label']}" in n_check["message"]
        warnings = checks["warnings"]
        assert len(warnings) == len(set(warnings)), warnings
        for w in warnings:
            m = re.match(r"(\d+) views: more than", w)
            assert m is None or int(m.group(1)) == joint, (w, joint)
        assert warnings == loc["calibration"]["verdict"]["warnings"]
        # shown once on the page: under the checks, not again under the verdict
        for w in set(warnings):
            assert html.unescape(page).count(f"warning: {w}") <= sum(
                1 for x in report["locations"] if w in (((x["calibration"] or {}).get("checks") or {})
                                                        .get("warnings") or []))

    # the robot's hand-eye: the page's table and `vantage report`'s line carry the report's numbers
    text = _cli(["report", str(sid)])
    solved = [loc for loc in report["locations"] if loc["handeye"] and "message" not in loc["handeye"]]
    assert len(solved) == len(report["locations"])  # the demo's robot: every location has its hand-eye
    for loc in solved:
        h = loc["handeye"]
        key = h.get("camera_transform") or "base_from_cam"
        x, y, z = (row[3] for row in h[key][:3])
        table = _block(page, r'<table class="data" id="handeye-table">', "</table>")
        row = _cells(_block(table, rf'<tr data-location="{re.escape(loc["label"])}">', "</tr>"))
        assert row[1:5] == [f"{h[k]:.3f}" for k in ("overall_mm", "rms_mm", "max_mm", "loo_overall_mm")], row
        assert row[7].startswith(f"{x:.1f}, {y:.1f}, {z:.1f}"), row
        line = next(ln for ln in _cli_section(text, loc["label"]) if "hand-eye (robot reference)" in ln)
        assert (f"camera at x {x:.1f}, y {y:.1f}, z {z:.1f} mm" in line
                and f"error overall {h['overall_mm']:.3f}, RMS {h['rms_mm']:.3f}, max {h['max_mm']:.3f}, "
                    f"leave-one-out {h['loo_overall_mm']:.3f} mm" in line), line


def _cli_section(text: str, label: str) -> list[str]:
    """The lines of `vantage report`'s block of location `label` (its name alone on a line, to a blank line)."""
    lines = text.splitlines()
    start = lines.index(label)
    end = next((i for i in range(start, len(lines)) if not lines[i].strip()), len(lines))
    return lines[start + 1:end]


def _fmt(value: float | None, digits: int) -> str:
    """A figure as the page and the CLI print it: `digits` decimals, "—" when there is none."""
    return "—" if value is None else f"{value:.{digits}f}"


def _block(page: str, start: str, end: str) -> str:
    """The first piece of `page` from the regex `start` to the next `end` (exclusive)."""
    m = re.search(start + "(.*?)" + re.escape(end), page, re.S)
    assert m is not None, start
    return m.group(1)


def _cells(row_html: str) -> list[str]:
    """The text of each <td> of one table row (tags, hidden helper text and note markers dropped)."""
    cells = re.findall(r"<td[^>]*>(.*?)</td>", row_html, re.S)
    clean = [re.sub(r'<span class="(?:visually-hidden|hint note)"[^>]*>.*?</span>\)?', "", c, flags=re.S)
             for c in cells]
    return [" ".join(html.unescape(re.sub(r"<[^>]+>", " ", c)).replace("★", "").split()) for c in clean]


def _rows(page: str, table_class: str, label: str) -> list[list[str]]:
    """The body rows (cell texts) of the page's `table_class` table of location `label`."""
    body = _block(_block(page, rf'<table class="data {table_class}" data-location="{re.escape(label)}">', "</table>"),
                  "<tbody>", "</tbody>")
    return [_cells(r) for r in re.findall(r"<tr[^>]*>(.*?)</tr>", body, re.S)]


def test_a_burst_session_shows_one_frame_processing_answer_everywhere(client, simulated, migrated,
                                                                       monkeypatch) -> None:
    """A burst session (tracker, 3 locations × 4 stops, 8 frames per stop): every filter-study figure on the page,
    in the report JSON and in `vantage report` is the same number; the averaging table is the filter study's
    mean×N rows; the one recommendation (filter and N) is the same in every place; the number a basis
    sentence cites is the leader's printed criterion."""
    _, zip_path = simulated(locations=3, stops=4, burst=8)
    r = client.post("/api/v1/sessions/import", files={"archive": ("b.zip", zip_path.read_bytes(), "application/zip")})
    assert r.status_code == 202 and wait_for_job(client, r.json()["job_url"], timeout_s=900)["status"] == "done"
    sid = r.json()["session_id"]
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.resolved_database_url)
    get_settings.cache_clear()
    try:
        report = client.get(f"/api/v1/sessions/{sid}/report").json()
        assert json.loads(_cli(["report", str(sid), "--json"])) == report
        text = _cli(["report", str(sid)])
    finally:
        get_settings.cache_clear()
    page = client.get(f"/sessions/{sid}").text
    embedded = re.search(r'<script id="report-data" type="application/json">(.*?)</script>', page, re.S)
    assert embedded is not None and json.loads(embedded.group(1)) == report

    studied = [loc for loc in report["locations"] if loc["filters"]]
    assert len(studied) == 3
    for loc in studied:
        fs, label = loc["filters"], loc["label"]
        section = _cli_section(text, label)
        shown = _rows(page, "filter-study", label)
        assert [row[0] for row in shown] == [row["filter"] for row in fs["rows"]]
        by_name = {}
        for row, cells in zip(fs["rows"], shown, strict=True):
            criterion = _fmt(row["criterion_value"], 4) + (f" ± {row['criterion_sigma']:.4f}"
                                                           if row["criterion_sigma"] is not None else "")
            assert cells[5] == criterion and cells[2:5] == [_fmt(row[k], 3) for k in ("ex_mm", "ey_mm", "ez_mm")]
            vs = vs_leader_text(row["vs_leader_mm"], None if row["vs_leader_low_mm"] is None else (
                row["vs_leader_low_mm"], row["vs_leader_high_mm"]), row["vs_leader_draws"], row["is_leader"],
                row["vs_leader_behind"])
            assert cells[12] == vs and cells[13] == ("yes" if row["within_noise"] else "no")
            by_name[row["filter"]] = cells
            # the CLI's filter table: the same criterion and σ on the filter's line, and the same "vs leader"
            line = next(ln.strip() for ln in section if ln.strip().startswith(row["filter"] + " "))
            assert line[len(row["filter"]):].split()[:2] == [_fmt(row["criterion_value"], 4),
                                                             _fmt(row["criterion_sigma"], 4)], line
            assert f" {vs} " in f" {line} ", (vs, line)
            if row["within_noise"] and not row["is_leader"]:  # the basis cites the figure that placed it
                assert f"{row['filter']} ({vs.split(' (')[0]} mm, interval " in fs["basis"]
        # the averaging table is the mean×N rows of that study, number for number
        family = [row for row in fs["rows"] if row["kind"] == "mean"]
        assert [t["n_frames"] for t in loc["averaging"]] == sorted(row["n_frames"] for row in family)
        for t, cells in zip(loc["averaging"], _rows(page, "averaging", label), strict=True):
            assert cells[0] == str(t["n_frames"]) and cells[5] == by_name[f"mean×{t['n_frames']}"][5]
            assert cells[6] == by_name[f"mean×{t['n_frames']}"][12]  # the same "vs leader" cell
            assert cells[4] == _fmt(t["overall_mm"], 3)
        # one recommendation: the caption, the ★, the CLI's "recommended" line, the stored best_filter
        best = fs["best"]["filter"]
        assert loc["best_filter"] == best and f"Recommended: {best}" in html.unescape(page)
        assert [row["filter"] for row in fs["rows"] if row["is_best"]] == [best]
        assert any(ln.strip().startswith(best + " ") and ln.rstrip().endswith("recommended") for ln in section)
        # the figure the basis sentence cites is the leader's printed criterion
        leader = next(row for row in fs["rows"] if row["is_leader"])
        assert f"({leader['criterion_value']:.4f} mm)" in fs["basis"] and fs["basis"] in text
        # the leader is the least printed criterion, every row scored on the same stops (said in the criterion),
        # and the within-the-noise marks follow the printed criterion: none within is worse than one outside
        scored = [row for row in fs["rows"] if row["criterion_value"] is not None]
        assert leader["criterion_value"] == min(row["criterion_value"] for row in scored)
        assert "stops where every compared candidate found the board" in fs["criterion"]
        inside = [row["criterion_value"] for row in scored if row["within_noise"]]
        outside = [row["criterion_value"] for row in scored if not row["within_noise"]]
        assert not outside or max(inside) <= min(outside), (label, inside, outside)
        # every mark is the rule over the printed paired intervals; the stops scored on are stored and said
        assert marks_break_the_rule(fs["rows"]) == [], label
        assert fs["common_stops"] is not None and set(fs["common_stops"]) <= set(fs["stops"])
        assert fs["stops_note"] in html.unescape(page) and fs["stops_note"] in text
    # the frame processing of the recommended spot: one filter and its N, the same in every place
    fr = report["filter_recommendation"]
    assert fr is not None and fr == (report["recommendation"] or {}).get("averaging", fr)
    # "not settled" only where the two locations either side of the spot choose different filters
    assert ("not settled" in fr["basis"]) == (len(fr["from_locations"]) == 2)
    assert ("not settled" in text.split("Frame processing for the recommended spot")[0]) == (
        len(fr["from_locations"]) == 2)
    assert f"Frame processing for the recommended spot: {fr['filter']}, N = {fr['n_frames']}" in text
    if report["recommendation"] and report["recommendation"]["averaging"]:
        assert _text(page, "rec-averaging").startswith(f"{fr['filter']}, N = {fr['n_frames']} frame")
