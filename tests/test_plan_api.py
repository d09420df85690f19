"""The planner over HTTP (a cell in the request body; a stored session) and on its page in Chromium."""

from __future__ import annotations

from typing import Any

import pytest

from tests.browser_support import chromium_page, live_server  # noqa: F401
from tests.sessions_support import wait_for_job

RAIL = {"candidates": {"rail": {"start_mm": [-840, -1050, 385], "direction": [1, 0, 0], "length_mm": 1330,
                                "step_mm": 70}}}


def _import(client, zip_path) -> int:
    response = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(),
                                                                         "application/zip")})
    assert response.status_code == 202, response.text
    assert wait_for_job(client, response.json()["job_url"])["status"] == "done"
    return int(response.json()["session_id"])


def test_plan_a_cell_over_http(client) -> None:
    app = client.app
    response = client.post(app.url_path_for("plan_cell"), json=RAIL, params={"seed": 4},
                           headers={"X-Requested-With": "vantage"})
    assert response.status_code == 200, response.text
    plan = response.json()
    assert len(plan["candidates"]) == 20 and plan["best"]["usable"]
    assert plan["delta_y_zero_d_mm"] is not None
    # a candidate at the aim point (no pose), one behind the board: explained in a valid JSON answer
    grid = {"candidates": {"grid": {"x_mm": [0, 0, 1], "y_mm": [-1000, 1000, 1000], "z_mm": [0, 0, 1]}}}
    odd = client.post(app.url_path_for("plan_cell"), json=grid, headers={"X-Requested-With": "vantage"})
    assert odd.status_code == 200, odd.text
    by_y = {round(c["position_mm"][1]): c for c in odd.json()["candidates"]}
    assert by_y[0]["predicted_delta_y_mean_mm"] is None
    assert by_y[0]["reasons"][0].startswith("unusable: camera position")
    assert "back of the board" in " ".join(by_y[1000]["reasons"])
    short_start = {"candidates": {"rail": {**RAIL["candidates"]["rail"], "start_mm": [0, 0]}}}
    for bad, field in ((short_start, "candidates.rail.start_mm"),
                       ({"averaging_n": -1}, "averaging_n"), ({"rail": {"aim": "nowhere"}}, "rail.aim"),
                       ({"bogus": 1}, "bogus")):
        refused = client.post(app.url_path_for("plan_cell"), json=bad, headers={"X-Requested-With": "vantage"})
        assert refused.status_code == 422 and field in refused.json()["detail"], refused.text


def test_plan_a_stored_session(imported_session, client) -> None:
    session_id = imported_session.session_id  # simulated(): 3 locations × 6 stops, pick-and-place, imported
    response = client.get(client.app.url_path_for("plan_session", session_id=session_id))
    assert response.status_code == 200, response.text
    plan = response.json()
    own = plan["own_locations"]
    assert [r["label"] for r in own["rows"]] == ["LOC1", "LOC2", "LOC3"] and own["n"] == 3
    assert own["spearman"] is not None
    # the session's own intrinsics mode (the import's default), said; the note counts the band as drawn
    assert plan["assumptions"]["intrinsics"] == "shared"
    assert plan["assumptions"]["intrinsics_source"] == "the session's own analysis.intrinsics ('shared')"
    inside = sum(r["predicted_overall_p10_mm"] <= r["measured_overall_mm"] <= r["predicted_overall_p90_mm"]
                 for r in own["rows"])
    assert f"{inside} of 3 measured overall errors within" in own["note"]
    report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    for row, loc in zip(own["rows"], report["locations"], strict=True):
        assert row["measured_overall_mm"] == loc["overall_error_mm"]
        # the closed-form ΔY at the location's measured pose equals its measured ΔY within the pose noise
        assert row["predicted_delta_y_mean_mm"] == pytest.approx(loc["delta_y_mean_mm"], abs=1.0)
    assert 0.005 < plan["assumptions"]["corner_noise_px"] < 0.1
    assert plan["assumptions"]["corner_noise_source"].startswith("estimated from the session's")
    assert len(plan["candidates"]) == 61 and plan["best"] is not None
    page = client.get(client.app.url_path_for("plan_page"), params={"session": session_id})
    assert page.status_code == 200 and f"session {session_id}" in page.text
    session_page = client.get(f"/sessions/{session_id}")
    assert f"/plan?session={session_id}" in session_page.text
    missing = client.get(client.app.url_path_for("plan_session", session_id=session_id + 99))
    assert missing.status_code == 404


