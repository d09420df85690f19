"""The dashboard in a real browser (Debian's Chromium through Playwright) against a real uvicorn.

One server and one session, uploaded through the form, are shared by the module's tests (an import takes
seconds). Every page is watched for uncaught JavaScript exceptions and console errors; only the embedded
Rerun viewer's failing internet fetches (fonts, update check, telemetry) are tolerated. Screenshots go to
tests/artifacts/.
"""

from __future__ import annotations

import csv
import io
import json
import re
import time
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.browser_support import (  # noqa: F401
    LiveServer,
    module_browser,
    module_server,
    stub_viewer,
    unexpected_errors,
    watched_page,
)
from tests.conftest import ARTIFACTS_DIR
from tests.factories import make_synthetic_session
from vantage.store.db import make_engine, make_session_factory

pytestmark = pytest.mark.browser

#: The upload page's record of every change in its progress box, kept in sessionStorage across the navigation.
RECORD_PROGRESS = """() => {
  const box = document.getElementById("progress-box");
  const snap = () => {
    const log = JSON.parse(sessionStorage.getItem("upload-log") || "[]");
    log.push({ t: performance.now(), hidden: box.hidden, phase: document.getElementById("phase").textContent,
               step: document.getElementById("step").textContent,
               up: document.getElementById("upload-progress").value, job: document.getElementById("job-progress").value,
               error: document.getElementById("upload-error").textContent,
               lines: [...document.querySelectorAll("#step-times li")].map((li) => li.textContent) });
    sessionStorage.setItem("upload-log", JSON.stringify(log));
  };
  sessionStorage.removeItem("upload-log");
  new MutationObserver(snap).observe(box, { subtree: true, childList: true, characterData: true, attributes: true });
}"""
UNIT = re.compile(r"\((mm|cm|px)\)$")


def _screenshot(page: Any, name: str) -> None:
    ARTIFACTS_DIR.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS_DIR / name), full_page=True)


def _api(server: LiveServer, path: str, **params: Any) -> Any:
    r = httpx.get(f"{server.url}{path}", params=params, timeout=30)
    assert r.status_code == 200, r.text
    return r.json()


def _wait_for_charts(page: Any) -> None:
    """The page's scripts ran; then every chart drawn now, also those not scrolled to (the page draws a chart as
    it scrolls into view — test_pages_browser checks that —, these tests read every chart)."""
    page.wait_for_selector("body[data-charts-ready='1']", timeout=30_000)
    page.evaluate("() => window.vantageLazy.drawAll()")


@dataclass(frozen=True)
class Uploaded:
    session_id: int
    final_url: str
    log: list[dict[str, Any]]  # every change of the progress box, oldest first
    answers: list[dict[str, Any]]  # every answer of the job's endpoint the page read, oldest first
    accepted: dict[str, Any]  # the 202 body of the import request
    request_headers: dict[str, str]
    problems: list[str]
    seconds: float


@pytest.fixture(scope="module")
def uploaded(module_server: LiveServer, module_browser: Any, simulated: Any) -> Uploaded:  # noqa: F811
    """A 3-location × 6-stop simulated session uploaded through /upload; what the page showed on the way."""
    _, zip_path = simulated(locations=3, stops=6, path="pickplace")
    answers: list[dict[str, Any]] = []

    def job_answer(route: Any) -> None:  # passed through unchanged; kept to compare the bar with
        answer = route.fetch()
        answers.append(answer.json())
        route.fulfill(response=answer)

    with watched_page(module_browser) as watched:
        page = watched.page
        stub_viewer(page, module_server)  # the upload ends on the session page
        page.route(re.compile(r"/api/v1/jobs/[0-9a-f]{32}$"), job_answer)
        page.goto(f"{module_server.url}/upload")
        assert page.evaluate("localStorage.getItem('vantage-stage-shares')") is None  # the bar is the job's own
        page.evaluate(RECORD_PROGRESS)
        page.set_input_files("#archive", str(zip_path))
        start = time.monotonic()
        with page.expect_response(lambda r: r.url.endswith("/api/v1/sessions/import")) as response_info:
            page.click("#upload-button")
        response = response_info.value
        accepted = response.json()  # before the page navigates away
        try:
            page.wait_for_function("() => document.getElementById('phase').textContent === 'Analysing'", timeout=10_000)
            _screenshot(page, "dashboard_upload_progress.png")
        except Exception:  # noqa: BLE001  (the analysis may finish before the screenshot; the log still has it)
            pass
        page.wait_for_url(re.compile(r"/sessions/\d+$"), timeout=240_000)
        seconds = time.monotonic() - start
        log = json.loads(page.evaluate("sessionStorage.getItem('upload-log')") or "[]")
        _wait_for_charts(page)
        return Uploaded(int(page.url.rsplit("/", 1)[1]), page.url, log, answers, accepted, response.request.headers,
                        unexpected_errors(watched, module_server), seconds)


@pytest.fixture(scope="module")
def other_session(module_server: LiveServer) -> int:  # noqa: F811
    """A second session (another camera, only LOC1 registered), stored directly, for the placement filters."""
    engine = make_engine(module_server.settings.resolved_database_url)
    try:
        return make_synthetic_session(make_session_factory(engine), module_server.settings.data_dir).session_id
    finally:
        engine.dispose()


@pytest.fixture
def watched(module_browser: Any) -> Iterator[Any]:  # noqa: F811
    with watched_page(module_browser) as w:
        yield w


