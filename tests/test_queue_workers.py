"""Jobs on the procrastinate task queue (VANTAGE_QUEUE=procrastinate) against a real PostgreSQL.

The end-to-end test runs `vantage serve` and two `vantage worker` processes; the others drive the
queue's pieces (enqueue, cancel, the stalled-job sweep, the data folder check) in this process, on the
same real database and procrastinate. They skip on SQLite: the queue lives in PostgreSQL
(`make test-postgres` runs them).
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, text
from sqlalchemy.orm import Session, sessionmaker

from tests.browser_support import free_port
from tests.conftest import SCRIPT_HEADERS, TEST_DATABASE_URL
from vantage.errors import ConfigurationError
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine, make_session_factory
from vantage.store.models import BurstFrame, CameraLocation, Image, Job, JobStatus, TrackerReading, View
from vantage.store.models import Session as SessionRow

NEEDS_POSTGRES = pytest.mark.skipif(
    TEST_DATABASE_URL is None,
    reason="the task queue (VANTAGE_QUEUE=procrastinate) lives in PostgreSQL; SQLite runs jobs in the server's "
           "process — `make test-postgres` runs this on the PostgreSQL that .ci/postgres starts")
#: A lost worker's job runs again after this many seconds without its heartbeat (short, for the test; the
#: heartbeat is sent every fifth of it: at 6 s, a busy survivor on a loaded machine that missed five 1.2 s
#: beats would be taken for lost too, and its job run a third time). The one wait here that depends on the
#: machine's speed: docs/development.md says why no event or per-worker limit can replace it.
STALL_S = 12


@pytest.fixture
def queued(migrated: Settings) -> Settings:
    """Settings of a migrated PostgreSQL database with jobs on the task queue."""
    return migrated.model_copy(update={"queue": "procrastinate", "workers": 1, "worker_stall_s": STALL_S})


@pytest.fixture
def factory(queued: Settings) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(queued.resolved_database_url)
    yield make_session_factory(engine)
    engine.dispose()


def _env(settings: Settings, **extra: str) -> dict[str, str]:
    return {**os.environ, "VANTAGE_DATA_DIR": str(settings.data_dir),
            "VANTAGE_DATABASE_URL": settings.resolved_database_url, "VANTAGE_QUEUE": "procrastinate",
            "VANTAGE_WORKERS": "1", "VANTAGE_WORKER_STALL_S": str(STALL_S), **extra}


class Proc:
    """A `vantage …` subprocess in a process group of its own, its output in a log file."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.log = log
        with open(log, "ab") as out:
            self.proc = subprocess.Popen([sys.executable, "-m", "vantage.cli.main", *args], env=env, stdout=out,
                                         stderr=subprocess.STDOUT, start_new_session=True)

    @property
    def name(self) -> str:
        return f"{socket.gethostname()}:{self.proc.pid}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill9(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)

    def stop(self) -> None:
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=30)

    def tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


def _until(what: str, condition, timeout_s: float, procs: list[Proc]):
    """Poll `condition()` until it returns something truthy (returned) or `timeout_s` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    logs = "\n".join(f"--- {p.log.name}\n{p.tail()}" for p in procs)
    raise AssertionError(f"{what}: not after {timeout_s} s\n{logs}")


def _job(url: str, job_url: str) -> dict:
    return httpx.get(url + job_url, timeout=30).json()


def _upload(url: str, zip_path: Path) -> dict:
    r = httpx.post(f"{url}/api/v1/sessions/import", timeout=120, headers=dict(SCRIPT_HEADERS),
                   files={"archive": (zip_path.name, zip_path.read_bytes(), "application/zip")})
    assert r.status_code == 202, r.text
    return r.json()


def _store_matches_rows(factory: sessionmaker[Session], data_dir: Path) -> None:
    """Every file under images/ is named by exactly one Image row and every row's file is there."""
    with factory() as db:
        paths = db.scalars(select(Image.path)).all()
    files = sorted(p.relative_to(data_dir / "images").as_posix() for p in (data_dir / "images").rglob("*")
                   if p.is_file())
    assert len(paths) == len(set(paths))
    assert sorted(Path(p).as_posix().removeprefix("images/") for p in paths) == files


