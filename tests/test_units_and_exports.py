"""One unit for d chosen by the user (`?d_unit=mm|cm` on the session page and /plan), CSV numbers to their
unit's resolution, `vantage plan` best first and marked, and the planner's "did you mean" for a mistyped key."""

from __future__ import annotations

import csv
import io
import json
import re
from typing import Any

import pytest
from click.testing import CliRunner

from tests.browser_support import chromium_page, live_server  # noqa: F401
from tests.factories import make_synthetic_session
from vantage.cli.main import cli
from vantage.cli.plan import ranked
from vantage.core.plan_cell import cell_from_dict
from vantage.errors import InvalidInputError
from vantage.services import placements as pl
from vantage.web.filters import d_length, d_prose

SMALL_RAIL = {"candidates": {"rail": {"start_mm": [-840, -1050, 385], "direction": [1, 0, 0],
                                      "length_mm": 1330, "step_mm": 133}}}


# --- the planner's keys -------------------------------------------------------------------------------------

@pytest.mark.parametrize(("cell", "hint"), [
    ({"cornr_noise_px": 0.02}, "did you mean corner_noise_px?"),
    ({"averagin_n": 2}, "did you mean averaging_n?"),
    ({"visibility": {"min_stop": 4}}, "did you mean min_stops?"),
    ({"candidates": {"rial": {}}}, "did you mean rail?"),
])
def test_a_mistyped_key_gets_the_closest_known_one(cell: dict, hint: str) -> None:
    with pytest.raises(InvalidInputError) as err:
        cell_from_dict(cell)
    assert hint in str(err.value)


def test_the_top_level_message_lists_the_planners_own_keys() -> None:
    with pytest.raises(InvalidInputError) as err:
        cell_from_dict({"cornr_noise_px": 0.02})
    message = str(err.value)
    assert message.startswith("unknown cell field 'cornr_noise_px'")
    for key in ("candidates", "corner_noise_px", "averaging_n", "intrinsics", "visibility", "camera", "rail"):
        assert key in message.split("known here:")[1], key
    with pytest.raises(InvalidInputError) as far:  # nothing close: no guess, still the list
        cell_from_dict({"zzzzzz": 1})
    assert "did you mean" not in str(far.value) and "corner_noise_px" in str(far.value)


def test_scenario_keys_still_pass_and_their_own_typos_are_still_named() -> None:
    assert cell_from_dict({"camera": {"lens_mm": 8.0}, "corner_noise_px": 0.03}).noise.corner_noise_px == 0.03
    with pytest.raises(InvalidInputError, match="camera.lens_m"):
        cell_from_dict({"camera": {"lens_m": 8.0}})


# --- vantage plan -------------------------------------------------------------------------------------------

def test_cli_plan_prints_the_best_first_and_marks_it(tmp_path) -> None:
    path = tmp_path / "cell.json"
    path.write_text(json.dumps(SMALL_RAIL))
    out = json.loads(CliRunner().invoke(cli, ["plan", str(path), "--json"]).output)
    result = CliRunner().invoke(cli, ["plan", str(path)])
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if re.match(r"^[* ] d = ", line)]
    assert len(rows) == len(out["candidates"]) == 11
    assert rows[0].startswith("* ") and all(r.startswith("  ") for r in rows[1:])
    shown = [float(re.match(r"^[* ] d = (-?\d+) mm", r).group(1)) for r in rows]
    assert shown[0] == round(out["best"]["d_mm"])
    assert shown == [round(c["d_mm"]) for c in ranked(out["candidates"])]
    errors = [c["predicted_overall_mm"] for c in ranked(out["candidates"]) if c["usable"]]
    assert errors == sorted(errors) and len(errors) >= 2
    lines = result.output.splitlines()
    assert lines.index(next(x for x in lines if x.startswith("best:"))) < lines.index(rows[0])