def test_upload_through_the_form_shows_progress_and_opens_the_session(uploaded: Uploaded,
                                                                      module_server: LiveServer) -> None:  # noqa: F811
    assert uploaded.accepted["session_id"] == uploaded.session_id
    assert uploaded.final_url == f"{module_server.url}/sessions/{uploaded.session_id}"
    assert uploaded.request_headers.get("x-requested-with") == "vantage"
    log = uploaded.log
    assert log and not log[-1]["hidden"], log
    phases = [e["phase"] for e in log]
    # In order, each at least once: the upload, then the analysis, then done (then the page navigates).
    assert [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]] == ["Uploading", "Analysing", "Done"]
    ups = [e["up"] for e in log]
    jobs = [e["job"] for e in log]
    assert ups == sorted(ups) and ups[-1] == 1.0
    assert jobs == sorted(jobs) and jobs[-1] == 1.0
    # The job bar shows the job's progress as the page read it (never going back): every value the running job
    # answered, and nothing else, between 0 and 1. How many answers fall within the job depends on the machine's
    # speed against the page's 0.4 s poll; test_progress_stages_browser moves the bar through fixed answers.
    running = [a["progress"] for a in uploaded.answers if a["status"] == "running"]
    expected = {max(running[: k + 1]) for k in range(len(running))} - {0.0, 1.0}
    assert {j for j in jobs if 0.0 < j < 1.0} == expected, (jobs, running)
    assert uploaded.answers[-1]["status"] == "done"
    # One line per stage the job passed, from the job's own record, however short a stage was against a poll.
    names = [line.rsplit(": ", 1)[0].split(" (")[0] for line in log[-1]["lines"]]
    assert names[0] == "Upload" and "detecting the board" in names, log[-1]["lines"]
    job_lines = [n for n in names[1:] if n != "Waiting for the analysis to start"]
    assert job_lines == [s["stage"] for s in uploaded.answers[-1]["stages"]], (names, uploaded.answers[-1]["stages"])
    assert all(e["error"] == "" for e in log)
    job = _api(module_server, uploaded.accepted["job_url"])
    assert job["status"] == "done" and job["progress"] == 1.0
    assert [s["id"] for s in _api(module_server, "/api/v1/sessions")].count(uploaded.session_id) == 1
    assert uploaded.problems == []
    print(f"upload + analysis of 3×6 through the form: {uploaded.seconds:.1f} s")


def _cell_number(text: str) -> float | None:
    text = text.strip()
    return None if text in ("", "—") else float(text.replace("−", "-"))


def _table(page: Any, selector: str) -> tuple[list[str], list[list[str]]]:
    headers = page.locator(f"{selector} thead th").all_inner_texts()
    rows = [r.locator("td").all_inner_texts() for r in page.locator(f"{selector} tbody tr").all()]
    return [h.strip() for h in headers], rows


def test_session_page_table_chart_and_sentence(uploaded: Uploaded, module_server: LiveServer,  # noqa: F811
                                               watched: Any) -> None:
    page = watched.page
    stub_viewer(page, module_server)  # test_session_page_with_the_real_viewer_logs_no_error loads the real one
    page.goto(f"{module_server.url}/sessions/{uploaded.session_id}")
    _wait_for_charts(page)
    report = _api(module_server, f"/api/v1/sessions/{uploaded.session_id}/report")
    locations = report["locations"]

    headers, rows = _table(page, "#locations")
    assert len(rows) == len(locations) == 3
    numeric = [h for h in headers if h not in ("Location", "Views used", "Verdict")]
    assert numeric and all(UNIT.search(h) for h in numeric), headers
    col = {h: i for i, h in enumerate(headers)}
    for row, loc in zip(rows, locations, strict=True):
        assert row[0].split()[0] == loc["label"]
        assert ("reference" in row[0]) == loc["is_reference"]
        # Each figure is the report's, rounded to the shown decimals (half a unit in the last place).
        for header, key, decimals in [("d (cm)", "d_cm", 1), ("ΔY mean (mm)", "delta_y_mean_mm", 3),
                                      ("ΔY Σ (mm)", "delta_y_sum_mm", 2), ("Overall error (mm)", "overall_error_mm", 3),
                                      ("Reprojection RMS (px)", "rms_px", 3)]:
            shown = _cell_number(row[col[header]])
            assert shown is not None and abs(shown - loc[key]) <= 0.5 * 10**-decimals + 1e-9, (header, row, loc[key])
        assert row[col["Views used"]].split() == [str(loc["n_views"]), "/", str(loc["n_images"])]

    # The ΔY chart is drawn by plotly: one marker per measured location, placed by its ΔY.
    chart = page.locator("#dy-chart.js-plotly-plot")
    assert chart.count() == 1
    measured = [loc for loc in locations if loc["delta_y_mean_mm"] is not None]
    points = page.locator("#dy-chart .scatterlayer .trace").first.locator("path.point")
    assert points.count() == len(measured)
    labels = page.locator("#dy-chart .scatterlayer .trace").first.locator(".textpoint text").all_text_contents()
    assert sorted(labels) == sorted(loc["label"] for loc in measured)
    boxes = [points.nth(i).bounding_box() for i in range(points.count())]
    assert all(b and b["width"] > 0 for b in boxes), boxes
    by_x = sorted(boxes, key=lambda b: b["x"])
    by_d = sorted(measured, key=lambda loc: loc["d_cm"])
    # Screen y grows downwards: a larger ΔY is drawn higher.
    screen_order = sorted(range(len(by_x)), key=lambda i: by_x[i]["y"])
    value_order = sorted(range(len(by_d)), key=lambda i: -by_d[i]["delta_y_mean_mm"])
    assert screen_order == value_order
    assert page.locator("#dy-chart svg.main-svg path").count() > len(measured)  # lines, axes, the prediction

    # The answer sentence agrees with the report JSON to the 0.1 cm it shows.
    sentence = page.inner_text("#move-sentence")
    m = re.fullmatch(r"Move the camera (\d+\.\d) cm from (\S+) (along the rail|back along the rail .*)\.", sentence)
    assert m, sentence
    reference = next(loc["label"] for loc in locations if loc["is_reference"])
    assert m.group(2) == reference
    x_cm = float(m.group(1)) * (-1 if m.group(3).startswith("back") else 1)
    assert abs(x_cm - report["recommendation"]["d_mm"] / 10) <= 0.05 + 1e-9, (sentence, report["recommendation"])
    # The headline box is the recommendation: its summary, and each conflict in the warning list.
    assert page.inner_text("#rec-summary") == report["recommendation"]["summary"]
    conflicts = report["recommendation"]["conflicts"]
    assert page.locator("#rec-conflicts li").count() == len(conflicts)
    if conflicts:
        assert page.locator("#answer.has-conflicts").count() == 1

    _screenshot(page, "dashboard_session.png")
    assert unexpected_errors(watched, module_server) == []