@NEEDS_POSTGRES
@pytest.mark.slow
@pytest.mark.postgres
def test_two_workers_share_six_imports_and_a_killed_workers_job_ends_done_on_the_other(
        queued: Settings, factory: sessionmaker[Session], simulated, tmp_path: Path) -> None:
    _, small = simulated()  # 3 locations × 6 stops
    _, long = simulated(locations=1, stops=4, burst=16)  # an averaging study: a job long enough to kill mid-way
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    server = Proc(["serve", "--port", str(port)], _env(queued), tmp_path / "server.log")
    procs = [server]
    try:
        def healthy() -> bool:
            assert server.alive(), server.tail()
            try:
                return httpx.get(f"{url}/api/v1/health", timeout=2).status_code == 200
            except httpx.HTTPError:
                return False

        _until("the server answers", healthy, 90, procs)
        workers = [Proc(["worker"], _env(queued), tmp_path / f"worker{k}.log") for k in (1, 2)]
        procs += workers
        with factory() as db:
            _until("both workers registered with the queue", lambda: db.execute(
                text("SELECT count(*) FROM procrastinate_workers")).scalar() == 2, 90, procs)

        accepted = [_upload(url, small) for _ in range(6)]
        jobs = [_until(f"job {a['job_id']} ends", lambda a=a: (j := _job(url, a["job_url"]))["status"] in (
            "done", "failed") and j, 300, procs) for a in accepted]
        assert [j["status"] for j in jobs] == ["done"] * 6, jobs
        assert {j["worker"] for j in jobs} == {w.name for w in workers}
        for a in accepted:
            report = httpx.get(f"{url}/api/v1/sessions/{a['session_id']}/report", timeout=30).json()
            assert [loc["label"] for loc in report["locations"]] == ["LOC1", "LOC2", "LOC3"]
            assert all(loc["n_views"] == 6 and loc["rms_px"] is not None for loc in report["locations"])
        # A re-solve after an exclusion goes to a worker process too.
        put = httpx.put(f"{url}/api/v1/sessions/{accepted[0]['session_id']}/locations/LOC2/excluded", timeout=30,
                        headers=dict(SCRIPT_HEADERS), json={"stops": ["03"]})
        assert put.status_code == 202, put.text
        resolved = _until("the re-solve ends", lambda: (j := _job(url, put.json()["job_url"]))["status"] in (
            "done", "failed") and j, 120, procs)
        assert resolved["status"] == "done" and resolved["worker"] in {w.name for w in workers}, resolved
        report = httpx.get(f"{url}/api/v1/sessions/{accepted[0]['session_id']}/report", timeout=30).json()
        assert [v["stop"] for v in report["locations"][1]["views"] if v["excluded"]] == ["03"]

        # kill -9 of the worker running a job: after STALL_S without its heartbeat the other runs it from the start
        victim_upload = _upload(url, long)
        running = _until("the long job runs", lambda: (j := _job(url, victim_upload["job_url"]))["status"] == "running"
                         and j["worker"] and j, 120, procs)
        victim = next(w for w in workers if w.name == running["worker"])
        survivor = next(w for w in workers if w is not victim)
        victim.kill9()
        assert _job(url, victim_upload["job_url"])["status"] == "running"  # killed mid-job, not after it
        seen: list[tuple[float, str]] = []

        def rerun_done():
            j = _job(url, victim_upload["job_url"])
            if j["worker"] == survivor.name and j["status"] == "running":
                seen.append((j["progress"], j["step"]))
            return j["status"] in ("done", "failed") and j

        final = _until("the killed worker's job ends", rerun_done, 240, procs)
        assert final["status"] == "done" and final["worker"] == survivor.name, final
        assert any(0 < p < 1 for p, _ in seen), seen  # the survivor's progress reached the server's API
        with factory() as db:
            job = db.get(Job, victim_upload["job_id"])
            assert job is not None and job.params["attempt"] == 2 and job.params["lost"] == [victim.name]
            sid = victim_upload["session_id"]
            assert db.scalar(select(func.count()).select_from(SessionRow)) == 7
            locations = db.scalars(select(CameraLocation).where(CameraLocation.session_id == sid)).all()
            assert [loc.label for loc in locations] == ["LOC1"]
            assert db.scalar(select(func.count()).select_from(View).where(View.location_id == locations[0].id)) == 4
            assert db.scalar(select(func.count()).select_from(BurstFrame).where(
                BurstFrame.location_id == locations[0].id)) == 4 * 16
            assert db.scalar(select(func.count()).select_from(TrackerReading).where(
                TrackerReading.session_id == sid)) == 4
        _store_matches_rows(factory, queued.data_dir)
        assert not list((queued.data_dir / "staging").glob(f"{victim_upload['job_id']}*"))  # every run's unpacking

        # SIGTERM while a job runs: the worker finishes it (heartbeating meanwhile, so nobody takes it for lost)
        last = _upload(url, long)
        _until("the last job runs", lambda: _job(url, last["job_url"])["status"] == "running", 120, procs)
        os.kill(survivor.proc.pid, signal.SIGTERM)
        final = _until("the last job ends", lambda: (j := _job(url, last["job_url"]))["status"] in (
            "done", "failed") and j, 240, procs)
        assert final["status"] == "done" and final["worker"] == survivor.name, final
        survivor.proc.wait(timeout=60)
        with factory() as db:
            job = db.get(Job, last["job_id"])
            assert job is not None and job.params["attempt"] == 1 and job.params["lost"] == []
    finally:
        for p in reversed(procs):
            p.stop()