def test_ranked_puts_the_unusable_last_in_their_order() -> None:
    def c(d: float, usable: bool, err: float | None) -> dict[str, Any]:
        return {"d_mm": d, "usable": usable, "predicted_overall_mm": err}
    got = ranked([c(0, False, None), c(1, True, 0.3), c(2, True, 0.1), c(3, False, None), c(4, True, 0.2)])
    assert [x["d_mm"] for x in got] == [2, 4, 1, 0, 3]


# --- CSV ----------------------------------------------------------------------------------------------------

def test_csv_numbers_keep_their_units_resolution() -> None:
    assert pl.csv_number("d_mm", 299.99999999999994) == "300.000"
    assert pl.csv_number("overall_error_mm", 0.123456789) == "0.123"
    assert pl.csv_number("rms_px", 0.0312345678) == "0.0312"
    assert pl.csv_number("tilt_deg", 12.345678) == "12.3457"
    assert pl.csv_number("delta_y_mean_mm", -0.0000004) == "0.000"  # no negative zero
    assert pl.csv_number("delta_y_mean_mm", -1.25) == "-1.250"
    for c in pl.COLUMNS:  # every number of placements.csv has a rule
        if c.type is float:
            assert c.name.rsplit("_", 1)[-1] in pl.CSV_DECIMALS, c.name


def test_placements_csv_rounds_numbers_and_still_defuses_formulas(db_factory, migrated) -> None:
    make_synthetic_session(db_factory, migrated.data_dir, name="=HYPERLINK(\"x\")")
    with db_factory() as db:
        _, rows = pl.query_placements(db, pl.PlacementFilter(), "date", True, 0, 100)
    text = pl.placements_csv(rows)
    table = list(csv.DictReader(io.StringIO(text)))
    assert len(table) == 3
    for row in table:
        assert row["session"].startswith("'=")  # the formula stays text
        for name in ("d_mm", "delta_y_mean_mm", "overall_error_mm", "rms_px"):
            if row[name]:
                decimals = len(row[name].split(".")[1])
                assert decimals == pl.CSV_DECIMALS[name.rsplit("_", 1)[-1]], (name, row[name])
                assert not row[name].startswith("'"), row[name]  # a negative number is not a formula
    assert not any(re.search(r"\d\.\d{5,}", v) for r in table for k, v in r.items() if k != "created_at")


# --- d on the pages -----------------------------------------------------------------------------------------

def test_d_length_in_either_unit() -> None:
    assert d_length(300.0, "mm", True) == "300 mm" and d_length(300.0, "cm", True) == "30.0 cm"
    assert d_length(-12.0, "cm") == "-1.2" and d_length(None, "cm") == "—"
    with pytest.raises(InvalidInputError, match="'inch'"):
        d_length(1.0, "inch")


def test_the_analysis_sentences_follow_the_unit() -> None:
    text = ("Mount the camera 12.3 cm from LOC1 (95 % interval -1.5 … 20.0 cm); f = 0.0805 mm of ΔY per cm "
            "of travel, 3.0 mm off.")
    assert d_prose(text, "mm") == ("Mount the camera 123 mm from LOC1 (95 % interval -15 … 200 mm); f = 0.0805 mm "
                                   "of ΔY per cm of travel, 3.0 mm off.")
    assert d_prose(text, "cm") == text and d_prose(None, "mm") == ""


