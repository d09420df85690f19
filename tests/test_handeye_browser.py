"""The session page's hand-eye section in a real browser (Debian's Chromium) against a real uvicorn: a
simulated session with a robot imported through the API, its table, per-stop chart, solvers and warnings."""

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
from tests.conftest import ARTIFACTS_DIR
from tests.sessions_support import wait_for_job

pytestmark = pytest.mark.browser


class _Client:
    def __init__(self, base: str) -> None:
        self.base = base

    def get(self, url: str) -> httpx.Response:
        return httpx.get(self.base + url, timeout=30)


@pytest.fixture(scope="module")
def session_id(module_server: LiveServer, simulated: Any) -> int:  # noqa: F811
    _, zip_path = simulated(locations=3, stops=6, robot=True)
    r = httpx.post(f"{module_server.url}/api/v1/sessions/import", timeout=60, headers={"X-Requested-With": "vantage"},
                   files={"archive": ("s.zip", zip_path.read_bytes(), "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(_Client(module_server.url), r.json()["job_url"], timeout_s=300)
    assert job["status"] == "done", job
    return int(r.json()["session_id"])


def test_handeye_section_shows_the_report(module_server: LiveServer, module_browser: Any,  # noqa: F811
                                          session_id: int) -> None:
    report = httpx.get(f"{module_server.url}/api/v1/sessions/{session_id}/report", timeout=30).json()
    with watched_page(module_browser) as watched:
        page = watched.page
        stub_viewer(page, module_server)
        page.goto(f"{module_server.url}/sessions/{session_id}")
        rows = page.locator("#handeye-table tbody tr")
        assert rows.count() == len(report["locations"])
        for i, loc in enumerate(report["locations"]):
            cell = rows.nth(i).locator(".he-overall").inner_text()
            assert cell == f"{loc['handeye']['overall_mm']:.3f}"
        first = report["locations"][0]
        details = page.locator(f"#handeye-{first['label']}")
        details.locator(":scope > summary").click()
        chart = page.locator(f"#handeye-chart-{first['label']}")
        page.wait_for_function(f"() => document.querySelector('#handeye-chart-{first['label']} .main-svg') !== null",
                               timeout=60_000)
        assert chart.locator(".ytitle").text_content().startswith("board-centre error")  # SVG text
        assert details.locator(".handeye-stops tbody tr").count() == first["handeye"]["n_stops"]
        assert details.locator(".handeye-solvers tbody tr").count() == 7
        ARTIFACTS_DIR.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS_DIR / "handeye_section.png"), full_page=True)
        assert unexpected_errors(watched, module_server) == []
