"""A real `vantage serve` process: 20 concurrent uploads, reads while jobs run, and SIGKILL mid-import; and, held
in this process, reads served while an import holds its write transaction."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.browser_support import free_port

pytestmark = [pytest.mark.slow, pytest.mark.postgres]


class Server:
    def __init__(self, data_dir: Path, database_url: str | None) -> None:
        self.data_dir, self.database_url = data_dir, database_url
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = {**os.environ, "VANTAGE_DATA_DIR": str(self.data_dir), "VANTAGE_PORT": str(self.port),
               "VANTAGE_HOST": "127.0.0.1"}
        if self.database_url:
            env["VANTAGE_DATABASE_URL"] = self.database_url
        with open(self.data_dir.parent / f"server-{self.port}.log", "ab") as log:
            self.proc = subprocess.Popen([sys.executable, "-m", "vantage.cli.main", "serve"], env=env, stdout=log,
                                         stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/api/v1/health", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None:
                raise RuntimeError(f"vantage serve exited with {self.proc.returncode}")
            time.sleep(0.2)
        raise RuntimeError("vantage serve did not answer /api/v1/health within 60 s")

    def kill(self) -> None:
        """SIGKILL the server and its detection workers (one process group)."""
        assert self.proc is not None
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)


@pytest.fixture
def server(migrated) -> Iterator[Server]:
    s = Server(migrated.data_dir, migrated.database_url)
    s.start()
    yield s
    s.stop()


def _upload(url: str, data: bytes) -> dict:
    r = httpx.post(f"{url}/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")},
                   headers={"X-Requested-With": "vantage"}, timeout=120)
    assert r.status_code == 202, r.text
    return r.json()


def _wait(url: str, job_url: str, timeout_s: float = 600) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = httpx.get(url + job_url, timeout=30).json()
        if job["status"] in ("done", "failed"):
            return job
        time.sleep(0.3)
    raise AssertionError(f"{job_url} did not finish")


def test_twenty_concurrent_uploads_all_land_and_reads_stay_served(server, simulated) -> None:
    _, zip_path = simulated(locations=3, stops=4)
    data = zip_path.read_bytes()
    accepted: list[dict] = []
    errors: list[BaseException] = []

    def one() -> None:
        try:
            accepted.append(_upload(server.url, data))
        except BaseException as exc:  # collected and re-raised in the main thread
            errors.append(exc)

    threads = [threading.Thread(target=one) for _ in range(20)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors
    assert len(accepted) == 20 and len({a["session_id"] for a in accepted}) == 20

    read_latency: list[float] = []
    pending = {a["job_url"] for a in accepted}
    deadline = time.monotonic() + 900
    while pending and time.monotonic() < deadline:  # every read answered while the jobs run
        t0 = time.monotonic()
        assert httpx.get(f"{server.url}/api/v1/sessions", timeout=60).status_code == 200
        assert httpx.get(f"{server.url}/", timeout=60).status_code == 200
        read_latency.append(time.monotonic() - t0)
        for job_url in list(pending):
            job = httpx.get(server.url + job_url, timeout=60).json()
            if job["status"] in ("done", "failed"):
                assert job["status"] == "done", job
                pending.discard(job_url)
        time.sleep(0.2)  # the pace of the reads, not a wait for a condition
    assert not pending
    reports = [httpx.get(f"{server.url}/api/v1/sessions/{a['session_id']}/report", timeout=30).json()
               for a in accepted]
    first = [(loc["label"], loc["delta_y_mean_mm"], loc["overall_error_mm"]) for loc in reports[0]["locations"]]
    for r in reports[1:]:
        assert [(loc["label"], loc["delta_y_mean_mm"], loc["overall_error_mm"]) for loc in r["locations"]] == first
    read_latency.sort()
    # How long a read takes against the jobs is the machine's business (a figure, not a test; the old bound of
    # 10 s was met by 5.7 s at a load of 9.6): that reads do not wait for a job is checked, held, below.
    print(f"\n20 imports; {len(read_latency)} read rounds while jobs ran: median "
          f"{read_latency[len(read_latency) // 2] * 1000:.0f} ms, max {read_latency[-1] * 1000:.0f} ms")


def test_reads_are_served_while_an_import_holds_its_write_transaction(client, db_factory, simulated,
                                                                    monkeypatch) -> None:
    """Reads do not wait for a job: an import is held inside its commit transaction (its rows written, not
    committed: SQLite's write lock, PostgreSQL's row locks) while the sessions list, the home page and the job
    answer; the job is still there, running, after them (a held job, so however fast either side is). That
    the rows are not committed is read from another connection: none of the session's locations is there."""
    from sqlalchemy import func, select

    from tests.sessions_support import wait_for_job
    from vantage.services import import_run
    from vantage.store.models import CameraLocation

    real, inside, release = import_run.persist_plan, threading.Event(), threading.Event()
    written: list[int] = []

    def locations(db, session_id: int) -> int:
        return db.scalar(select(func.count()).select_from(CameraLocation).where(
            CameraLocation.session_id == session_id))

    def held(*args, **kwargs):
        real(*args, **kwargs)
        written.append(locations(args[0], args[2].id))  # in the import's own transaction
        inside.set()
        assert release.wait(300), "the held import was never released"

    monkeypatch.setattr(import_run, "persist_plan", held)
    _, zip_path = simulated(locations=3, stops=4)
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(), "application/zip")})
    assert r.status_code == 202, r.text
    accepted = r.json()
    try:
        assert inside.wait(300), "the import never reached its commit"
        assert written == [3]
        with db_factory() as other:  # another connection: what is committed
            assert locations(other, accepted["session_id"]) == 0, "the held import's locations were committed"
        listed = client.get("/api/v1/sessions")
        assert listed.status_code == 200, listed.text
        assert accepted["session_id"] not in [s["id"] for s in listed.json()]
        assert client.get("/").status_code == 200
        job = client.get(accepted["job_url"]).json()
        assert (job["status"], job["step"]) == ("running", "storing images and results"), job
    finally:
        release.set()
    assert wait_for_job(client, accepted["job_url"])["status"] == "done"
    assert accepted["session_id"] in [s["id"] for s in client.get("/api/v1/sessions").json()]
    with db_factory() as other:
        assert locations(other, accepted["session_id"]) == 3