def test_session_page_shows_d_in_the_chosen_unit(client, db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir).session_id
    url = client.app.url_path_for("session_page", session_id=str(sid))
    mm, cm = client.get(url, params={"d_unit": "mm"}).text, client.get(url, params={"d_unit": "cm"}).text
    assert client.get(url).text == cm  # cm unless asked
    head = re.compile(r'<table class="data" id="locations">\s*<thead><tr><th>Location</th><th>(.*?)</th>')
    assert head.search(mm).group(1) == "d (mm)" and head.search(cm).group(1) == "d (cm)"
    cell = re.compile(r'<tr data-location="LOC2">\s*<td>LOC2</td>\s*<td>(.*?)</td>')
    assert cell.search(mm).group(1) == "300" and cell.search(cm).group(1) == "30.0"  # LOC2 at 300 mm
    assert " cm" not in re.sub(r"mm per cm|mm/cm|d_unit=cm|>cm<|value=\"cm\"", "", mm.split("<h2>Locations")[0])
    assert '<option value="cm" selected>' in cm and '<option value="mm" selected>' in mm  # the selector
    assert f"/sessions/{sid}/report.html?d_unit=mm" in mm  # the report downloads in the page's unit
    assert client.get(url, params={"d_unit": "inch"}).status_code == 422
    plan = client.get(client.app.url_path_for("plan_page"), params={"d_unit": "mm"}).text
    assert "<th>d (mm)</th>" in plan and '<option value="mm" selected>' in plan
    assert "<th>d (cm)</th>" in client.get(client.app.url_path_for("plan_page")).text
    listing = client.get(client.app.url_path_for("sessions_page"), params={"d_unit": "mm"}).text
    assert "<th>d (mm)</th>" in listing and "<td>300</td>" in listing  # the list's latest answer too


@pytest.mark.browser
def test_plan_page_unit_is_remembered_and_an_error_hides_the_old_plan(live_server, chromium_page) -> None:  # noqa: F811
    page = chromium_page
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{live_server.url}/plan")
    page.fill("#cell-json", json.dumps(SMALL_RAIL))
    page.click("#plan-submit")
    page.wait_for_function("() => document.body.dataset.planReady === '1'", timeout=60_000)
    assert page.locator("#plan-result").is_visible()
    # a typo: the message guesses the key, and the previous plan is gone from the page
    page.fill("#cell-json", '{"cornr_noise_px": 0.02}')
    page.click("#plan-submit")
    page.wait_for_function("() => document.body.dataset.planReady === 'error'", timeout=30_000)
    assert "did you mean corner_noise_px?" in page.locator("#plan-error").text_content()
    assert not page.locator("#plan-result").is_visible() and not page.locator("#plan-candidates").is_visible()
    # mm chosen: the page reloads in mm, and /plan opened bare (cm by default) comes back in mm
    page.select_option("#d-unit", "mm")
    page.wait_for_url("**/plan?d_unit=mm")
    page.goto(f"{live_server.url}/plan")
    page.wait_for_url("**/plan?d_unit=mm")
    page.fill("#cell-json", json.dumps(SMALL_RAIL))
    page.click("#plan-submit")
    page.wait_for_function("() => document.body.dataset.planReady === '1'", timeout=60_000)
    assert not page.locator("#plan-error").is_visible()
    titles = page.locator("#plan-map .xtitle").all_text_contents()
    assert titles == ["d along the rail (mm)"], titles
    assert page.locator("#plan-candidates thead th").nth(1).text_content() == "d (mm)"
    d_cells = page.locator("#plan-candidates tbody tr td:nth-child(2)").all_text_contents()
    assert d_cells[:3] == ["0", "133", "266"], d_cells
    assert re.match(r"Best candidate: d = \d+ mm, ", page.locator("#plan-best").text_content())
    assert errors == []


@pytest.mark.browser
def test_session_page_chart_follows_the_unit(live_server, chromium_page, db_factory) -> None:  # noqa: F811
    sid = make_synthetic_session(db_factory, live_server.settings.data_dir).session_id
    page = chromium_page
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.route("**/viewer/**", lambda route: route.abort())  # the embedded viewer is not under test here
    page.goto(f"{live_server.url}/sessions/{sid}")
    page.select_option("#d-unit", "mm")
    page.wait_for_url(f"**/sessions/{sid}?d_unit=mm")
    page.wait_for_selector("#dy-chart .xtitle")
    assert page.locator("#dy-chart .xtitle").text_content() == "d along the rail from LOC1 at 0 mm (mm)"
    xs = page.evaluate("document.getElementById('dy-chart').data[0].x")
    assert xs == [0, 300, 600]  # the locations at 0, 300 and 600 mm
    assert re.fullmatch(r"Move the camera \d+ mm from LOC1 .*\.", page.inner_text("#move-sentence"))
    assert errors == []