def test_session_page_with_the_real_viewer_logs_no_error(uploaded: Uploaded, module_server: LiveServer,  # noqa: F811
                                                         watched: Any) -> None:
    """The session page as served, the embedded Rerun viewer included, until the viewer has fetched the recording:
    no JavaScript error, and no console error but the viewer's offline fetches. (The viewer's drawing is
    test_viewer_browser's business.)"""
    page = watched.page
    recording = f"{module_server.url}/api/v1/sessions/{uploaded.session_id}/recording.rrd"
    page.goto(f"{module_server.url}/sessions/{uploaded.session_id}")
    _wait_for_charts(page)
    with page.expect_response(lambda r: r.url.startswith(recording), timeout=120_000) as rrd:
        page.locator("#viewer-panel > summary").click()  # the viewer loads when its panel is opened
    assert rrd.value.status == 200
    # the recording has been read whole (the page never reaches "network idle": the viewer keeps a connection)
    assert rrd.value.finished() is None
    assert unexpected_errors(watched, module_server) == []


def _row(page: Any, label: str) -> list[str]:
    return page.locator(f"#locations tbody tr[data-location='{label}'] td").all_inner_texts()


def _bar(page: Any, label: str, stop: str) -> Any:
    """The bar of `stop` in `label`'s (open) reprojection-error chart: in the included views' trace or the excluded."""
    chart = page.locator(f"#views-{label}")
    chart.scroll_into_view_if_needed()
    traces = page.evaluate(f"document.getElementById('views-{label}').data.filter(t => t.type === 'bar').map(t => t.x)")
    index = next(i for i, xs in enumerate(traces) if stop in xs)
    return chart.locator(".trace.bars").nth(index).locator(".point path").nth(traces[index].index(stop))


def _click_bar(page: Any, label: str, stop: str) -> None:
    """Click the bar of `stop`: nothing changes yet, the location's panel asks to confirm."""
    box = _bar(page, label, stop).bounding_box()
    assert box and box["width"] > 0 and box["height"] > 0, f"bar of stop {stop} is not visible: {box}"
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.locator(f"#exclusion-{label}").wait_for(state="visible", timeout=60_000)


def _confirm(page: Any, label: str, selector: str = ".confirm-yes") -> None:
    """Press a button of the location's exclusion box and wait for the re-solve and the reload: the PUT
    answers 202 with a job, the page follows the job (GET /api/v1/jobs/…) and reloads once it is done."""
    with page.expect_navigation(timeout=60_000), \
            page.expect_response(lambda r: "/excluded" in r.url, timeout=60_000) as put, \
            page.expect_response(lambda r: "/api/v1/jobs/" in r.url, timeout=60_000) as polled:
        page.locator(f"#exclusion-{label} {selector}").click()
    assert put.value.request.method == "PUT" and put.value.status == 202
    assert polled.value.status == 200
    _wait_for_charts(page)


def _location(server: LiveServer, session_id: int, label: str) -> dict[str, Any]:
    report = _api(server, f"/api/v1/sessions/{session_id}/report")
    return next(loc for loc in report["locations"] if loc["label"] == label)


def test_excluding_a_view_asks_first_draws_it_apart_and_can_be_undone(
        uploaded: Uploaded, module_server: LiveServer, watched: Any) -> None:  # noqa: F811
    page = watched.page
    stub_viewer(page, module_server)  # the session page test loads the real one
    label = "LOC2"
    before = _location(module_server, uploaded.session_id, label)
    page.goto(f"{module_server.url}/sessions/{uploaded.session_id}")
    _wait_for_charts(page)
    details = page.locator(f"details.location[data-location='{label}']")
    assert details.get_attribute("open") is None  # only the first location starts open
    details.locator("summary").click()
    # Charts drawn while their panel was closed must still fit it once it is opened.
    for chart_id in (f"views-{label}", f"coverage-{label}"):
        page.wait_for_function(f"""() => {{ const el = document.getElementById('{chart_id}');
            const svg = el.querySelector('svg.main-svg');
            return svg && Math.abs(svg.getBoundingClientRect().width - el.getBoundingClientRect().width) <= 1; }}""",
                               timeout=60_000)
    row_before = _row(page, label)
    others_before = {lb: _row(page, lb) for lb in ("LOC1", "LOC3")}
    excluded_line = page.locator(f"details.location[data-location='{label}'] .excluded-list")
    assert excluded_line.inner_text() == "none"
    detected = [v for v in before["views"] if v["detected"]]
    assert page.locator(f"#views-{label} .bars .point path").count() == len(detected)
    worst = max(detected, key=lambda v: v["rms_px"])["stop"]
    kept = next(v["stop"] for v in detected if v["stop"] != worst)

    # A click only asks; Cancel leaves everything as it was.
    sent: list[str] = []
    page.on("request", lambda request: sent.append(f"{request.method} {request.url}"))
    _click_bar(page, label, worst)
    box = page.locator(f"#exclusion-{label}")
    assert f"Exclude stop {worst}" in box.inner_text() and "undo" in box.inner_text()
    # the session's intrinsics are shared (the default): the box says every location is recomputed
    assert "every location's poses, ΔY" in box.inner_text() and "other locations keep" not in box.inner_text()
    # A request the click had made is sent before this one (the page's own fetch, issued after the click's
    # handlers ran), so once this one is seen, no PUT among the requests means the click sent none.
    page.evaluate("() => fetch('/api/v1/health').then(r => r.status)")
    assert any(s.startswith("GET ") and s.endswith("/api/v1/health") for s in sent), sent
    assert not [s for s in sent if s.startswith("PUT ")], sent
    assert _location(module_server, uploaded.session_id, label) == before
    box.locator(".confirm-no").click()
    assert box.is_hidden() and excluded_line.inner_text() == "none"

    _click_bar(page, label, worst)
    _confirm(page, label)
    assert details.get_attribute("open") is not None, "the reload closed the location the user was working on"
    after = _location(module_server, uploaded.session_id, label)
    assert after["n_views"] == before["n_views"] - 1
    assert [v["stop"] for v in after["views"] if v["excluded"]] == [worst]
    row_after = _row(page, label)
    headers = page.locator("#locations thead th").all_inner_texts()
    dy, used = headers.index("ΔY mean (mm)"), headers.index("Views used")
    assert row_after[used].split() == [str(before["n_views"] - 1), "/", str(before["n_images"])]
    assert row_after[dy] != row_before[dy]
    assert abs(float(row_after[dy]) - after["delta_y_mean_mm"]) <= 0.0005 + 1e-9
    assert excluded_line.inner_text() == worst
    # One camera model for every location (analysis.intrinsics "shared", the default): the others are
    # re-posed under the re-solved model, and their rows show their new ΔY.
    report = _api(module_server, f"/api/v1/sessions/{uploaded.session_id}/report")
    report_after = {loc["label"]: loc for loc in report["locations"]}
    for lb in others_before:
        assert abs(float(_row(page, lb)[dy]) - report_after[lb]["delta_y_mean_mm"]) <= 0.0005 + 1e-9
    # The excluded view is a trace of its own, named in the legend, hatched grey over the whole height of the
    # plot (not a short bar at the limit line), and labelled "excluded".
    legend = page.locator(f"#views-{label} .legendtext").all_text_contents()
    assert any(t.startswith("excluded view, not in the solve") for t in legend), legend
    ghost, included = _bar(page, label, worst), _bar(page, label, kept)
    plot = page.locator(f"#views-{label} .nsewdrag").first.bounding_box()
    ghost_box = ghost.bounding_box()
    assert plot and ghost_box and ghost_box["height"] >= 0.95 * plot["height"], (ghost_box, plot)
    assert ghost.evaluate("e => getComputedStyle(e).fill") != included.evaluate("e => getComputedStyle(e).fill")
    assert page.locator(f"#views-{label} .trace.bars").nth(1).locator("text").all_text_contents() == ["excluded"]
    # What changed, and one click to undo it.
    undo = page.locator(f"#exclusion-{label}")
    assert undo.is_visible()
    text = undo.inner_text()
    assert f"excluded stop {worst} and re-solved" in text
    assert f"ΔY mean {before['delta_y_mean_mm']:.3f} → {after['delta_y_mean_mm']:.3f} mm" in text, text
    _screenshot(page, "dashboard_session_excluded.png")

    # Undo re-solves with the view back in: the numbers are those from before.
    _confirm(page, label, ".undo")
    assert details.get_attribute("open") is not None
    assert excluded_line.inner_text() == "none"
    assert _row(page, label) == row_before
    assert {lb: _row(page, lb) for lb in others_before} == others_before
    restored = _location(module_server, uploaded.session_id, label)
    assert restored["delta_y_mean_mm"] == pytest.approx(before["delta_y_mean_mm"], abs=1e-9)
    assert f"undid: excluded stop {worst}" in page.locator(f"#exclusion-{label}").inner_text()

    # Clicking an excluded view's bar asks to include it again, through the same confirmation.
    _click_bar(page, label, worst)
    _confirm(page, label)
    assert excluded_line.inner_text() == worst
    _click_bar(page, label, worst)
    assert f"Include stop {worst} in {label}'s calibration again" in page.locator(f"#exclusion-{label}").inner_text()
    _confirm(page, label)
    assert excluded_line.inner_text() == "none" and _row(page, label) == row_before
    assert f"included stop {worst} again and re-solved" in page.locator(f"#exclusion-{label}").inner_text()
    assert unexpected_errors(watched, module_server) == []


