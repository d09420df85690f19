"""Pages in real Chromium: the API docs offline, HTML error pages, the placements form's errors, the upload page.

One server and one browser for the module. Screenshots go to tests/artifacts/ (docs.png, redoc.png,
placements_error.png, error_page.png, upload_steps.png, extend_full_session.png).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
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

#: Kept in sessionStorage across the navigation that ends an upload: the step list and the two bars' texts.
RECORD_STEPS = """() => {
  const save = () => sessionStorage.setItem("steps", JSON.stringify({
    steps: [...document.querySelectorAll("#step-times li")].map((li) => li.textContent),
    upload: document.getElementById("upload-status").textContent,
    job: document.getElementById("job-status").textContent,
    phase: document.getElementById("phase").textContent}));
  new MutationObserver(save).observe(document.getElementById("progress-box"),
                                     {subtree: true, childList: true, characterData: true, attributes: true});
}"""


def _screenshot(page: Any, name: str) -> None:
    ARTIFACTS_DIR.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(ARTIFACTS_DIR / name), full_page=True)


@pytest.fixture(scope="module")
def stored_session(module_server: LiveServer) -> int:  # noqa: F811
    engine = make_engine(module_server.settings.resolved_database_url)
    try:
        return make_synthetic_session(make_session_factory(engine), module_server.settings.data_dir).session_id
    finally:
        engine.dispose()


@pytest.fixture
def offline(module_browser: Any, module_server: LiveServer) -> Iterator[Any]:  # noqa: F811
    """A watched page that can reach only this server: any request to another host is aborted and recorded."""
    with watched_page(module_browser) as watched:
        watched.blocked = []
        origin = module_server.url

        def block(route: Any) -> None:
            watched.blocked.append(route.request.url)
            route.abort()

        watched.page.route(lambda url: not url.startswith(origin) and not url.startswith(("data:", "blob:")), block)
        yield watched


def test_swagger_ui_lists_every_operation_offline(offline: Any, module_server: LiveServer) -> None:  # noqa: F811
    spec = httpx.get(f"{module_server.url}/openapi.json", timeout=30).json()
    operations = [(method.upper(), path) for path, item in spec["paths"].items() for method in item]
    page = offline.page
    page.goto(f"{module_server.url}/docs")
    page.wait_for_function(f"() => document.querySelectorAll('.opblock').length >= {len(operations)}",
                           timeout=60_000)
    shown = {(page.locator(".opblock-summary-method").nth(i).inner_text().strip(),
              page.locator(".opblock-summary-path").nth(i).get_attribute("data-path"))
             for i in range(page.locator(".opblock").count())}
    assert set(operations) <= shown, set(operations) - shown
    assert page.locator(".info .title").inner_text().startswith("Vantage")
    _screenshot(page, "docs.png")
    assert offline.blocked == [], offline.blocked  # it asked no other host for anything
    assert unexpected_errors(offline, module_server) == []  # no CSP violation, no failed load


def test_redoc_renders_the_operations_offline(offline: Any, module_server: LiveServer) -> None:  # noqa: F811
    page = offline.page
    page.goto(f"{module_server.url}/redoc")
    page.locator("h2", has_text="Every camera location of every session, filtered").first.wait_for(timeout=60_000)
    _screenshot(page, "redoc.png")
    assert offline.blocked == [], offline.blocked
    # ReDoc's own "API docs by Redocly" footer image points at cdn.redoc.ly; the CSP (img-src 'self') stops it
    # before it is fetched. That is the only thing it would load from elsewhere.
    logo = "https://cdn.redoc.ly/redoc/logo-mini.svg"
    errors = [e for e in unexpected_errors(offline, module_server) if logo not in e]
    assert errors == []


def test_a_missing_session_is_a_page_in_the_sites_layout(offline: Any, module_server: LiveServer) -> None:  # noqa: F811
    page = offline.page
    response = page.goto(f"{module_server.url}/sessions/999")
    assert response is not None and response.status == 404
    assert response.headers["content-type"].startswith("text/html")
    assert page.locator("h1").inner_text().startswith("Not found")
    assert page.locator("#error [role=alert]").inner_text() == "session 999 does not exist"
    assert page.locator("header nav a", has_text="Placements").is_visible()
    _screenshot(page, "error_page.png")
    # Reached by a link: the sessions list links nowhere wrong, so follow one of the error page's own links.
    page.click("text=All sessions")
    assert page.url == f"{module_server.url}/"
    errors = unexpected_errors(offline, module_server, allow=(f"{module_server.url}/sessions/999",))
    assert errors == []


def test_a_bad_placements_filter_keeps_the_input_with_the_message_beside_it(
        offline: Any, module_server: LiveServer, stored_session: int) -> None:  # noqa: F811
    page = offline.page
    page.goto(f"{module_server.url}/placements")
    page.fill("input[name=camera]", "synthetic")
    page.fill("input[name=board]", "11 by 8")
    with page.expect_navigation() as nav:
        page.click("#filter-button")
    assert nav.value is not None and nav.value.status == 422
    assert "board=11+by+8" in page.url
    board = page.locator("input[name=board]")
    assert board.input_value() == "11 by 8" and page.locator("input[name=camera]").input_value() == "synthetic"
    message = page.locator("label:has(input[name=board]) .field-error")
    assert message.is_visible()
    assert message.inner_text() == "board filter '11 by 8': expected COLSxROWS inner corners, e.g. 11x8 or 11x8@15"
    field, note = board.bounding_box(), message.bounding_box()
    assert field is not None and note is not None
    assert abs(note["x"] - field["x"]) < 40 and 0 <= note["y"] - (field["y"] + field["height"]) < 40  # right under it
    assert page.locator(".field-error").count() == 1
    assert "No placements shown" in page.locator("#filter-error").inner_text()
    _screenshot(page, "placements_error.png")
    page.fill("input[name=board]", "9x6")
    with page.expect_navigation() as nav:
        page.click("#filter-button")
    assert nav.value is not None and nav.value.status == 200
    assert page.locator(".field-error").count() == 0
    assert page.locator("#placements tbody tr").count() == 3  # the stored session's three locations
    _screenshot(page, "placements.png")
    allow = (f"{module_server.url}/placements?",)  # the 422 document itself is logged as a failed load
    assert unexpected_errors(offline, module_server, allow=allow) == []


def test_upload_shows_labelled_bars_and_the_time_of_each_step(
        offline: Any, module_server: LiveServer, simulated: Any) -> None:  # noqa: F811
    _, zip_path = simulated(locations=3, stops=6, path="pickplace")
    page = offline.page
    stub_viewer(page, module_server)
    page.goto(f"{module_server.url}/upload")
    link = page.locator("#readme-link")
    with page.expect_navigation():
        link.click()
    assert page.url == f"{module_server.url}/readme#import-layout"
    assert page.locator("#import-layout h2").inner_text() == "Import layout"
    assert page.locator("#import-layout").evaluate("e => e.getBoundingClientRect().top") < 100  # scrolled to it
    page.go_back()
    for bar, label in (("upload-progress", "Upload"), ("job-progress", "Analysis")):
        assert page.locator(f"label[for={bar}]").inner_text() == label
    page.evaluate(RECORD_STEPS)
    page.set_input_files("#archive", str(zip_path))
    page.click("#upload-button")
    try:
        page.wait_for_function("() => document.querySelectorAll('#step-times li').length >= 3", timeout=60_000)
        _screenshot(page, "upload_steps.png")
    except Exception:  # noqa: BLE001  (the analysis may be done before the screenshot; the record still has it)
        pass
    page.wait_for_url(re.compile(r"/sessions/\d+$"), timeout=240_000)
    record = json.loads(page.evaluate("sessionStorage.getItem('steps')"))
    steps = record["steps"]
    assert steps[0].startswith("Upload: ") and len(steps) >= 3, steps
    assert all(re.fullmatch(r".+: \d+\.\d s", s) for s in steps), steps
    assert any("detecting the board" in s for s in steps), steps
    assert re.fullmatch(r"\d+\.\d MiB in \d+\.\d s", record["upload"]), record
    assert re.fullmatch(r"100 % · \d+\.\d s", record["job"]), record
    assert record["phase"] == "Done"
    assert unexpected_errors(offline, module_server) == []


def test_a_full_session_dropped_into_add_to_this_session_says_use_upload(
        offline: Any, module_server: LiveServer, stored_session: int, simulated: Any) -> None:  # noqa: F811
    _, zip_path = simulated(locations=3, stops=6, path="pickplace")
    page = offline.page
    stub_viewer(page, module_server)
    page.goto(f"{module_server.url}/sessions/{stored_session}")
    page.set_input_files("#archive", str(zip_path))
    with page.expect_response(lambda r: r.url.endswith(f"/sessions/{stored_session}/extend")) as info:
        page.click("#upload-button")
    assert info.value.status == 422
    page.wait_for_function("() => document.getElementById('phase').textContent === 'Failed'", timeout=60_000)
    error = page.inner_text("#upload-error")
    assert "this is a full session" in error and "use Upload" in error and "unknown field" not in error
    assert page.locator("#upload-hint a").is_visible()
    assert page.locator("#upload-hint a").get_attribute("href").endswith("/upload")
    box = page.inner_text("#progress-box")
    assert "0.0 of 0.0 MiB" not in box and not re.search(r"Failed\s*:", box), box
    assert "refused by the server (HTTP 422)" in page.inner_text("#upload-status")
    assert page.locator("#upload-button").is_enabled()
    _screenshot(page, "extend_full_session.png")
    allow = (f"{module_server.url}/api/v1/sessions/{stored_session}/extend",)
    assert unexpected_errors(offline, module_server, allow=allow) == []


#: Stores the render time (ms after navigation start) of the element marked elementtiming="headline".
HEADLINE_OBSERVER = """new PerformanceObserver((list) => {
  const e = list.getEntries().find((x) => x.identifier === "headline");
  if (e) window.__headlineMs = e.renderTime || e.loadTime;
}).observe({ type: "element", buffered: true });"""


def test_the_headline_and_tables_paint_before_any_chart_script_and_charts_draw_as_they_scroll_in(
        offline: Any, module_server: LiveServer, stored_session: int) -> None:  # noqa: F811
    page = offline.page
    stub_viewer(page, module_server)
    held: list[Any] = []
    page.route("**/static/vendor/plotly-*.min.js", lambda route: held.append(route))  # held back until released
    page.add_init_script(HEADLINE_OBSERVER)
    page.goto(f"{module_server.url}/sessions/{stored_session}", wait_until="commit")
    page.wait_for_function("() => window.__headlineMs > 0", timeout=60_000)  # painted while plotly.js is pending
    assert held and page.evaluate("typeof Plotly") == "undefined"
    assert page.locator("#answer .headline").first.is_visible()
    assert page.locator("#locations tbody tr").count() == 3 and page.locator(".js-plotly-plot").count() == 0
    held[0].continue_()
    page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
    page.wait_for_selector("#dy-chart .main-svg", timeout=60_000)  # on the first screen: drawn at once
    waiting = page.evaluate("window.vantageLazy.waiting()")
    assert waiting > 0 and page.locator("#views-LOC3 .main-svg").count() == 0  # in a closed panel: not yet
    views = page.locator("#views-LOC1")
    views.scroll_into_view_if_needed()
    views.locator(".main-svg").first.wait_for(timeout=60_000)  # drawn as it came into view
    assert page.evaluate("window.vantageLazy.waiting()") < waiting
    page.evaluate("() => window.dispatchEvent(new Event('beforeprint'))")  # printing gets every chart
    assert page.evaluate("window.vantageLazy.waiting()") == 0
    for chart in ("views-LOC2", "views-LOC3", "registration-LOC1"):  # (this session stores no coverage counts)
        assert page.locator(f"#{chart} .main-svg").count() >= 1, f"{chart} not drawn for print"
    drawn = page.locator("[data-drawn='1']")
    assert drawn.count() == page.locator("[data-drawn='1'].js-plotly-plot").count() == 5  # ΔY, 3 views, 1 registration
    assert unexpected_errors(offline, module_server) == []


def test_the_session_page_reads_without_javascript(module_browser: Any, module_server: LiveServer,  # noqa: F811
                                                   stored_session: int) -> None:
    context = module_browser.new_context(java_script_enabled=False)
    try:
        page = context.new_page()
        page.goto(f"{module_server.url}/sessions/{stored_session}")
        assert re.match(r"Move the camera ", page.locator("#answer .headline").first.inner_text())
        assert page.locator("#locations tbody tr").count() == 3
        assert page.locator("#locations thead th").last.inner_text() == "Verdict"
        assert page.locator("#session-target").inner_text().startswith("chessboard ")
        board = page.locator("#board-svg").get_attribute("href")
        assert board == f"/api/v1/sessions/{stored_session}/board.svg"
        svg = httpx.get(module_server.url + board, timeout=30)
        assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml")
    finally:
        context.close()