@NEEDS_POSTGRES
def test_a_job_whose_worker_is_lost_on_every_run_fails_saying_so(queued: Settings, factory, simulated) -> None:
    """The sweep requeues a lost worker's task, then fails the job on its last run — real procrastinate
    tables; the lost workers are registered workers whose heartbeat is made old."""
    from vantage.jobs.contrib import procrastinate as queue
    from vantage.services import importer

    settings = queued.model_copy(update={"job_attempts": 2})
    _, zip_path = simulated(locations=3, stops=4)
    upload = importer.new_upload_path(settings)
    upload.write_bytes(zip_path.read_bytes())
    ticket = importer.Imports(factory, settings, queue.ProcrastinateQueue()).start(upload)
    app = queue.make_app(settings)
    runtime = queue.WorkerRuntime(settings, factory, "ghost:1")

    async def take_and_lose(run: int) -> dict[str, list[int]]:
        """A worker takes the task, starts the job, and goes silent; then a sweep runs."""
        worker_id = await app.job_manager.register_worker()
        task = await app.job_manager.fetch_job(queues=[queue.QUEUE_NAME], worker_id=worker_id)
        assert task is not None and task.attempts == run - 1
        assert await asyncio.to_thread(runtime._begin, ticket.job_id, run) is not None
        await app.connector.execute_query_async(
            "UPDATE procrastinate_workers SET last_heartbeat = now() - interval '1 hour' WHERE id = %(id)s",
            id=worker_id)
        return await queue.sweep_stalled(app, runtime)

    async def scenario() -> list[dict[str, list[int]]]:
        async with app.open_async():
            return [await take_and_lose(1), await take_and_lose(2)]

    first, second = asyncio.run(scenario())
    assert first["retried"] and not first["failed"]
    assert second["failed"] == first["retried"] and not second["retried"]
    with factory() as db:
        job = db.get(Job, ticket.job_id)
        assert job is not None and job.status == JobStatus.FAILED
        assert "lost on each of its 2 run(s)" in job.error and "VANTAGE_JOB_ATTEMPTS=2" in job.error
        assert db.get(SessionRow, ticket.session_id) is None  # the hidden session went with it
        status = db.execute(text("SELECT status FROM procrastinate_jobs WHERE id = :i"),
                            {"i": job.params["queue_task_id"]}).scalar()
        assert status == "failed"
    assert not upload.exists()


def _in_test_worker(settings: Settings, factory: sessionmaker[Session],
                    name: str) -> tuple[Any, Callable[[], None]]:
    """A worker named `name` run inside the test: (its runtime, drain), each call of drain runs every task
    queued by then, then returns."""
    from vantage.jobs.contrib import procrastinate as queue

    runtime = queue.WorkerRuntime(settings, factory, name)
    app = queue.make_app(settings)

    def drain() -> None:
        async def run() -> None:
            async with app.open_async():
                await app.run_worker_async(queues=[queue.QUEUE_NAME], wait=False, install_signal_handlers=False,
                                           additional_context={"vantage": runtime})
        asyncio.run(run())
    return runtime, drain


def _zip(files: dict[str, bytes]) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