def test_sigkill_mid_import_leaves_a_consistent_store(server, simulated, migrated) -> None:
    _, small = simulated(locations=3, stops=4)
    committed = _upload(server.url, small.read_bytes())
    assert _wait(server.url, committed["job_url"])["status"] == "done"
    before = httpx.get(f"{server.url}/api/v1/sessions/{committed['session_id']}/report", timeout=30).json()

    _, big = simulated(locations=6, stops=8)
    doomed = _upload(server.url, big.read_bytes())
    deadline = time.monotonic() + 300  # bounds a failure (the job passes 10 % within seconds idle)
    while (job := httpx.get(server.url + doomed["job_url"], timeout=30).json())["progress"] <= 0.1:
        assert job["status"] in ("queued", "running"), job
        assert time.monotonic() < deadline, f"the import never passed 10 %: {job}"
        time.sleep(0.05)
    assert job["status"] == "running", job  # killed mid-job: 48 images take seconds past this point
    server.kill()
    staged = [p for p in (migrated.data_dir / "staging").rglob("*") if p.is_file()]
    assert staged, "the kill should have caught the import with files staged"

    if not migrated.database_url:
        con = sqlite3.connect(migrated.data_dir / "vantage.sqlite3")
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        con.close()
    server.start()
    job = httpx.get(server.url + doomed["job_url"], timeout=30).json()
    assert job["status"] == "failed" and "interrupted" in job["error"]
    assert httpx.get(f"{server.url}/api/v1/sessions/{doomed['session_id']}", timeout=30).status_code == 404
    after = httpx.get(f"{server.url}/api/v1/sessions/{committed['session_id']}/report", timeout=30).json()
    assert after == before
    sessions = httpx.get(f"{server.url}/api/v1/sessions", timeout=30).json()
    assert [s["id"] for s in sessions] == [committed["session_id"]]
    stored = sorted(p.name for p in (migrated.data_dir / "images").rglob("*") if p.is_file())
    referenced = sorted({v["image_sha256"] for loc in after["locations"] for v in loc["views"]})
    assert [Path(n).stem for n in stored] == referenced  # no orphan files
    assert not [p for p in (migrated.data_dir / "staging").rglob("*") if p.is_file()]