def test_a_resolve_that_fails_says_why_on_the_page_and_changes_nothing(
        uploaded: Uploaded, module_server: LiveServer, watched: Any) -> None:  # noqa: F811
    """The page follows the re-solve's job; when the job fails (here: a stored view's corners cut short in the
    database) the box says why, the page does not reload, and the stored results are those from before."""
    from sqlalchemy import select

    from vantage.store.models import CameraLocation, View

    page = watched.page
    stub_viewer(page, module_server)
    label = "LOC3"
    engine = make_engine(module_server.settings.resolved_database_url)
    factory = make_session_factory(engine)
    with factory() as db, db.begin():
        view = db.scalars(select(View).join(CameraLocation).where(
            CameraLocation.session_id == uploaded.session_id, CameraLocation.label == label,
            View.detected.is_(True)).order_by(View.stop_id)).first()
        assert view is not None and view.corners_px is not None
        view_id, stop, corners = view.id, view.stop_id, view.corners_px
        view.corners_px = corners[:5]
    try:
        before = _api(module_server, f"/api/v1/sessions/{uploaded.session_id}/report")
        page.goto(f"{module_server.url}/sessions/{uploaded.session_id}")
        _wait_for_charts(page)
        page.locator(f"details.location[data-location='{label}'] summary").click()
        page.evaluate("window.__notReloaded = true")
        worst = max((v for v in _location(module_server, uploaded.session_id, label)["views"] if v["detected"]),
                    key=lambda v: v["rms_px"])["stop"]
        _click_bar(page, label, worst)
        with page.expect_response(lambda r: "/api/v1/jobs/" in r.url, timeout=60_000):
            page.locator(f"#exclusion-{label} .confirm-yes").click()
        status = page.locator(f"#exclusion-{label} .status")
        page.wait_for_function(f"""() => document.querySelector('#exclusion-{label} .status').textContent
                                   .startsWith('Could not re-solve')""", timeout=60_000)
        text = status.inner_text()
        assert text.startswith(f"Could not re-solve {label} (nothing was changed): "), text
        assert text.endswith(f"view '{stop}' refused: 5 corners, a stable pose needs at least 6"), text  # the job's
        assert page.evaluate("window.__notReloaded") is True
        assert page.locator(f"#exclusion-{label} progress").count() == 0
        assert page.locator(f"#exclusion-{label} .confirm-yes").is_enabled()  # it can be tried again
        assert _api(module_server, f"/api/v1/sessions/{uploaded.session_id}/report") == before
    finally:
        with factory() as db, db.begin():
            restored = db.get(View, view_id)
            assert restored is not None
            restored.corners_px = corners
        engine.dispose()
    assert unexpected_errors(watched, module_server) == []


def _count(page: Any) -> int:
    text = page.inner_text("#placement-count")
    m = re.match(r"(\d+) placements?\b", text)
    assert m, text
    return int(m.group(1))


def _placement_rows(page: Any) -> list[list[str]]:
    return _table(page, "#placements")[1]