@NEEDS_POSTGRES
def test_an_import_and_an_extension_run_on_a_procrastinate_worker(queued: Settings, factory, simulated) -> None:
    """The server queues, runs nothing; procrastinate's own worker loop (here in this process, until the
    queue is empty) runs the import, then the extension that adds a location and tracker readings."""
    import json

    from vantage.api.app import create_app

    folder, _ = simulated(locations=3, stops=4)
    files = {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
    manifest = json.loads(files["session.json"])
    first = {k: v for k, v in files.items() if k.startswith(("LOC1/", "LOC2/"))}
    first["session.json"] = json.dumps({**manifest, "locations": manifest["locations"][:2]}).encode()
    ext = {k: v for k, v in files.items() if k.startswith("LOC3/")}
    ext["session.json"] = json.dumps({"format": "vantage-session/1", "locations": manifest["locations"][2:]}).encode()
    ext["tracker.csv"] = files["tracker.csv"]
    _, drain = _in_test_worker(queued, factory, "in-test:1")

    with TestClient(create_app(queued), headers=dict(SCRIPT_HEADERS)) as client:
        r = client.post("/api/v1/sessions/import", files={"archive": ("a.zip", _zip(first), "application/zip")})
        assert r.status_code == 202, r.text
        session_id, job_url = r.json()["session_id"], r.json()["job_url"]
        assert client.get(job_url).json()["status"] == "queued"
        drain()
        job = client.get(job_url).json()
        assert job["status"] == "done" and job["worker"] == "in-test:1", job
        before = client.get(f"/api/v1/sessions/{session_id}/report").json()
        assert [loc["label"] for loc in before["locations"]] == ["LOC1", "LOC2"]
        assert all(loc["overall_error_mm"] is None for loc in before["locations"])

        r = client.post(f"/api/v1/sessions/{session_id}/extend", files={"archive": ("b.zip", _zip(ext))})
        assert r.status_code == 202, r.text
        drain()
        job = client.get(r.json()["job_url"]).json()
        assert job["status"] == "done" and job["kind"] == "extend" and job["worker"] == "in-test:1", job
        after = client.get(f"/api/v1/sessions/{session_id}/report").json()
        assert [loc["label"] for loc in after["locations"]] == ["LOC1", "LOC2", "LOC3"]
        assert all(loc["overall_error_mm"] is not None for loc in after["locations"])
    assert not list((queued.data_dir / "staging").iterdir())  # uploads and unpacked runs all gone


@NEEDS_POSTGRES
def test_a_resolve_after_an_exclusion_runs_on_a_worker_and_a_failed_one_changes_nothing(
        queued: Settings, factory, simulated) -> None:
    """PUT …/excluded queues a task (the server runs none); while it waits, another PUT is 409; a worker runs
    it and commits; a re-solve that fails on the worker (a burst frame lost from the data folder) leaves
    the stored results as they were, and a session whose re-solve is still queued can be deleted."""
    from vantage.api.app import create_app

    _, zip_path = simulated(locations=2, stops=5, burst=4)
    runtime, drain = _in_test_worker(queued, factory, "in-test:2")

    with TestClient(create_app(queued), headers=dict(SCRIPT_HEADERS)) as client:
        r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(),
                                                                      "application/zip")})
        assert r.status_code == 202, r.text
        session_id = r.json()["session_id"]
        drain()
        assert client.get(r.json()["job_url"]).json()["status"] == "done"
        before_loc2 = client.get(f"/api/v1/sessions/{session_id}/report").json()["locations"]
        url = f"/api/v1/sessions/{session_id}/locations/LOC2/excluded"

        put = client.put(url, json={"stops": ["03"]})
        assert put.status_code == 202, put.text
        job_url = put.json()["job_url"]
        assert client.get(job_url).json()["status"] == "queued"
        with factory() as db:
            job = db.get(Job, put.json()["job_id"])
            assert job is not None and job.kind == "resolve" and "upload" not in job.params
            assert db.execute(text("SELECT status FROM procrastinate_jobs WHERE id = :i"),
                              {"i": job.params["queue_task_id"]}).scalar() == "todo"
        busy = client.put(url, json={"stops": []})
        assert busy.status_code == 409 and f"queued job {put.json()['job_id']}" in busy.json()["detail"]
        drain()
        job = client.get(job_url).json()
        assert job["status"] == "done" and job["worker"] == "in-test:2", job
        after = client.get(f"/api/v1/sessions/{session_id}/report").json()
        loc2 = next(loc for loc in after["locations"] if loc["label"] == "LOC2")
        assert [v["stop"] for v in loc2["views"] if v["excluded"]] == ["03"]
        assert loc2["n_views"] == next(loc for loc in before_loc2 if loc["label"] == "LOC2")["n_views"] - 1

        with factory() as db:
            path = db.scalars(select(Image.path).join(BurstFrame, BurstFrame.image_id == Image.id)).first()
        assert path is not None
        (queued.data_dir / path).unlink()
        # the study must be redone (nothing known of the intrinsics it used), so the lost frame is read (a
        # re-solve within the σ of the stored study's intrinsics reads no frame: tests/test_resolve_job.py)
        with factory() as db, db.begin():
            for row in db.scalars(select(CameraLocation).where(CameraLocation.session_id == session_id)):
                row.uncertainty = {k: v for k, v in row.uncertainty.items() if k != "study_intrinsics"}
        after = client.get(f"/api/v1/sessions/{session_id}/report").json()
        put = client.put(url, json={"stops": []})
        assert put.status_code == 202, put.text
        drain()
        job = client.get(put.json()["job_url"]).json()
        assert job["status"] == "failed" and job["worker"] == "in-test:2", job
        assert "cannot read file" in job["error"], job
        assert job["step"].startswith("failed while frame-processing study at LOC"), job
        assert client.get(f"/api/v1/sessions/{session_id}/report").json() == after

        lost = client.put(url, json={"stops": []}).json()  # its worker lost on every run: failed, nothing to discard
        runtime.give_up(lost["job_id"], queued.job_attempts)
        job = client.get(lost["job_url"]).json()
        assert job["status"] == "failed" and f"lost on each of its {queued.job_attempts} run(s)" in job["error"], job
        assert client.get(f"/api/v1/sessions/{session_id}/report").json() == after
        queued_again = client.put(url, json={"stops": []}).json()
        assert client.delete(f"/api/v1/sessions/{session_id}").status_code == 204
        job = client.get(queued_again["job_url"]).json()
        assert job["status"] == "failed" and job["error"].startswith("cancelled: session"), job


