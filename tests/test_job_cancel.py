"""Cancelling jobs (`vantage.jobs.cancel`) and running several at once (`VANTAGE_JOBS`), through the real API
and job runner on simulated sessions.

An import is held at the start of its calibrate → measure → study stages (`pipeline.analyse`, after it
reported "calibrating N location(s)") until the test has seen that step through `GET /api/v1/jobs/{id}`
and the cancellation is on the job's row: then it goes on, and its next progress call is the stage boundary
where it stops. Nothing is timed: every wait is for a condition.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from tests.conftest import SCRIPT_HEADERS
from tests.sessions_support import wait_for_job
from vantage.api.app import create_app
from vantage.jobs.active import INTERRUPTED
from vantage.jobs.cancel import BY_USER, CANCELLED_STEP, cancel_reason
from vantage.services import pipeline
from vantage.settings import Settings
from vantage.store.models import Base, Job, JobStatus

pytestmark = [pytest.mark.slow, pytest.mark.postgres]  # real imports (a few seconds each)

WAIT_S = 120.0


def _until(condition: Callable[[], Any], what: str, timeout_s: float = WAIT_S) -> Any:
    """Poll `condition()` until it is truthy (returned), failing after `timeout_s` seconds."""
    deadline = time.monotonic() + timeout_s
    while not (value := condition()):
        assert time.monotonic() < deadline, f"not seen within {timeout_s:g} s: {what}"
        threading.Event().wait(0.02)
    return value


def _post(client: TestClient, zip_path: Path) -> dict:
    r = client.post("/api/v1/sessions/import",
                    files={"archive": (zip_path.name, zip_path.read_bytes(), "application/zip")})
    assert r.status_code == 202, r.text
    return r.json()


def _rows(db_factory) -> dict[str, int]:
    """Rows per table, but the jobs' (a cancelled job stays, saying so)."""
    with db_factory() as db:
        return {t.name: db.scalar(select(func.count()).select_from(t)) for t in Base.metadata.sorted_tables
                if t.name != Job.__tablename__}


def _files(data_dir: Path) -> set[str]:
    """Every file of the data folder, but the database's own."""
    return {str(p.relative_to(data_dir)) for p in data_dir.rglob("*") if p.is_file() and ".sqlite3" not in p.name}