def test_placements_filter_and_csv(uploaded: Uploaded, other_session: int, module_server: LiveServer,  # noqa: F811
                                   watched: Any) -> None:
    page = watched.page
    page.goto(f"{module_server.url}/placements")
    everything = _api(module_server, "/api/v1/placements")
    assert everything["total"] == 6  # 3 uploaded + 3 stored
    assert _count(page) == everything["total"] and len(_placement_rows(page)) == everything["total"]

    camera = "sim-cam"
    page.fill("#placement-filters input[name='camera']", camera)
    with page.expect_navigation():
        page.click("#filter-button")
    query = page.url.split("?", 1)[1]
    assert f"camera={camera}" in query and "board=" not in query and "max_error_mm=" not in query, query
    by_camera = _api(module_server, "/api/v1/placements", camera=camera)
    rows = _placement_rows(page)
    assert _count(page) == by_camera["total"] == len(rows) == 3
    assert all(camera in r[3] for r in rows)
    # The first column is the session id, the one the API and the CLI take.
    assert [int(r[0]) for r in rows] == [r["session_id"] for r in by_camera["rows"]]

    errors = sorted(r["overall_error_mm"] for r in by_camera["rows"])
    limit = round((errors[0] + errors[1]) / 2, 4)  # keeps the best, drops the rest
    page.fill("#placement-filters input[name='max_error_mm']", str(limit))
    with page.expect_navigation():
        page.click("#filter-button")
    expected = _api(module_server, "/api/v1/placements", camera=camera, max_error_mm=limit)
    rows = _placement_rows(page)
    assert _count(page) == expected["total"] == len(rows) == 1
    assert [r[5].split()[0] for r in rows] == [r["location"] for r in expected["rows"]]
    assert all(float(r[8]) <= limit for r in rows)
    _screenshot(page, "dashboard_placements.png")

    link = page.locator("#csv-link")
    href = link.get_attribute("href")
    assert href and f"camera={camera}" in href and f"max_error_mm={limit}" in href
    with page.expect_download() as download_info:
        link.click()
    download = download_info.value
    assert download.suggested_filename == "placements.csv"
    table = list(csv.DictReader(io.StringIO(Path(download.path()).read_text())))
    assert len(table) == expected["total"]
    assert [r["location"] for r in table] == [r["location"] for r in expected["rows"]]
    response = page.request.get(f"{module_server.url}{href}")
    assert response.status == 200 and response.headers["content-type"].startswith("text/csv")

    # Sorting by error, ascending, over everything (clear the filters): the API's order, rows without an error last.
    page.goto(f"{module_server.url}/placements")
    page.select_option("#placement-filters select[name='sort']", "overall_error_mm")
    page.select_option("#placement-filters select[name='desc']", "false")
    with page.expect_navigation():
        page.click("#filter-button")
    expected = _api(module_server, "/api/v1/placements", sort="overall_error_mm", desc="false")
    shown = [(r[1], r[5].split()[0], _cell_number(r[8])) for r in _placement_rows(page)]
    error = "overall_error_mm"
    assert shown == [(r["session"], r["location"], None if r[error] is None else round(r[error], 3))
                     for r in expected["rows"]]
    errors_shown = [e for _, _, e in shown if e is not None]
    assert errors_shown == sorted(errors_shown) and len(errors_shown) == 4  # 3 uploaded + LOC1 of the stored one

    # A date range that ends before today has none.
    page.fill("#placement-filters input[name='date_to']", "2000-01-01")
    with page.expect_navigation():
        page.click("#filter-button")
    assert "date_to=2000-01-01" in page.url
    assert _count(page) == _api(module_server, "/api/v1/placements", date_to="2000-01-01")["total"] == 0
    assert _placement_rows(page) == []
    assert unexpected_errors(watched, module_server) == []


def _zip_replacing(folder: Path, out: Path, replace: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.rglob("*")):
            rel = p.relative_to(folder).as_posix()
            if p.is_file() and rel not in replace:
                z.write(p, rel)
        for rel, data in replace.items():
            z.writestr(rel, data)
    return out


def test_a_failing_upload_shows_the_servers_message_and_stays(module_server: LiveServer, simulated: Any,  # noqa: F811
                                                              watched: Any, tmp_path: Path) -> None:
    folder, _ = simulated(locations=3, stops=6, path="pickplace")
    bad = _zip_replacing(folder, tmp_path / "bad-manifest.zip", {"session.json": b'{"name": "x"}'})
    sessions_before = _api(module_server, "/api/v1/sessions")
    direct = httpx.post(f"{module_server.url}/api/v1/sessions/import", timeout=30,
                        files={"archive": ("bad.zip", bad.read_bytes(), "application/zip")},
                        headers={"X-Requested-With": "vantage"})
    assert direct.status_code == 422
    page = watched.page
    page.goto(f"{module_server.url}/upload")
    page.set_input_files("#archive", str(bad))
    page.click("#upload-button")
    page.wait_for_function("() => document.getElementById('upload-error').textContent !== ''", timeout=30_000)
    assert page.inner_text("#upload-error") == direct.json()["detail"]
    assert "board: missing required field" in direct.json()["detail"]
    assert page.inner_text("#phase") == "Failed"
    assert page.locator("#upload-button").is_enabled()
    page.wait_for_load_state("networkidle", timeout=30_000)  # a navigation away would be a request of its own
    assert page.url == f"{module_server.url}/upload"
    assert _api(module_server, "/api/v1/sessions") == sessions_before
    _screenshot(page, "dashboard_upload_failed.png")
    # The browser logs the 422 of the import request itself as a failed resource; that one is expected.
    assert unexpected_errors(watched, module_server, allow=(f"{module_server.url}/api/v1/sessions/import",)) == []


def test_sessions_page_leads_with_the_latest_answer(uploaded: Uploaded, module_server: LiveServer,  # noqa: F811
                                                    watched: Any) -> None:
    page = watched.page
    page.goto(f"{module_server.url}/")
    sessions = _api(module_server, "/api/v1/sessions")
    assert uploaded.session_id in [s["id"] for s in sessions]
    latest = _api(module_server, f"/api/v1/sessions/{sessions[0]['id']}/report")
    prediction, recommendation = latest["prediction"], latest["recommendation"]
    expected = recommendation["summary"] if recommendation else (prediction.get("sentence") or prediction["message"])
    assert page.locator("#latest .headline").inner_text() == expected
    assert page.locator("#sessions tbody tr").count() == len(sessions)
    assert unexpected_errors(watched, module_server) == []