@NEEDS_POSTGRES
def test_a_commit_waits_for_another_workers_commit_of_the_same_images(queued: Settings, factory, simulated) -> None:
    """Another worker is committing an import of the same images (its image rows inserted, not committed):
    this worker's commit waits for it, then reuses those rows. (Without the wait its INSERT of the same
    sha256 failed the job with a unique violation once the other committed.)"""
    import threading

    from vantage.jobs.contrib import procrastinate as queue
    from vantage.services import importer
    from vantage.store.files import ImageStore

    folder, zip_path = simulated(locations=3, stops=4)
    upload = importer.new_upload_path(queued)
    upload.write_bytes(zip_path.read_bytes())
    ticket = importer.Imports(factory, queued, queue.ProcrastinateQueue()).start(upload)
    store = ImageStore(queued.data_dir)
    files = sorted(folder.glob("LOC*/*.png"))
    runtime = queue.WorkerRuntime(queued, factory, "worker-b:2")
    worker = threading.Thread(target=runtime.execute, args=(ticket.job_id, 1))
    with factory() as other, other.begin():  # the other worker's commit, in flight
        other.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": queue._COMMIT_LOCK})
        for path in files:
            info = store.put(path)
            other.add(Image(sha256=info.sha256, size_bytes=info.size_bytes, path=info.rel_path,
                            media_type=info.media_type, width=1280, height=960))
        other.flush()
        worker.start()
        with factory() as probe:
            _until("this worker's commit waits for a lock", lambda: probe.execute(text(
                "SELECT count(*) FROM pg_locks l JOIN pg_stat_activity a ON a.pid = l.pid "
                "WHERE a.datname = current_database() AND NOT l.granted")).scalar() > 0, 300, [])
    worker.join(timeout=300)
    with factory() as db:
        job = db.get(Job, ticket.job_id)
        assert job is not None and job.status == JobStatus.DONE, job.error
        assert db.scalar(select(func.count()).select_from(Image)) == len(files)
        views = db.scalars(select(View).join(CameraLocation).where(CameraLocation.session_id == ticket.session_id)
                           ).all()
        assert len(views) == 12 and {v.image_id for v in views} == set(db.scalars(select(Image.id)).all())


