"""The session page by keyboard and for screen readers, in real Chromium: an automated accessibility pass
(axe-core, vendored in tests/data/axe-core and injected from disk) with no serious or critical violation on the
pages a first session visits, and a view excluded from the views table by keyboard alone, then undone."""

from __future__ import annotations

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
from tests.conftest import SCRIPT_HEADERS, TEST_DATA_DIR
from tests.sessions_support import wait_for_job

pytestmark = [pytest.mark.browser, pytest.mark.slow]

AXE = TEST_DATA_DIR / "axe-core" / "axe.min.js"
BLOCKING = ("serious", "critical")


def axe_violations(page: Any, server: LiveServer) -> list[str]:
    """axe-core's serious and critical violations of the page as 'rule: target …' lines (WCAG 2 A/AA rules).
    The vendored file is served to the page from its own origin (the pages' CSP allows 'self' scripts only)."""
    url = f"{server.url}/__test__/axe.min.js"
    page.route(url, lambda route: route.fulfill(status=200, content_type="text/javascript", body=AXE.read_bytes()))
    page.add_script_tag(url=url)
    result = page.evaluate("""async () => {
        const r = await axe.run(document, {runOnly: {type: 'tag', values: ['wcag2a', 'wcag2aa', 'wcag21a', 'wcag21aa']},
                                           resultTypes: ['violations']});
        return r.violations.map((v) => ({id: v.id, impact: v.impact, help: v.help,
                                         nodes: v.nodes.slice(0, 3).map((n) => n.target.join(' '))}));
    }""")
    return [f"{v['id']} ({v['impact']}): {v['help']} — {'; '.join(v['nodes'])}" for v in result
            if v["impact"] in BLOCKING]


@pytest.fixture(scope="module")
def imported(module_server: LiveServer, simulated: Any) -> int:  # noqa: F811
    _, zip_path = simulated(locations=3, stops=6, path="pickplace")
    with httpx.Client(base_url=module_server.url, headers=dict(SCRIPT_HEADERS), timeout=60) as client:
        r = client.post("/api/v1/sessions/import", content=zip_path.read_bytes(),
                        headers={"Content-Type": "application/zip"})
        assert r.status_code == 202, r.text
        job = wait_for_job(client, r.json()["job_url"], timeout_s=300)
        assert job["status"] == "done", job
        return int(r.json()["session_id"])


@pytest.mark.parametrize("path", ["/", "/upload", "/sessions/{sid}", "/readme", "/plan", "/placements"])
def test_pages_pass_the_accessibility_check(module_browser: Any, module_server: LiveServer,  # noqa: F811
                                            imported: int, path: str) -> None:
    with watched_page(module_browser) as watched:
        page = watched.page
        stub_viewer(page, module_server)
        page.goto(module_server.url + path.format(sid=imported))
        if "sessions" in path:
            page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
        violations = axe_violations(page, module_server)
        assert not violations, "\n".join(violations)


def test_a_view_is_excluded_and_the_exclusion_undone_by_keyboard(module_browser: Any,  # noqa: F811
                                                                 module_server: LiveServer,  # noqa: F811
                                                                 imported: int) -> None:
    label = "LOC2"
    report = httpx.get(f"{module_server.url}/api/v1/sessions/{imported}/report", timeout=30).json()
    loc = next(x for x in report["locations"] if x["label"] == label)
    worst = max((v for v in loc["views"] if v["detected"]), key=lambda v: v["rms_px"])["stop"]
    with watched_page(module_browser) as watched:
        page = watched.page
        stub_viewer(page, module_server)
        page.goto(f"{module_server.url}/sessions/{imported}")
        page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
        summary = page.locator(f"#location-{label} > summary")
        summary.focus()
        page.keyboard.press("Enter")  # open the closed location panel
        assert page.locator(f"#location-{label}").get_attribute("open") is not None
        box = page.locator(f"#exclude-{label}-{worst}")
        assert box.is_visible() and not box.is_checked()
        assert page.locator(f"label[for='exclude-{label}-{worst}']").inner_text().startswith("exclude")
        # reach the checkbox with Tab from the panel's summary, as a keyboard user would
        for _ in range(200):
            page.keyboard.press("Tab")
            if page.evaluate("() => document.activeElement.id") == f"exclude-{label}-{worst}":
                break
        else:
            raise AssertionError(f"Tab never reached the checkbox of stop {worst}")
        page.keyboard.press("Space")
        dialog = page.locator(f"#exclusion-{label}")
        assert f"Exclude stop {worst}" in dialog.inner_text()
        assert page.evaluate("() => document.activeElement.className") == "confirm-yes"
        with page.expect_navigation(timeout=180_000):
            page.keyboard.press("Enter")
        page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
        assert page.locator(f"#exclude-{label}-{worst}").is_checked()
        assert page.locator(f"#location-{label} .excluded-list").inner_text() == worst
        assert page.evaluate("() => document.activeElement.className") == "undo"
        with page.expect_navigation(timeout=180_000):
            page.keyboard.press("Enter")
        page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
        assert not page.locator(f"#exclude-{label}-{worst}").is_checked()
        assert page.locator(f"#location-{label} .excluded-list").inner_text() == "none"
        assert unexpected_errors(watched, module_server) == []