def test_a_failing_analysis_shows_the_jobs_error_and_stays(module_server: LiveServer, simulated: Any,  # noqa: F811
                                                           watched: Any, tmp_path: Path) -> None:
    folder, _ = simulated(locations=3, stops=6, path="pickplace")
    bad = _zip_replacing(folder, tmp_path / "bad-image.zip", {"LOC2/03.png": b"this is not an image"})
    sessions_before = _api(module_server, "/api/v1/sessions")
    page = watched.page
    page.goto(f"{module_server.url}/upload")
    page.set_input_files("#archive", str(bad))
    with page.expect_response(lambda r: r.url.endswith("/api/v1/sessions/import")) as response_info:
        page.click("#upload-button")
    accepted = response_info.value.json()
    assert response_info.value.status == 202
    page.wait_for_function("() => document.getElementById('phase').textContent === 'Failed'", timeout=240_000)
    job = _api(module_server, accepted["job_url"])
    assert job["status"] == "failed"
    shown = page.inner_text("#upload-error")
    assert shown == job["error"] and "LOC2" in shown and "03" in shown, shown
    assert page.locator("#upload-button").is_enabled()
    assert page.url == f"{module_server.url}/upload"
    assert _api(module_server, "/api/v1/sessions") == sessions_before
    _screenshot(page, "dashboard_upload_job_failed.png")
    assert unexpected_errors(watched, module_server) == []


def test_a_failing_extension_on_the_session_page_shows_the_error_and_changes_nothing(
        uploaded: Uploaded, module_server: LiveServer, watched: Any, tmp_path: Path) -> None:  # noqa: F811
    """An extension refused in the request (nothing to add: a 422) and one that fails in its job (a bad
    tracker.csv): each shows the server's message on the session page, and the session is unchanged."""
    empty = tmp_path / "nothing.zip"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("README.txt", "no locations, bursts or tracker.csv here")
    bad_tracker = tmp_path / "bad-tracker.zip"
    with zipfile.ZipFile(bad_tracker, "w") as z:
        z.writestr("tracker.csv", "stop,x_mm,y_mm,z_mm\n01,nan,2,3\n")
    url = f"/api/v1/sessions/{uploaded.session_id}/report"
    extend = f"/api/v1/sessions/{uploaded.session_id}/extend"
    before = _api(module_server, url)
    page = watched.page
    stub_viewer(page, module_server)
    page.goto(f"{module_server.url}/sessions/{uploaded.session_id}")
    _wait_for_charts(page)

    page.set_input_files("#archive", str(empty))
    with page.expect_response(lambda r: r.url.endswith(extend)) as info:
        page.click("#upload-button")
    assert info.value.status == 422
    page.wait_for_function("() => document.getElementById('phase').textContent === 'Failed'", timeout=30_000)
    assert "nothing to add" in page.inner_text("#upload-error")
    assert page.inner_text("#upload-error") == info.value.json()["detail"]
    assert page.locator("#upload-button").is_enabled()

    page.set_input_files("#archive", str(bad_tracker))
    with page.expect_response(lambda r: r.url.endswith(extend)) as info:
        page.click("#upload-button")
    assert info.value.status == 202
    accepted = info.value.json()
    page.wait_for_function("() => document.getElementById('phase').textContent === 'Failed'", timeout=120_000)
    job = _api(module_server, accepted["job_url"])
    assert job["status"] == "failed" and "x_mm is 'nan'" in job["error"], job
    assert page.inner_text("#upload-error") == job["error"]
    assert page.locator("#upload-button").is_enabled()
    assert page.url == f"{module_server.url}/sessions/{uploaded.session_id}"
    assert _api(module_server, url)["locations"] == before["locations"]
    # The browser logs the 422 of the first request as a failed resource; that one is expected.
    assert unexpected_errors(watched, module_server, allow=(f"{module_server.url}{extend}",)) == []


# --- charts, verdicts, registration, downloads, editing ---------------------------------------------------------

#: A unit in parentheses in an axis title, as "(mm)" or "(px, top = 0)".
AXIS_UNIT = re.compile(r"\((mm|cm|px)\b[^)]*\)")


def _titles(page: Any, chart_id: str) -> tuple[str, str]:
    """The rendered axis titles of a plotly chart (SVG text, not the layout object)."""
    x = page.locator(f"#{chart_id} svg .xtitle").all_text_contents()
    y = page.locator(f"#{chart_id} svg .ytitle").all_text_contents()
    assert len(x) == 1 and len(y) == 1, (chart_id, x, y)
    return x[0], y[0]


def _hover(page: Any, chart_id: str, point: Any) -> str:
    """Move the mouse onto `point` (an SVG element of the chart) and return plotly's hover text."""
    page.locator(f"#{chart_id}").scroll_into_view_if_needed()
    box = point.bounding_box()
    assert box, chart_id
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    hover = page.locator(f"#{chart_id} .hoverlayer .hovertext")
    hover.first.wait_for(state="attached", timeout=60_000)
    return " ".join(hover.all_text_contents())


def _add_averaging_study(server: LiveServer, session_id: int) -> None:
    """Stored averaging trials for the reference location (the page draws what the store holds)."""
    from vantage.store.models import AveragingTrial, CameraLocation

    engine = make_engine(server.settings.resolved_database_url)
    try:
        with make_session_factory(engine)() as db, db.begin():
            loc = db.query(CameraLocation).filter_by(session_id=session_id, is_reference=True).one()
            if not loc.averaging_trials:
                for n, err in ((1, 0.31), (2, 0.24), (4, 0.19), (8, 0.17), (16, 0.16), (32, 0.18)):
                    loc.averaging_trials.append(AveragingTrial(n_frames=n, overall_mm=err, ex_mm=err / 2,
                                                               ey_mm=err / 2, ez_mm=err / 3, is_best=(n == 16),
                                                               criterion="least overall detection error"))
    finally:
        engine.dispose()