@NEEDS_POSTGRES
def test_deleting_a_session_whose_job_is_queued_removes_the_task_and_a_taken_one_is_409(
        queued: Settings, factory, simulated) -> None:
    from vantage.api.app import create_app
    from vantage.jobs.contrib import procrastinate as queue

    _, zip_path = simulated(locations=3, stops=4)
    with TestClient(create_app(queued), headers=dict(SCRIPT_HEADERS)) as client:
        def upload() -> dict:
            r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(),
                                                                          "application/zip")})
            assert r.status_code == 202, r.text
            return r.json()

        first, second = upload(), upload()
        with factory() as db:
            tasks = db.execute(text("SELECT id, status FROM procrastinate_jobs ORDER BY id")).all()
            job1 = db.get(Job, first["job_id"])
            assert job1 is not None and job1.status == JobStatus.QUEUED and job1.worker is None
        assert [s for _, s in tasks] == ["todo", "todo"]
        # No worker runs: the server itself runs none of them.
        assert client.get(first["job_url"]).json()["status"] == "queued"

        assert client.delete(f"/api/v1/sessions/{first['session_id']}").status_code == 204
        job = client.get(first["job_url"]).json()
        assert job["status"] == "failed" and job["error"].startswith("cancelled: session")
        with factory() as db:
            assert db.execute(text("SELECT count(*) FROM procrastinate_jobs WHERE id = :i"),
                              {"i": tasks[0][0]}).scalar() == 0
            assert db.get(SessionRow, first["session_id"]) is None
        assert len(list((queued.data_dir / "staging").glob("upload-*.zip"))) == 1  # the second one's

        app = queue.make_app(queued)

        async def take() -> None:  # a worker fetches the second task (and has not started the job yet)
            async with app.open_async():
                worker_id = await app.job_manager.register_worker()
                assert await app.job_manager.fetch_job(queues=[queue.QUEUE_NAME], worker_id=worker_id) is not None

        asyncio.run(take())
        r = client.delete(f"/api/v1/sessions/{second['session_id']}")
        assert r.status_code == 409 and "queued job" in r.json()["detail"]
        assert client.get(f"/api/v1/sessions/{second['session_id']}").status_code == 404  # still importing, hidden


@NEEDS_POSTGRES
def test_a_worker_refuses_a_data_folder_that_is_not_the_servers(queued: Settings, factory, tmp_path: Path) -> None:
    from vantage.jobs.contrib import procrastinate as queue

    with pytest.raises(ConfigurationError, match="no server has named a data folder"):
        queue.check_worker_store(queued, factory)
    store_id = queue.claim_store(factory, queued.data_dir)
    assert (queued.data_dir / "store-id").read_text().strip() == store_id
    assert queue.check_worker_store(queued, factory) == store_id
    assert queue.claim_store(factory, queued.data_dir) == store_id  # a second server start: the same

    elsewhere = tmp_path / "local-disk"
    with pytest.raises(ConfigurationError, match="does not exist"):
        queue.check_worker_store(queued.model_copy(update={"data_dir": elsewhere}), factory)
    elsewhere.mkdir()
    with pytest.raises(ConfigurationError, match="has no store-id"):
        queue.check_worker_store(queued.model_copy(update={"data_dir": elsewhere}), factory)
    (elsewhere / "store-id").write_text("0" * 32)
    with pytest.raises(ConfigurationError, match=f"its store-id is {'0' * 32}, the server's is {store_id}"):
        queue.check_worker_store(queued.model_copy(update={"data_dir": elsewhere}), factory)
    with pytest.raises(ConfigurationError, match="belongs to another database"):
        queue.claim_store(factory, elsewhere)

    # The same refusal from the command, before it takes any job.
    proc = subprocess.run([sys.executable, "-m", "vantage.cli.main", "worker"], capture_output=True, text=True,
                          timeout=120, env={**_env(queued), "VANTAGE_DATA_DIR": str(elsewhere)})
    assert proc.returncode == 1 and "is not the data folder of this database's server" in proc.stderr


def test_the_queue_needs_postgresql(tmp_path: Path) -> None:
    from vantage.api.app import create_app

    sqlite = Settings(data_dir=tmp_path / "data", queue="procrastinate")
    with pytest.raises(ConfigurationError, match="needs PostgreSQL"):
        create_app(sqlite)
    proc = subprocess.run([sys.executable, "-m", "vantage.cli.main", "worker"], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "VANTAGE_DATA_DIR": str(tmp_path / "data"),
                                            "VANTAGE_QUEUE": "procrastinate"})
    assert proc.returncode == 1 and "needs PostgreSQL" in proc.stderr


