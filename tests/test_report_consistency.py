"""One report, one set of numbers: on the demo's scene (6 locations, 8 stops, tracker and robot) every figure
that appears in two places — the session page, the report JSON, `vantage report` (JSON and text), the home
page — is the same number, and every interval a sentence cites is the one printed beside it."""

from __future__ import annotations

import html
import json
import re

import pytest
from click.testing import CliRunner

from tests.sessions_support import wait_for_job
from vantage.cli.main import cli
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
    assert r.status_code == 202 and wait_for_job(client, r.json()["job_url"])["status"] == "done"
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