def test_every_chart_has_titled_axes_with_units_legends_and_hover_text(
        uploaded: Uploaded, other_session: int, module_server: LiveServer, watched: Any) -> None:  # noqa: F811
    page = watched.page
    stub_viewer(page, module_server)
    report = _api(module_server, f"/api/v1/sessions/{uploaded.session_id}/report")
    page.goto(f"{module_server.url}/sessions/{uploaded.session_id}")
    page.evaluate("document.querySelectorAll('details.location').forEach(d => d.open = true)")
    _wait_for_charts(page)
    charts = ["dy-chart"] + [f"{kind}-{loc['label']}" for loc in report["locations"]
                             for kind in ("views", "coverage", "registration")]
    for chart_id in charts:
        x, y = _titles(page, chart_id)
        assert x and y, chart_id
        assert AXIS_UNIT.search(y), (chart_id, y)
        if not chart_id.startswith(("views-", "registration-")):  # those have stops on x, which have no unit
            assert AXIS_UNIT.search(x), (chart_id, x)
    assert _titles(page, "dy-chart") == ("d along the rail from LOC1 at 0.0 cm (cm)", "ΔY, mean over views (mm)")

    # ΔY vs d: every mark is in the legend; each d0 marker says which interval its bar is, and only the least-squares
    # one (the Fieller interval of d0) has a bar.
    legend = page.locator("#dy-chart .legendtext").all_text_contents()
    data = page.evaluate("document.getElementById('dy-chart').data.map(t => ({name: t.name, bar: !!t.error_x}))")
    assert [t["name"] for t in data] == legend, (legend, data)
    assert legend[0] == "measured ΔY (mean over views)"
    d0 = [t for t in data if t["name"].startswith("d0 ")]
    p = report["prediction"]
    assert len(d0) == sum(1 for k in ("bracket", "lstsq", "two_point") if p.get(k))
    assert sum("the headline answer" in t["name"] for t in d0) == 1
    for t in d0:
        assert t["bar"] == ("Fieller interval" in t["name"]), t
        assert t["bar"] or "no interval" in t["name"] or "not bounded" in t["name"], t
    headline = next(t for t in d0 if "the headline answer" in t["name"])
    expected = {"bracket": "interpolated between", "lstsq": "least-squares", "two_point": "two-point"}[p["basis"]]
    assert expected in headline["name"]
    measured = page.locator("#dy-chart .scatterlayer .trace").first.locator("path.point").first
    text = _hover(page, "dy-chart", measured)
    assert re.search(r"d = -?\d+\.\d cm", text) and re.search(r"ΔY = -?\d+\.\d{3} mm \(mean over \d+ views", text), text

    # Reprojection error, coverage and registration: legends and hovers with their units.
    label = report["locations"][0]["label"]
    views_legend = page.locator(f"#views-{label} .legendtext").all_text_contents()
    assert "RMS reprojection error of a view in the solve (px)" in views_legend, views_legend
    text = _hover(page, f"views-{label}", page.locator(f"#views-{label} .bars .point path").first)
    assert re.search(r"stop \S+: RMS \d+\.\d{3} px", text), text
    page.locator(f"#coverage-{label}").scroll_into_view_if_needed()
    box = page.locator(f"#coverage-{label} .nsewdrag").first.bounding_box()
    assert box
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.locator(f"#coverage-{label} .hoverlayer .hovertext").first.wait_for(state="attached", timeout=60_000)
    text = " ".join(page.locator(f"#coverage-{label} .hoverlayer .hovertext").all_text_contents())
    assert re.search(r"u \d+–\d+ px, v \d+–\d+ px: \d+ corners", text), text
    reg_legend = page.locator(f"#registration-{label} .legendtext").all_text_contents()
    assert reg_legend == ["‖e‖ of the fit over all stops (mm)", "leave-one-out ‖e‖: fitted without that stop (mm)"]
    text = _hover(page, f"registration-{label}", page.locator(f"#registration-{label} .bars .point path").first)
    assert re.search(r"‖e‖ = \d+\.\d{3} mm \(ex -?\d", text), text
    _screenshot(page, "dashboard_session_charts.png")

    # Averaging (stored trials of another session, from before the filter study held the mean×N family, so
    # without σ): titled, and no best starred — a best without its noise is not shown as one.
    _add_averaging_study(module_server, other_session)
    page.goto(f"{module_server.url}/sessions/{other_session}")
    _wait_for_charts(page)
    assert _titles(page, "averaging-chart") == ("frames averaged per stop, N (log scale)",
                                                "overall detection error (mm)")
    legend = page.locator("#averaging-chart .legendtext").all_text_contents()
    assert legend == ["LOC1: overall detection error (mm)"]
    point = page.locator("#averaging-chart .scatterlayer .trace").nth(0).locator("path.point").nth(4)
    text = _hover(page, "averaging-chart", point)
    assert re.search(r"N = 16 frames, overall detection error 0\.1600 mm", text), text
    assert "★" not in page.locator("table.averaging").first.inner_text()
    _screenshot(page, "dashboard_session_averaging.png")
    assert unexpected_errors(watched, module_server) == []


