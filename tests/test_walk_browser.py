"""A new user's first session, end to end in real Chromium against a real uvicorn (the issue's "done when").

One walk, in the order a first session goes: the upload page (accessibility pass), a small simulated zip (3
locations × 5 stops) uploaded through the form, the progress box (one line per stage, updated in place, the bar
only moving forward), the session page's headline, a view excluded from the views table by keyboard alone
(Tab, Space, Enter) and the exclusion undone (Enter on the focused Undo), the report downloaded as HTML and PDF
(the locations table up to its last column, every section), the 3D panel opened, and the accessibility pass on
the session page. The Rerun viewer is stubbed (tests/browser_support.stub_viewer): under software GL the real
one keeps the page's main thread busy; that the panel requests it only when opened is what is checked here,
the real viewer's own page is covered by test_dashboard_browser.
"""

from __future__ import annotations

import io
import json
import re
from html.parser import HTMLParser
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import pytest

from tests.browser_support import (  # noqa: F401
    LiveServer,
    module_browser,
    module_server,
    stub_viewer,
    unexpected_errors,
    watched_page,
)
from tests.test_keyboard_browser import axe_violations

pytestmark = [pytest.mark.browser, pytest.mark.slow]

LABELS = ("LOC1", "LOC2", "LOC3")
#: The report's sections (id → the title its PDF shows), the per-location ones added per label.
SECTIONS = {"doc-answer": "Recommendation", "doc-locations": "Locations", "doc-prediction": "along the rail",
            "doc-evidence": "coincide with the least error", "doc-filters": "Image filter study",
            "doc-inputs": "Inputs", "doc-signature": "Sign-off",
            **{f"doc-location-{label}": f"Location {label}" for label in LABELS}}
LOCATIONS_HEAD = ["Location", "d (cm)", "ΔY mean (mm)", "ΔY Σ (mm)", "Overall error (mm)", "Ex (mm)", "Ey (mm)",
                  "Ez (mm)", "Reprojection RMS (px)", "Views used", "Verdict"]

#: Every change of the upload page's progress box, kept in sessionStorage across the navigation that ends it.
RECORD = """() => {
  const box = document.getElementById("progress-box");
  const snap = () => {
    const log = JSON.parse(sessionStorage.getItem("walk-log") || "[]");
    log.push({ hidden: box.hidden, phase: document.getElementById("phase").textContent,
               job: document.getElementById("job-progress").value,
               lines: [...document.querySelectorAll("#step-times li")].map((li) => li.textContent),
               error: document.getElementById("upload-error").textContent });
    sessionStorage.setItem("walk-log", JSON.stringify(log));
  };
  new MutationObserver(snap).observe(box, { subtree: true, childList: true, characterData: true, attributes: true });
}"""


class _Sections(HTMLParser):
    """The report document's section ids and its locations table (header and rows of cell texts)."""

    def __init__(self) -> None:
        super().__init__()
        self.ids: list[str] = []
        self.head: list[str] = []
        self.rows: list[list[str]] = []
        self._in_locations = False
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._header = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "section" and a.get("id"):
            self.ids.append(a["id"] or "")
            self._in_locations = a.get("id") == "doc-locations"
        elif self._in_locations and tag == "tr":
            self._row = []
        elif self._in_locations and tag in ("th", "td"):
            self._cell, self._header = [], tag == "th"

    def handle_endtag(self, tag: str) -> None:
        if tag == "section":
            self._in_locations = False
        elif self._in_locations and tag in ("th", "td") and self._cell is not None and self._row is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif self._in_locations and tag == "tr" and self._row is not None:
            if self._header:
                self.head = self._row
            else:
                self.rows.append(self._row)
            self._row = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def _tab_to(page: Any, element_id: str) -> None:
    for _ in range(200):
        page.keyboard.press("Tab")
        if page.evaluate("() => document.activeElement.id") == element_id:
            return
    raise AssertionError(f"Tab never reached #{element_id}")


def _verdicts(page: Any) -> list[str]:
    return [page.locator(f"#locations tr[data-location='{label}'] td.verdict").inner_text().strip()
            for label in LABELS]


def _upload(page: Any, server: LiveServer, zip_path: Path) -> list[dict[str, Any]]:
    """Upload `zip_path` through the form; the progress box's changes until the session page opened."""
    page.goto(f"{server.url}/upload")
    violations = axe_violations(page, server)
    assert not violations, "\n".join(violations)
    page.evaluate("() => sessionStorage.removeItem('walk-log')")
    page.evaluate(RECORD)
    page.set_input_files("#archive", str(zip_path))
    page.click("#upload-button")
    page.wait_for_url(re.compile(r"/sessions/\d+$"), timeout=240_000)
    return json.loads(page.evaluate("sessionStorage.getItem('walk-log')") or "[]")


def _check_progress(log: list[dict[str, Any]]) -> None:
    assert log and all(e["error"] == "" for e in log), log
    phases = [e["phase"] for e in log]
    assert [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]] == ["Uploading", "Analysing", "Done"]
    jobs = [e["job"] for e in log]
    assert jobs == sorted(jobs) and jobs[-1] == 1.0, jobs  # the bar only moves forward, and ends full
    lines = log[-1]["lines"]
    stages = [re.sub(r"[:(].*", "", line).strip() for line in lines]
    assert lines and len(stages) == len(set(stages)), lines  # one line per stage, its count updated in place
    assert any("detecting the board" in line for line in lines), lines


