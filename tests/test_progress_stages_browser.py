"""The upload page's stage lines from the job's own record (`stages` of `GET /api/v1/jobs/{id}`), in real
Chromium against scripted job answers: the upload's answer and each poll's are fixed here, so the page's
logic is checked on sequences a live job shows only by chance — a stage entered again, a retry of the job
after a lost worker, a record read only once the job has ended, the estimate of the time left."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from tests.browser_support import LiveServer, module_browser, module_server, watched_page  # noqa: F401

pytestmark = pytest.mark.browser

JOB = "0123456789abcdef0123456789abcdef"


def _stage(name: str, seconds: float, step: str | None = None) -> dict[str, Any]:
    return {"stage": name, "seconds": seconds, "step": step or name}


def _answer(status: str, step: str, stages: list[dict[str, Any]] | None, progress: float = 0.5) -> dict[str, Any]:
    return {"id": JOB, "kind": "import", "session_id": 1, "status": status, "progress": progress, "step": step,
            "stages": stages or [], "error": None, "created_at": "2026-12-24T05:00:00Z",
            "started_at": "2026-12-24T05:00:00Z", "finished_at": None, "worker": "cell:1"}


LINES = "() => [...document.querySelectorAll('#step-times li')].map((li) => li.textContent)"


def _lines_after(page: Any, server: LiveServer, tmp_path: Path, answers: list[dict[str, Any]],
                 hold_first_ms: int = 0, probe: str = LINES) -> list[Any]:
    """Upload a file; the server's 202 and the job's answers are `answers`, one per poll (the last repeated),
    the first held back `hold_first_ms`. What `probe` (by default the step lines) reads after each answer was
    drawn."""
    seen: list[Any] = []
    served = {"n": 0}

    def accept(route: Any) -> None:
        route.fulfill(status=202, content_type="application/json", body=json.dumps(
            {"session_id": 1, "job_id": JOB, "job_url": f"/api/v1/jobs/{JOB}", "session_url": "/upload#done"}))

    def job(route: Any) -> None:
        k = served["n"]
        if k > 0:  # the page drew the previous answer before it asked again
            seen.append(page.evaluate(probe))
        served["n"] = k + 1
        if k == 0 and hold_first_ms:
            page.wait_for_timeout(hold_first_ms)
        route.fulfill(status=200, content_type="application/json", body=json.dumps(answers[min(k, len(answers) - 1)]))

    page.route(re.compile(r"/api/v1/sessions/import$|/upload$"), lambda r: accept(r) if r.request.method == "POST"
               else r.continue_())
    page.route(re.compile(rf"/api/v1/jobs/{JOB}$"), job)
    page.goto(f"{server.url}/upload")
    archive = tmp_path / "session.zip"
    archive.write_bytes(b"PK\x05\x06" + bytes(18))
    page.set_input_files("#archive", str(archive))
    page.click("#upload-button")
    page.wait_for_url(re.compile(r"#done$"), timeout=60_000)
    seen.append(page.evaluate(probe))
    return seen


def _names(lines: list[str]) -> list[str]:
    return [re.sub(r" \(.*\)$", "", line.rsplit(": ", 1)[0]) for line in lines]


def _seconds(lines: list[str], name: str) -> float:
    line = next(x for x in lines if _names([x])[0] == name)
    return float(re.search(r": (\d+\.\d) s$", line).group(1))


def test_a_stage_entered_again_is_the_one_timed(module_browser: Any, module_server: LiveServer,  # noqa: F811
                                                tmp_path: Path) -> None:
    answers = [
        _answer("running", "study (1/2)", [_stage("unpacking the zip", 0.5), _stage("study", 1.0, "study (1/2)"),
                                            _stage("hand-eye", 2.0)]),
        _answer("done", "done", [_stage("unpacking the zip", 0.5), _stage("study", 1.5, "study (2/2)"),
                                 _stage("hand-eye", 2.0)], progress=1.0),
    ]
    with watched_page(module_browser) as watched:
        seen = _lines_after(watched.page, module_server, tmp_path, answers)
    first, last = seen[0], seen[-1]
    assert _names(first)[2:] == ["unpacking the zip", "study", "hand-eye"], first
    # "study" is the current step's stage: its line is the one that runs on; "hand-eye" keeps the job's 2.0 s
    assert _seconds(first, "hand-eye") == 2.0, first
    assert _seconds(last, "hand-eye") == 2.0 and _seconds(last, "study") == 1.5, last
    assert "study (2/2): 1.5 s" in last, last


def test_a_retry_of_the_job_starts_its_lines_again(module_browser: Any, module_server: LiveServer,  # noqa: F811
                                                   tmp_path: Path) -> None:
    first_run = [_stage("unpacking the zip", 0.6), _stage("detecting the board", 4.0, "detecting the board: 40/40"),
                 _stage("calibrating 3 location(s)", 1.0)]
    second_run = [_stage("unpacking the zip", 0.4), _stage("detecting the board", 0.8, "detecting the board: 3/40")]
    answers = [
        _answer("running", "calibrating 3 location(s)", first_run),
        _answer("running", "detecting the board: 3/40", second_run),  # a new run, same stage names, less time
        _answer("done", "done", [*second_run, _stage("storing", 0.3)], progress=1.0),
    ]
    with watched_page(module_browser) as watched:
        seen = _lines_after(watched.page, module_server, tmp_path, answers)
    last = seen[-1]
    names = _names(last)
    assert "calibrating 3 location(s)" in _names(seen[0]), seen[0]
    assert names.count("detecting the board") == 1 and names[-3:] == ["unpacking the zip", "detecting the board",
                                                                      "storing"], last
    assert _seconds(last, "detecting the board") == 0.8 and _seconds(last, "unpacking the zip") == 0.4, last


def test_the_wait_line_does_not_count_the_jobs_stages(module_browser: Any, module_server: LiveServer,  # noqa: F811
                                                      tmp_path: Path) -> None:
    # the first answer comes 1.5 s after the upload and says the job has spent 30 s in its stages: all of the
    # 1.5 s was the job's, none of it a wait for the job to start
    answers = [_answer("done", "done", [_stage("unpacking the zip", 10.0), _stage("detecting the board", 20.0)],
                       progress=1.0)]
    with watched_page(module_browser) as watched:
        seen = _lines_after(watched.page, module_server, tmp_path, answers, hold_first_ms=1500)
    last = seen[-1]
    assert _names(last)[:2] == ["Upload", "Waiting for the analysis to start"], last
    assert _seconds(last, "Waiting for the analysis to start") == 0.0, last
    assert _seconds(last, "detecting the board") == 20.0, last


def test_the_job_bar_moves_with_the_jobs_progress_and_never_back(
        module_browser: Any, module_server: LiveServer, tmp_path: Path) -> None:  # noqa: F811
    steps = [_stage("unpacking the zip", 0.2), _stage("detecting the board", 1.0, "detecting the board: 5/8")]
    answers = [_answer("running", "detecting the board: 5/8", steps, progress=p) for p in (0.2, 0.5, 0.4, 0.8)]
    answers.append(_answer("done", "done", steps, progress=1.0))
    with watched_page(module_browser) as watched:
        bars = _lines_after(watched.page, module_server, tmp_path, answers,
                            probe="() => document.getElementById('job-progress').value")
    # no stage shares remembered in this new browser context: the bar is the job's own progress, held at its
    # highest (0.4 after 0.5 leaves it at 0.5)
    assert bars == [pytest.approx(x) for x in (0.2, 0.5, 0.5, 0.8, 1.0)], bars


def test_the_estimate_of_the_time_left_is_shown_from_3_percent_and_is_the_elapsed_time_scaled(
        module_browser: Any, module_server: LiveServer, tmp_path: Path) -> None:  # noqa: F811
    steps = [_stage("unpacking the zip", 0.2), _stage("detecting the board", 1.0, "detecting the board: 2/8")]
    answers = [_answer("running", "detecting the board: 2/8", steps, progress=p) for p in (0.02, 0.25)]
    answers.append(_answer("done", "done", steps, progress=1.0))
    with watched_page(module_browser) as watched:
        statuses = _lines_after(watched.page, module_server, tmp_path, answers,
                                probe="() => document.getElementById('job-status').textContent")
    below, running, done = statuses
    assert re.fullmatch(r"2 % · \d+\.\d s", below), below  # under 3 %: too little to scale from
    m = re.fullmatch(r"25 % · (\d+\.\d) s · about (\d+\.\d) s left", running)
    assert m, running
    elapsed, left = float(m.group(1)), float(m.group(2))
    # a quarter done in `elapsed`: three quarters left take three times as long (each figure rounded to 0.1 s)
    assert abs(left - 3 * elapsed) <= 0.2 + 1e-9, running
    assert re.fullmatch(r"100 % · \d+\.\d s", done), done