def test_in_process_jobs_name_their_worker(imported_session) -> None:
    job = imported_session.job  # the shared import's job, run through the API by this process
    assert job["status"] == "done" and job["worker"] == f"{socket.gethostname()}:{os.getpid()}"


def test_migrations_apply_the_queue_schema_on_postgresql_only(migrated: Settings) -> None:
    url = migrated.resolved_database_url
    engine = make_engine(url)

    def scalar(sql: str):
        with engine.connect() as conn:  # closed before a migration needs its locks
            return conn.execute(text(sql)).scalar()

    try:
        if engine.dialect.name != "postgresql":
            assert scalar("SELECT count(*) FROM sqlite_master WHERE name LIKE 'procrastinate%'") == 0
            return
        assert scalar("SELECT to_regclass('procrastinate_jobs')") is not None
        migrate.downgrade(url, "c16a0e7f3b21")  # the step before the queue's schema
        assert scalar("SELECT count(*) FROM pg_proc WHERE proname LIKE 'procrastinate%'") == 0
        assert scalar("SELECT count(*) FROM pg_type WHERE typname LIKE 'procrastinate%'") == 0
        assert scalar("SELECT to_regclass('procrastinate_jobs')") is None
        migrate.upgrade(url)
        assert scalar("SELECT to_regclass('procrastinate_jobs')") is not None
    finally:
        engine.dispose()


@NEEDS_POSTGRES
def test_delete_of_a_running_queued_job_cancels_it_at_a_stage_boundary_leaving_nothing(
        queued: Settings, factory, simulated, monkeypatch: pytest.MonkeyPatch) -> None:
    """DELETE /api/v1/jobs/{id} of a job a procrastinate worker runs: 202 at once (it is running), the mark on
    its row; the worker's next progress call (the stage boundary) stops it: failed, step `cancelled`, the
    task not retried, and no session, location, view or image row, stored image or staged file is left."""
    import threading

    from vantage.api.app import create_app
    from vantage.jobs.cancel import BY_USER, CANCELLED_STEP, cancel_reason
    from vantage.services import pipeline

    _, zip_path = simulated(locations=2, stops=5, burst=4)
    _, drain = _in_test_worker(queued, factory, "in-test:3")
    original, held = pipeline.analyse, threading.Event()

    def hold(*args: Any, **kwargs: Any) -> Any:  # the job waits at the start of its stages until it is cancelled
        job_id = kwargs["progress"]._job_id
        held.set()

        def marked() -> bool:
            with factory() as db:
                job = db.get(Job, job_id)
                return job is not None and cancel_reason(job) is not None
        _until("the cancellation on the job's row", marked, 120, [])
        return original(*args, **kwargs)

    monkeypatch.setattr(pipeline, "analyse", hold)
    with TestClient(create_app(queued), headers=dict(SCRIPT_HEADERS)) as client:
        r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(),
                                                                      "application/zip")})
        assert r.status_code == 202, r.text
        accepted = r.json()
        worker = threading.Thread(target=drain)
        worker.start()
        try:
            _until("the job held at its stages", held.is_set, 120, [])
            job = client.get(accepted["job_url"]).json()
            assert job["status"] == "running" and job["worker"] == "in-test:3", job
            d = client.delete(f"/api/v1/jobs/{accepted['job_id']}")
            assert d.status_code == 202, d.text
            assert d.json()["status"] == "running"  # it stops at its next stage boundary, on the worker
        finally:
            worker.join(180)
        assert not worker.is_alive()
        job = client.get(accepted["job_url"]).json()
        assert (job["status"], job["step"], job["error"]) == ("failed", CANCELLED_STEP, BY_USER), job
        assert client.get(f"/api/v1/sessions/{accepted['session_id']}").status_code == 404
    with factory() as db:
        for model in (SessionRow, CameraLocation, View, Image, BurstFrame, TrackerReading):
            assert db.scalar(select(func.count()).select_from(model)) == 0, model.__name__
        task = db.get(Job, accepted["job_id"]).params["queue_task_id"]
        assert db.execute(text("SELECT status FROM procrastinate_jobs WHERE id = :i"), {"i": task}).scalar() \
            not in ("todo", "doing")  # ended, not to be run again
    assert not [p for p in (queued.data_dir / "images").rglob("*") if p.is_file()]
    assert not list((queued.data_dir / "staging").iterdir())