def _exclude_and_undo(page: Any, label: str, stop: str) -> None:
    """Exclude `stop` of `label` from its views table by keyboard only, re-solve, then undo."""
    page.locator(f"#location-{label} > summary").focus()
    page.keyboard.press("Enter")  # open the location's panel
    _tab_to(page, f"exclude-{label}-{stop}")
    page.keyboard.press("Space")
    assert f"Exclude stop {stop}" in page.locator(f"#exclusion-{label}").inner_text()
    assert page.evaluate("() => document.activeElement.className") == "confirm-yes"
    with page.expect_navigation(timeout=180_000):
        page.keyboard.press("Enter")
    page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
    assert page.locator(f"#exclude-{label}-{stop}").is_checked()
    assert page.locator(f"#location-{label} .excluded-list").inner_text() == stop
    assert page.locator(f"#views-table-{label} tr[data-stop='{stop}'] td").nth(1).inner_text() == "— (excluded)"
    assert page.evaluate("() => document.activeElement.className") == "undo"
    with page.expect_navigation(timeout=180_000):
        page.keyboard.press("Enter")
    page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
    assert not page.locator(f"#exclude-{label}-{stop}").is_checked()
    assert page.locator(f"#location-{label} .excluded-list").inner_text() == "none"


def _check_reports(page: Any, tmp_path: Path, verdicts: list[str]) -> None:
    with page.expect_download(timeout=180_000) as info:
        page.click("#download-report-html")
    html_path = tmp_path / info.value.suggested_filename
    info.value.save_as(html_path)
    doc = _Sections()
    doc.feed(html_path.read_text(encoding="utf-8"))
    assert set(SECTIONS) <= set(doc.ids), sorted(set(SECTIONS) - set(doc.ids))
    assert doc.head == LOCATIONS_HEAD, doc.head
    assert [row[0].split()[0] for row in doc.rows] == list(LABELS)
    assert all(len(row) == len(LOCATIONS_HEAD) for row in doc.rows), doc.rows
    assert [row[-1] for row in doc.rows] == verdicts  # the last column, as on the page
    with page.expect_download(timeout=180_000) as info:  # the PDF is rendered per request (WeasyPrint)
        page.click("#download-report-pdf")
    pdf = info.value.path().read_bytes()
    assert pdf.startswith(b"%PDF")
    pypdf = pytest.importorskip("pypdf")
    text = " ".join(" ".join(p.extract_text() for p in pypdf.PdfReader(io.BytesIO(pdf)).pages).split())
    missing = [title for title in SECTIONS.values() if title not in text]
    assert not missing, missing
    assert "Views used Verdict" in text  # the locations table's header up to its last column
    for verdict in verdicts:
        assert verdict in text, verdict


def test_a_new_users_first_session_end_to_end(module_browser: Any, module_server: LiveServer,  # noqa: F811
                                              simulated: Any, tmp_path: Path) -> None:
    _, zip_path = simulated(locations=3, stops=5, path="pickplace")
    with watched_page(module_browser) as watched:
        page = watched.page
        stub_viewer(page, module_server)
        viewer_requests: list[str] = []
        page.on("request", lambda r: viewer_requests.append(r.url) if "/viewer/" in r.url else None)

        _check_progress(_upload(page, module_server, zip_path))
        sid = int(page.url.rsplit("/", 1)[1])
        page.wait_for_selector("body[data-charts-ready='1']", timeout=60_000)
        headline = page.locator("#answer .headline").first.inner_text()
        assert re.fullmatch(r"Move the camera [\d.]+ cm from LOC1 .*\.", headline), headline
        assert page.locator("#locations tbody tr").count() == len(LABELS)

        report = page.evaluate("() => JSON.parse(document.getElementById('report-data').textContent)")
        loc = next(x for x in report["locations"] if x["label"] == "LOC2")
        worst = max((v for v in loc["views"] if v["detected"]), key=lambda v: v["rms_px"])["stop"]
        _exclude_and_undo(page, "LOC2", worst)
        assert page.url.startswith(f"{module_server.url}/sessions/{sid}")

        _check_reports(page, tmp_path, _verdicts(page))

        assert viewer_requests == []  # nothing of the 3D viewer before its panel is opened
        page.locator("#viewer-panel > summary").focus()
        with page.expect_request(lambda r: "/viewer/" in r.url, timeout=30_000):
            page.keyboard.press("Enter")
        src = page.locator("#rerun-viewer").get_attribute("src") or ""
        assert f"/viewer/?url={module_server.url}/api/v1/sessions/{sid}/recording.rrd&" in unquote(src), src
        assert "left out of this test" in page.frame_locator("#rerun-viewer").locator("body").inner_text()

        violations = axe_violations(page, module_server)
        assert not violations, "\n".join(violations)
        assert unexpected_errors(watched, module_server) == []
