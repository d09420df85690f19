"""The session page in real Chromium as an offline tool: charts without cloud or share buttons and with their
modebar out of the Tab order, the report downloaded from the page (HTML and PDF), and Chromium's own print of
the page with the whole locations table and every (closed) location section."""

from __future__ import annotations

import io
import time
from typing import Any

import pytest

from tests.browser_support import (  # noqa: F401
    LiveServer,
    module_browser,
    module_server,
    stub_viewer,
    unexpected_errors,
    watched_page,
)
from tests.factories import make_synthetic_session
from vantage.store.db import make_engine, make_session_factory

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def stored_session(module_server: LiveServer) -> int:  # noqa: F811
    engine = make_engine(module_server.settings.resolved_database_url)
    try:
        return make_synthetic_session(make_session_factory(engine), module_server.settings.data_dir,
                                      register=("LOC1", "LOC2")).session_id
    finally:
        engine.dispose()


def _open(page: Any, server: LiveServer, sid: int) -> None:
    stub_viewer(page, server)
    page.goto(f"{server.url}/sessions/{sid}")
    page.wait_for_function("() => document.body.dataset.chartsReady === '1'", timeout=60_000)


def _pdf_text(data: bytes) -> str:
    pypdf = pytest.importorskip("pypdf")
    return " ".join(" ".join(p.extract_text() for p in pypdf.PdfReader(io.BytesIO(data)).pages).split())


def test_charts_offer_no_cloud_and_keep_the_modebar_out_of_the_tab_order(module_browser: Any,  # noqa: F811
                                                                         module_server: LiveServer,  # noqa: F811
                                                                         stored_session: int) -> None:
    with watched_page(module_browser) as watched:
        page = watched.page
        _open(page, module_server, stored_session)
        page.hover("#dy-chart")
        buttons = page.eval_on_selector_all(".modebar-btn", "bs => bs.map((b) => [b.dataset.title || '', b.tabIndex])")
        assert buttons, "no modebar was drawn"
        titles = [t for t, _ in buttons]
        assert not [t for t in titles if "Cloud" in t or "Share" in t or "Chart Studio" in t], titles
        assert any("png" in t.lower() or "download" in t.lower() for t in titles), titles  # the image export kept
        assert not [t for t, tab in buttons if tab != -1], "modebar buttons in the Tab order"
        assert page.locator("text=Plotly Cloud").count() == 0
        focused = []
        for _ in range(40):
            page.keyboard.press("Tab")
            focused.append(page.evaluate("() => document.activeElement.className || document.activeElement.tagName"))
        assert not [f for f in focused if "modebar" in str(f)], focused
        assert unexpected_errors(watched, module_server) == []


def test_the_report_downloads_from_the_page_as_html_and_pdf(module_browser: Any,  # noqa: F811
                                                            module_server: LiveServer,  # noqa: F811
                                                            stored_session: int, tmp_path) -> None:
    with watched_page(module_browser) as watched:
        page = watched.page
        _open(page, module_server, stored_session)
        with page.expect_download() as info:
            page.click("#download-report-html")
        html_path = tmp_path / info.value.suggested_filename
        info.value.save_as(html_path)
        assert html_path.name == f"vantage-session-{stored_session}-report.html"
        html = html_path.read_text(encoding="utf-8")
        for marker in ('id="doc-locations"', "<th>Verdict</th>", 'id="doc-signature"', 'id="doc-inputs-sha256"',
                       'id="doc-location-LOC3"', "<svg "):
            assert marker in html, marker
        with page.expect_download() as info:
            page.click("#download-report-pdf")
        pdf = info.value.path().read_bytes()
        assert pdf.startswith(b"%PDF")
        text = _pdf_text(pdf)
        for title in ("Recommendation", "Locations", "Verdict", "Location LOC3", "Inputs", "Sign-off"):
            assert title in text, title


def test_printing_the_page_keeps_the_last_column_and_opens_every_location(module_browser: Any,  # noqa: F811
                                                                          module_server: LiveServer,  # noqa: F811
                                                                          stored_session: int) -> None:
    with watched_page(module_browser) as watched:
        page = watched.page
        _open(page, module_server, stored_session)
        assert page.locator("#location-LOC3").get_attribute("open") is None  # closed on screen
        page.evaluate("() => window.dispatchEvent(new Event('beforeprint'))")
        page.emulate_media(media="print")
        text = _pdf_text(page.pdf(format="A4"))
        assert "Verdict" in text and "Views used" in text
        assert "Registration to the tracker" in text and text.count("Intrinsics (") >= 3  # LOC2, LOC3 were closed
        assert "Rename / edit notes" not in text and "Upload and recompute" not in text  # no buttons, no forms
        table_right = page.evaluate("() => document.querySelector('#locations').getBoundingClientRect().right")
        body_right = page.evaluate("() => document.querySelector('main').getBoundingClientRect().right")
        assert table_right <= body_right + 1


def test_the_3d_viewer_loads_only_when_its_panel_is_opened(module_browser: Any,  # noqa: F811
                                                           module_server: LiveServer,  # noqa: F811
                                                           stored_session: int) -> None:
    with watched_page(module_browser) as watched:
        page = watched.page
        requested: list[str] = []
        pending: set[Any] = set()
        sizes: dict[str, int] = {}

        def started(r: Any) -> None:
            requested.append(r.url)
            pending.add(r)

        def finished(r: Any) -> None:
            sizes[r.url] = r.sizes()["responseBodySize"]
            pending.discard(r)

        page.on("request", started)
        page.on("requestfinished", finished)
        page.on("requestfailed", lambda r: pending.discard(r))
        _open(page, module_server, stored_session)
        # The page asks for nothing more on its own once loaded (its fetches answer a click or a running job):
        # after its load event and its charts, every request it made has ended (counted below), and every
        # resource it lists itself is one of them (not: the network was quiet for 500 ms).
        page.wait_for_function("() => document.readyState === 'complete'", timeout=60_000)
        deadline = time.monotonic() + 60  # bounds a failure: the requests end within milliseconds idle
        while pending:
            assert time.monotonic() < deadline, f"requests still open after 60 s: {[r.url for r in pending]}"
            page.wait_for_timeout(50)  # lets Playwright deliver the requests' events
        listed = page.evaluate("() => performance.getEntriesByType('resource').map((e) => e.name)")
        assert listed and not [u for u in listed if u not in sizes], (listed, sorted(sizes))
        assert not [u for u in requested if "/viewer/" in u or u.endswith("recording.rrd")], requested
        before_kb = sum(sizes.values()) / 1024
        assert before_kb < 2.5 * 1024, f"{before_kb:.0f} KiB before the 3D panel is opened"
        frame = page.locator("#rerun-viewer")
        assert frame.get_attribute("src") is None and "/viewer/" in (frame.get_attribute("data-src") or "")
        with page.expect_request(lambda r: "/viewer/" in r.url, timeout=60_000):
            page.locator("#viewer-panel > summary").click()
        assert "/viewer/" in (frame.get_attribute("src") or "")
        assert unexpected_errors(watched, module_server) == []