class _Hold:
    """Holds each import at the start of `pipeline.analyse` until `release(job_id)` says it may go on."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, db_factory, release: Callable[[Job], bool]) -> None:
        self.held: list[str] = []
        original = pipeline.analyse

        def held(*args: Any, **kwargs: Any) -> Any:
            job_id = kwargs["progress"]._job_id  # the import's own `Progress`: whose job this is
            self.held.append(job_id)

            def may_go() -> bool:
                with db_factory() as db:
                    job = db.get(Job, job_id)
                    return job is not None and release(job)
            _until(may_go, f"the release of job {job_id}")
            return original(*args, **kwargs)

        monkeypatch.setattr(pipeline, "analyse", held)


def _at_stage(client: TestClient, job_url: str) -> dict:
    """The job once it reports the calibration step (where `_Hold` keeps it)."""
    return _until(lambda: (j := client.get(job_url).json())["step"].startswith("calibrating") and j,
                  f"{job_url} at 'calibrating'")


@pytest.mark.parametrize("delete", ["job", "session"])
def test_a_cancelled_import_stops_at_its_next_stage_and_leaves_nothing(delete, client, db_factory, migrated,
                                                                      simulated, monkeypatch) -> None:
    zip_path = simulated()[1]
    rows, files = _rows(db_factory), _files(migrated.data_dir)
    _Hold(monkeypatch, db_factory, release=lambda job: cancel_reason(job) is not None)
    accepted = _post(client, zip_path)
    job = _at_stage(client, accepted["job_url"])
    assert job["status"] == "running"

    if delete == "job":
        r = client.delete(f"/api/v1/jobs/{accepted['job_id']}")
        assert r.status_code == 202, r.text
        assert r.json()["status"] == "running"  # it stops at its next stage boundary, not in the request
        job = wait_for_job(client, accepted["job_url"])
    else:  # the session's DELETE cancels its running job, waits for it to stop, and the session is gone
        r = client.delete(f"/api/v1/sessions/{accepted['session_id']}")
        assert r.status_code == 204, r.text
        job = client.get(accepted["job_url"]).json()
    assert (job["status"], job["step"], job["error"]) == ("failed", CANCELLED_STEP, BY_USER), job
    assert client.get(f"/api/v1/sessions/{accepted['session_id']}").status_code == 404
    assert _rows(db_factory) == rows
    assert _files(migrated.data_dir) == files
    again = client.delete(f"/api/v1/jobs/{accepted['job_id']}")
    assert again.status_code == 409 and "has already ended (failed)" in again.json()["detail"]


@pytest.fixture
def two_jobs(migrated: Settings) -> Iterator[TestClient]:
    settings = migrated.model_copy(update={"jobs": 2})
    with TestClient(create_app(settings), headers=dict(SCRIPT_HEADERS)) as c:
        yield c


def test_with_vantage_jobs_2_two_sessions_import_at_once(two_jobs, db_factory, simulated, monkeypatch) -> None:
    """Both imports are seen running at the same time (each held at its calibration step until both are),
    then both finish; with VANTAGE_JOBS=1 the second would stay queued behind the held first one."""
    both = threading.Event()
    _Hold(monkeypatch, db_factory, release=lambda job: both.is_set())
    zip_path = simulated()[1]
    first, second = _post(two_jobs, zip_path), _post(two_jobs, zip_path)
    jobs = [_at_stage(two_jobs, a["job_url"]) for a in (first, second)]
    with db_factory() as db:
        running = db.scalars(select(Job).where(Job.status == JobStatus.RUNNING)).all()
        assert sorted(j.id for j in running) == sorted([first["job_id"], second["job_id"]])
        assert {j.session_id for j in running} == {first["session_id"], second["session_id"]}
    assert [j["status"] for j in jobs] == ["running", "running"]
    both.set()
    for a in (first, second):
        assert wait_for_job(two_jobs, a["job_url"])["status"] == "done"


def test_a_job_queued_behind_another_is_cancelled_at_once(client, db_factory, simulated, monkeypatch) -> None:
    """One job at a time (the default): the second import waits for a thread; its DELETE ends it at once,
    without running, and its hidden session and upload are removed."""
    release = threading.Event()
    _Hold(monkeypatch, db_factory, release=lambda job: release.is_set())
    zip_path = simulated()[1]
    first = _post(client, zip_path)
    _at_stage(client, first["job_url"])
    second = _post(client, zip_path)
    assert client.get(second["job_url"]).json()["status"] == "queued"
    r = client.delete(f"/api/v1/jobs/{second['job_id']}")
    assert r.status_code == 202, r.text
    assert (r.json()["status"], r.json()["step"], r.json()["error"]) == ("failed", CANCELLED_STEP, BY_USER)
    assert client.get(f"/api/v1/sessions/{second['session_id']}").status_code == 404
    release.set()
    assert wait_for_job(client, first["job_url"])["status"] == "done"
    assert client.get(f"/api/v1/sessions/{first['session_id']}").status_code == 200


def test_the_server_stopping_stops_a_running_import_at_its_next_stage(migrated, db_factory, simulated,
                                                                      monkeypatch) -> None:
    """The shutdown (SIGTERM: the app's lifespan ends) does not wait for the whole job: the running import
    stops at its next stage boundary, fails as interrupted and leaves nothing behind."""
    client = TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS))
    client.__enter__()  # its start-up writes the store's lock file
    rows, files = _rows(db_factory), _files(migrated.data_dir)
    runner = client.app.state.jobs
    _Hold(monkeypatch, db_factory, release=lambda job: runner._stopping.is_set())
    try:
        accepted = _post(client, simulated()[1])
        _at_stage(client, accepted["job_url"])
    finally:
        client.__exit__(None, None, None)  # runs the shutdown; returns once the job has stopped
    with db_factory() as db:
        job = db.get(Job, accepted["job_id"])
        assert (job.status, job.step, job.error) == (JobStatus.FAILED, CANCELLED_STEP, INTERRUPTED)
    assert _rows(db_factory) == rows
    assert _files(migrated.data_dir) == files


def test_a_job_in_a_long_stage_does_not_hold_the_shutdown(migrated, db_factory, simulated, monkeypatch) -> None:
    """A job that reaches no stage boundary within VANTAGE_JOB_STOP_WAIT_S of the shutdown is given up: the
    shutdown returns, the job ends failed as interrupted and its hidden session and files are removed."""
    client = TestClient(create_app(migrated.model_copy(update={"job_stop_wait_s": 0.5})),
                        headers=dict(SCRIPT_HEADERS))
    client.__enter__()
    runner = client.app.state.jobs
    rows, files = _rows(db_factory), _files(migrated.data_dir)
    stage_ends = threading.Event()  # the long stage: it ends only when the test is over
    _Hold(monkeypatch, db_factory, release=lambda job: stage_ends.is_set())
    accepted: dict[str, Any] = {}
    try:
        try:
            accepted = _post(client, simulated()[1])
            _at_stage(client, accepted["job_url"])
        finally:
            client.__exit__(None, None, None)  # returns with the job still in its stage
        with db_factory() as db:
            job = db.get(Job, accepted["job_id"])
            assert (job.status, job.step, job.error) == (JobStatus.FAILED, "interrupted", INTERRUPTED)
        assert _rows(db_factory) == rows
        assert _files(migrated.data_dir) == files
    finally:
        stage_ends.set()
        # The given-up job's thread goes on (to its next stage boundary): it must end before the test's engines
        # are disposed and its database dropped, else a connection it holds then is returned to a disposed pool
        # and collected open (psycopg's ResourceWarning, in whichever later test the collector runs).
        if accepted:
            runner.wait(accepted["job_id"], timeout=120)
        client.app.state.engine.dispose()  # what the thread's progress reports opened after the shutdown


def test_sigterm_stops_vantage_serve_while_a_job_runs(tmp_path: Path) -> None:
    """A real `vantage serve` with an import in its filter study (20 non-local-means candidates: minutes
    without a stage boundary) exits on SIGTERM within the issue's 60 s, the job ended as interrupted."""
    import os
    import signal
    import socket
    import subprocess
    import sys

    import httpx

    from tests.test_job_work import TWENTY_NLMEANS, _opencv_bursts, _session, _zip
    from tests.test_job_work import views as _views_fixture
    from vantage.store.db import make_engine, make_session_factory

    views = _views_fixture.__wrapped__()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    data = tmp_path / "data"
    env = {**os.environ, "VANTAGE_DATA_DIR": str(data), "VANTAGE_PORT": str(port), "VANTAGE_JOB_MAX_WORK_S": "1e9",
           "VANTAGE_JOB_STOP_WAIT_S": "2", "VANTAGE_GRACEFUL_SHUTDOWN_S": "2", "VANTAGE_WORKERS": "1"}
    env.pop("VANTAGE_DATABASE_URL", None)
    server = subprocess.Popen([str(Path(sys.executable).parent / "vantage"), "serve"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=base, headers=dict(SCRIPT_HEADERS), timeout=30) as http:
            def up() -> bool:
                try:
                    return http.get("/api/v1/health").status_code == 200
                except httpx.TransportError:
                    assert server.poll() is None, "vantage serve exited at start"
                    return False
            _until(up, "vantage serve answering")
            files = _session(views[:8], _opencv_bursts(views, 4, 4), TWENTY_NLMEANS)
            r = http.post("/api/v1/sessions/import", files={"archive": ("s.zip", _zip(files), "application/zip")})
            assert r.status_code == 202, r.text
            accepted = r.json()
            _until(lambda: "study" in http.get(accepted["job_url"]).json()["step"], "the job in its study")
        server.send_signal(signal.SIGTERM)
        # the condition: the process has exited (uvicorn re-raises the SIGTERM it handled once it is done)
        assert server.wait(timeout=60) in (0, -signal.SIGTERM)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    engine = make_engine(f"sqlite:///{data / 'vantage.sqlite3'}")
    try:
        with make_session_factory(engine)() as db:
            job = db.get(Job, accepted["job_id"])
            assert (job.status, job.error) == (JobStatus.FAILED, INTERRUPTED), (job.step, job.error)
    finally:
        engine.dispose()