@pytest.mark.browser
def test_plan_page_draws_the_map_and_explains_bad_input(live_server, chromium_page: Any) -> None:  # noqa: F811
    page = chromium_page
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{live_server.url}/plan")
    page.click("#plan-submit")
    page.wait_for_function("() => document.body.dataset.planReady === '1'", timeout=60_000)
    titles = page.locator("#plan-map .xtitle, #plan-map .ytitle, #plan-map .y2title").all_text_contents()
    assert "d along the rail (cm)" in titles and "overall detection error (mm)" in titles, titles  # cm by default
    assert "ΔY, mean over stops (mm)" in titles
    assert page.locator("#plan-best").text_content().startswith("Best candidate: d = ")
    assert page.locator("#plan-candidates tbody tr").count() == 27
    page.screenshot(path="tests/artifacts/plan_rail.png", full_page=True)
    # a grid: the heat map with its titled axes
    page.fill("#cell-json", '{"candidates": {"grid": {"x_mm": [-600, 600, 200], "y_mm": [-1600, -900, 175], '
                            '"z_mm": [385, 385, 1]}}}')
    page.evaluate("document.body.dataset.planReady = ''")
    page.click("#plan-submit")
    page.wait_for_function("() => document.body.dataset.planReady === '1'", timeout=60_000)
    titles = page.locator("#plan-map .xtitle, #plan-map .ytitle").all_text_contents()
    assert "x of the optical centre (mm)" in titles and "y of the optical centre (mm)" in titles, titles
    assert "ΔY, mean over stops (mm)" in page.locator("#plan-dy .cbtitle").all_text_contents()[0]
    page.screenshot(path="tests/artifacts/plan_grid.png", full_page=True)
    # no usable candidate: said so, the ΔY curve and the table still there
    page.fill("#cell-json", '{"camera": {"lens_mm": 60}}')
    page.evaluate("document.body.dataset.planReady = ''")
    page.click("#plan-submit")
    page.wait_for_function("() => document.body.dataset.planReady === '1'", timeout=60_000)
    assert page.locator("#plan-best").text_content() == "No usable candidate."
    assert "the board leaves the image" in page.locator("#plan-message").text_content()
    assert page.locator("#plan-candidates tbody tr").count() == 6
    # a bad field: the server's message, named
    page.fill("#cell-json", '{"corner_noise_px": -1}')
    page.evaluate("document.body.dataset.planReady = ''")
    page.click("#plan-submit")
    page.wait_for_function("() => document.body.dataset.planReady === 'error'", timeout=30_000)
    assert "corner_noise_px" in page.locator("#plan-error").text_content()
    assert errors == []


@pytest.mark.browser
def test_plan_from_a_session_page(live_server, chromium_page: Any, simulated) -> None:  # noqa: F811
    import httpx

    _, zip_path = simulated(locations=4, stops=6, path="pickplace")
    with httpx.Client(base_url=live_server.url, timeout=60) as http:
        accepted = http.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(),
                                                                           "application/zip")},
                             headers={"X-Requested-With": "vantage"})
        assert accepted.status_code == 202, accepted.text
        assert wait_for_job(http, accepted.json()["job_url"])["status"] == "done"
        session_id = accepted.json()["session_id"]
        expected = http.get(f"/api/v1/sessions/{session_id}/plan").json()
    page = chromium_page
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.route("**/viewer/**", lambda route: route.abort())  # the embedded viewer is not under test here
    page.goto(f"{live_server.url}/sessions/{session_id}")
    page.click("#plan-link")
    page.wait_for_url(f"**/plan?session={session_id}")
    page.wait_for_function("() => document.body && document.body.dataset.planReady === '1'", timeout=60_000)
    assert page.locator("#plan-own-table tbody tr").count() == 4
    rho = expected["own_locations"]["spearman"]
    assert f"ρ = {rho:.2f}" in page.locator("#plan-own-rho").text_content()
    assert expected["own_locations"]["note"] in page.locator("#plan-own-rho").text_content()
    assert "shared: one camera model" in page.locator("#plan-mode").text_content()
    legend = page.locator("#plan-map .legendtext").all_text_contents()
    assert "measured overall error (mm)" in legend and "best candidate" in legend
    assert "predicted at the location's pose, 10–90 % (mm)" in legend
    # the drawn error bars are the bands computed at the locations' poses
    drawn = page.evaluate("""() => { const t = document.getElementById('plan-map').data
        .find((d) => d.name && d.name.startsWith("predicted at the location's pose"));
        return t.y.flatMap((y, i) => [y - t.error_y.arrayminus[i], y + t.error_y.array[i]]); }""")
    rows = [r for r in expected["own_locations"]["rows"] if r["predicted_overall_mm"] is not None]
    bands = [v for r in rows for v in (r["predicted_overall_p10_mm"], r["predicted_overall_p90_mm"])]
    assert drawn == pytest.approx(bands)
    page.screenshot(path="tests/artifacts/plan_session.png", full_page=True)
    assert errors == []
