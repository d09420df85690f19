"""Upload progress in real Chromium: one line per stage, updated in place (its counter and time), a bar that
never goes back, an estimate of the time left, and each stage's measured share of the analysis remembered
for the next upload's weighted bar."""

from __future__ import annotations

import json
import re
import time
from typing import Any

import pytest

from tests.browser_support import (  # noqa: F401
    HOLD_BOUND_S,
    JobHold,
    LiveServer,
    hold_jobs_at,
    module_browser,
    module_server,
    stub_viewer,
    unexpected_errors,
    watched_page,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

RECORD = """() => {
  const save = () => {
    const log = JSON.parse(sessionStorage.getItem("progress-log") || "[]");
    log.push({steps: [...document.querySelectorAll("#step-times li")].map((li) => li.textContent),
              step: document.getElementById("step").textContent,
              job: document.getElementById("job-progress").value,
              status: document.getElementById("job-status").textContent});
    sessionStorage.setItem("progress-log", JSON.stringify(log));
  };
  sessionStorage.removeItem("progress-log");
  new MutationObserver(save).observe(document.getElementById("progress-box"),
                                     {subtree: true, childList: true, characterData: true, attributes: true});
}"""


#: How long `_upload` waits for the session's page: longer than a hold's bound, so that a hold never released
#: has failed its job (the page shows the hold's message, which the failure quotes) before this wait gives up.
PAGE_WAIT_S = HOLD_BOUND_S + 60


def _upload(page: Any, server: LiveServer, zip_path: Any) -> list[dict[str, Any]]:
    from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

    stub_viewer(page, server)
    page.goto(f"{server.url}/upload")
    page.evaluate(RECORD)
    page.set_input_files("#archive", str(zip_path))
    page.click("#upload-button")
    try:
        page.wait_for_url(re.compile(r"/sessions/\d+$"), timeout=PAGE_WAIT_S * 1000)
    except PlaywrightTimeoutError:
        shown = page.text_content("#upload-error") or "no error shown"
        raise AssertionError(f"the session's page did not open within {PAGE_WAIT_S:g} s: {shown}") from None
    return json.loads(page.evaluate("sessionStorage.getItem('progress-log')") or "[]")


#: The step the running job is held at until the page has drawn it (after detection: a progress past 3 %).
HELD_STEP = "calibrating "


def _release_once_drawn(page: Any, hold: JobHold) -> list[dict[str, Any]]:
    """Route the page's job answers through unchanged; the first request after the page was given an answer of
    the held step (so it drew that answer: it asks again only then) releases the job. The held answers given."""
    held: list[dict[str, Any]] = []

    def job_answer(route: Any) -> None:
        if held:
            hold.release()
        answer = route.fetch()
        body = answer.json()
        if body["status"] == "running" and body["step"].startswith(HELD_STEP):
            held.append(body)
        route.fulfill(response=answer)

    page.route(re.compile(r"/api/v1/jobs/[0-9a-f]{32}$"), job_answer)
    return held


def test_progress_has_one_line_per_stage_an_eta_and_remembers_the_stage_shares(
        module_browser: Any, module_server: LiveServer, simulated: Any) -> None:  # noqa: F811
    # The job is held in its calibration step until the page has drawn an answer of it: the page sees the job
    # running past 3 % (where it shows an estimate) however fast the machine is against its 0.4 s poll.
    _, zip_path = simulated(locations=3, stops=6, path="pickplace")
    with watched_page(module_browser) as watched, hold_jobs_at(HELD_STEP) as hold:
        page = watched.page
        for run in (1, 2):
            hold.arm()
            held = _release_once_drawn(page, hold)
            log = _upload(page, module_server, zip_path)
            page.unroute(re.compile(r"/api/v1/jobs/[0-9a-f]{32}$"))
            assert held and hold.released.is_set(), "the page was never given an answer of the held step"
            # What the page showed for the held step (run 2: weighted by the remembered stage shares, not the
            # job's own progress): a fraction past 3 %, where it shows an estimate of the time left.
            drawn = next((e for e in log if e["step"].startswith(HELD_STEP)), None)
            assert drawn is not None, f"the page never showed the held step: {log[-1]}"
            assert 0.03 <= drawn["job"] < 1, drawn
            assert re.search(r"about \d+\.\d s left", drawn["status"]), drawn
            assert log, "the progress box never changed"
            last = log[-1]["steps"]
            names = [s.rsplit(": ", 1)[0].split(" (")[0] for s in last]
            assert len(names) == len(set(names)), f"a stage has more than one line: {last}"
            assert names[0] == "Upload" and any(n == "detecting the board" for n in names), names
            counters = [s for e in log for s in e["steps"] if s.startswith("detecting the board (")]
            assert counters and all(re.fullmatch(r"detecting the board \(\d+/\d+ images\): \d+\.\d s", s)
                                    for s in counters), counters
            jobs = [e["job"] for e in log]
            assert jobs == sorted(jobs) and jobs[-1] == 1.0
            statuses = [e["status"] for e in log]
            assert any(re.search(r"\d+ % · \d+\.\d s · about \d+\.\d s left", s) for s in statuses), statuses
            assert re.fullmatch(r"100 % · \d+\.\d s", statuses[-1]), statuses[-1]
            stored = json.loads(page.evaluate("localStorage.getItem('vantage-stage-shares')"))
            assert stored["n"] == run
            assert sum(stored["shares"].values()) == pytest.approx(1.0, abs=1e-6)
            assert "detecting the board" in stored["shares"] and "Upload" not in stored["shares"]
        assert unexpected_errors(watched, module_server) == []


def test_a_page_that_reads_the_job_only_after_it_ended_still_shows_every_stage(
        module_browser: Any, module_server: LiveServer, simulated: Any) -> None:  # noqa: F811
    # The job's answers are held back until the job has ended: the page then reads one answer only, as a page
    # polling less often than the stages change would; each stage still gets its line, from the job's record.
    _, zip_path = simulated(locations=2, stops=4, path="pickplace")

    def when_done(route: Any) -> None:
        deadline = time.monotonic() + 300  # bounds a failure: the import takes seconds idle
        while (answer := route.fetch()).json()["status"] not in ("done", "failed"):
            assert time.monotonic() < deadline, "the job did not end within 300 s"
            page.wait_for_timeout(200)
        route.fulfill(response=answer)

    with watched_page(module_browser) as watched:
        page = watched.page
        page.route(re.compile(r"/api/v1/jobs/[0-9a-f]{32}$"), when_done)
        log = _upload(page, module_server, zip_path)
        last = log[-1]["steps"]
        names = [s.rsplit(": ", 1)[0].split(" (")[0] for s in last]
        assert names[:3] == ["Upload", "Waiting for the analysis to start", "unpacking the zip"], names
        assert "detecting the board (8/8 images)" in [s.rsplit(": ", 1)[0] for s in last], last
        assert names.index("detecting the board") < names.index("intrinsics: shared"), names
        assert all(re.fullmatch(r".*: \d+\.\d s", s) for s in last), last
        assert unexpected_errors(watched, module_server) == []