def test_verdicts_registration_details_and_downloads_on_the_session_page(
        uploaded: Uploaded, module_server: LiveServer, watched: Any) -> None:  # noqa: F811
    page = watched.page
    stub_viewer(page, module_server)
    report = _api(module_server, f"/api/v1/sessions/{uploaded.session_id}/report")
    page.goto(f"{module_server.url}/sessions/{uploaded.session_id}")
    page.evaluate("document.querySelectorAll('details.location').forEach(d => d.open = true)")
    _wait_for_charts(page)
    for loc in report["locations"]:
        judged = loc["calibration"]["checks"]
        cell = page.locator(f"#locations tbody tr[data-location='{loc['label']}'] td.verdict")
        assert cell.get_attribute("data-status") == judged["status"]
        failed = [c["name"] for c in judged["checks"] if c["status"] == "bad"]
        advice = [c["name"] for c in judged["checks"] if c["status"] == "advice"]
        # A location whose only unmet checks are advice does not read as failed.
        assert cell.inner_text().startswith("failed" if failed else "good"), cell.inner_text()
        assert "bad" not in (cell.get_attribute("class") or "").split() or failed
        for name in advice:
            assert name in cell.inner_text()
        items = page.locator(f"details.location[data-location='{loc['label']}'] ul.checks li[data-check]")
        assert items.count() == len(judged["checks"])
        for i, check in enumerate(judged["checks"]):
            li = items.nth(i)
            assert li.get_attribute("class") == check["status"]
            text = li.inner_text()
            assert check["message"] in text and (check["action"] in text)
            assert re.search(r"limit|recommended", text), text  # the limit is stated, beside the measured value
            assert check["status"] == "good" or check["action"], check  # and what to do when it is not good

        # Registration: tracker_from_cam, the summary and the per-stop errors worst first.
        reg = loc["registration"]
        block = page.locator(f"div.registration[data-location='{loc['label']}']")
        shown = [float(v) for v in block.locator("table.tracker-from-cam tbody td").all_inner_texts()]
        expected = [reg["alpha_deg"], reg["beta_deg"], reg["gamma_deg"], reg["x_mm"], reg["y_mm"], reg["z_mm"]]
        assert shown == pytest.approx(expected, abs=0.5e-3)
        assert float(block.locator(".reg-rms").inner_text()) == pytest.approx(reg["rms_mm"], abs=0.5e-3)
        assert float(block.locator(".reg-max").inner_text()) == pytest.approx(reg["max_mm"], abs=0.5e-3)
        assert float(block.locator(".reg-loo").inner_text()) == pytest.approx(reg["loo_overall_mm"], abs=0.5e-3)
        assert [float(v) for v in block.locator(".reg-sv").inner_text().split(", ")] == pytest.approx(
            reg["singular_values_mm"], abs=0.05)
        assert block.locator(".geometry-note").inner_text() == loc["registration_geometry"]["geometry_note"]
        stops = block.locator("table.per-stop tbody tr").evaluate_all("rows => rows.map(r => r.dataset.stop)")
        assert stops == [s["stop"] for s in sorted(reg["per_stop"], key=lambda s: -s["norm_mm"])]
        bars = page.evaluate(f"document.getElementById('registration-{loc['label']}').data[0].x")
        assert bars == stops

        # Downloads: a link for each format that can carry the model, and why not for the others.
        item = page.locator(f"#downloads li[data-location='{loc['label']}']")
        offered = item.locator("a.download").evaluate_all("links => links.map(a => a.dataset.format)")
        assert offered == [f["format"] for f in loc["export_formats"] if f["ok"]]
        for f in loc["export_formats"]:
            if not f["ok"]:
                assert item.locator(f".unavailable[data-format='{f['format']}']").inner_text() == \
                    f"not {f['format']}: {f['reason']}"
        for link in item.locator("a.download").all():
            response = page.request.get(f"{module_server.url}{link.get_attribute('href')}")
            assert response.status == 200, (link.get_attribute("href"), response.text())
    # Kalibr's radtan has no k3: offered for a k1k2p1p2 model (the default where the views leave k3
    # undetermined), else not offered, and said why.
    for loc in report["locations"]:
        kalibr = next(f for f in loc["export_formats"] if f["format"] == "kalibr")
        assert kalibr["ok"] == (loc["calibration"]["dist_model"] == "k1k2p1p2"), (loc["label"], kalibr)
        assert kalibr["ok"] or "k3" in kalibr["reason"]
    assert unexpected_errors(watched, module_server) == []


def test_rename_edit_notes_and_delete_a_session_from_its_page(
        uploaded: Uploaded, module_server: LiveServer, watched: Any) -> None:  # noqa: F811
    engine = make_engine(module_server.settings.resolved_database_url)
    try:
        session_id = make_synthetic_session(make_session_factory(engine), module_server.settings.data_dir,
                                            name="to be renamed").session_id
    finally:
        engine.dispose()
    page = watched.page
    stub_viewer(page, module_server)
    page.goto(f"{module_server.url}/sessions/{session_id}")
    _wait_for_charts(page)
    assert page.inner_text("#session-id") == str(session_id)
    assert page.locator("#edit-form").is_hidden() and page.locator("#delete-confirm").is_hidden()

    # A name of spaces is refused by the server, with its message beside the form; nothing changes.
    page.click("#edit-button")
    page.fill("#edit-name", "   ")
    page.click("#edit-save")
    page.wait_for_function("() => document.getElementById('edit-error').textContent !== ''", timeout=60_000)
    assert "name" in page.inner_text("#edit-error").lower() or "pattern" in page.inner_text("#edit-error").lower()
    assert _api(module_server, f"/api/v1/sessions/{session_id}")["name"] == "to be renamed"

    page.fill("#edit-name", "rail test 7, camera 1.5 m above")
    page.fill("#edit-notes", "lens refocused after stop 04\nsecond line")
    _screenshot(page, "dashboard_session_edit.png")
    with page.expect_navigation():
        page.click("#edit-save")
    _wait_for_charts(page)
    assert page.inner_text("#session-name").startswith("rail test 7, camera 1.5 m above")
    assert "lens refocused after stop 04" in page.inner_text("#session-notes")
    stored = _api(module_server, f"/api/v1/sessions/{session_id}")
    assert stored["name"] == "rail test 7, camera 1.5 m above"
    assert stored["notes"] == "lens refocused after stop 04\nsecond line"

    # The sessions list names it with its id.
    page.goto(f"{module_server.url}/")
    headers, _ = _table(page, "#sessions")
    assert headers[:2] == ["ID", "Session"]
    row = page.locator(f"#sessions tbody tr[data-session-id='{session_id}'] td").all_inner_texts()
    assert row[0] == str(session_id) and row[1] == "rail test 7, camera 1.5 m above"
    ids = [int(t) for t in page.locator("#sessions tbody td.id").all_inner_texts()]
    assert ids == [s["id"] for s in _api(module_server, "/api/v1/sessions")]

    # Delete asks first; Cancel keeps the session, confirming removes it and goes back to the list.
    page.goto(f"{module_server.url}/sessions/{session_id}")
    _wait_for_charts(page)
    page.click("#delete-button")
    confirm = page.locator("#delete-confirm")
    assert confirm.is_visible()
    assert f"Delete session {session_id} “rail test 7, camera 1.5 m above”" in confirm.inner_text()
    assert "cannot be undone" in confirm.inner_text()
    _screenshot(page, "dashboard_session_delete_confirm.png")
    page.click("#delete-no")
    assert confirm.is_hidden()
    assert httpx.get(f"{module_server.url}/api/v1/sessions/{session_id}", timeout=30).status_code == 200
    page.click("#delete-button")
    with page.expect_navigation():
        page.click("#delete-yes")
    assert page.url == f"{module_server.url}/"
    assert httpx.get(f"{module_server.url}/api/v1/sessions/{session_id}", timeout=30).status_code == 404
    assert page.locator(f"#sessions tbody tr[data-session-id='{session_id}']").count() == 0
    assert session_id not in [s["id"] for s in _api(module_server, "/api/v1/sessions")]
    # The browser logs the refused rename (422) as a failed resource; that one, once, is expected.
    assert unexpected_errors(watched, module_server) == [
        "console: Failed to load resource: the server responded with a status of 422 (Unprocessable Entity) "
        f"[{module_server.url}/api/v1/sessions/{session_id}]"]
