"""Garbage collection of stored images (`vantage.services.cleanup`): real database, real files.

Two sessions share the images of LOC1 (rendered from the same poses, so the same bytes, stored once);
LOC2 belongs to session A only and LOC3 to session B only.
"""

from __future__ import annotations

import fcntl
import json
import os
import threading
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from tests.factories import DIST, STOPS, K, make_synthetic_session
from vantage.api.app import create_app
from vantage.cli.main import cli
from vantage.errors import ConflictError
from vantage.jobs.runner import JobRunner
from vantage.services import cleanup, importer
from vantage.services import sessions as svc
from vantage.services.cleanup import collect_garbage, collect_quietly
from vantage.settings import get_settings
from vantage.store.files import ImageStore, store_lock
from vantage.store.models import BurstFrame, CameraLocation, Image, Job, JobStatus
from vantage_viewer.undistort import UndistortCache


def _two_sessions(db_factory, data_dir: Path):
    a = make_synthetic_session(db_factory, data_dir, locations=("LOC1", "LOC2"), name="A")
    b = make_synthetic_session(db_factory, data_dir, locations=("LOC1", "LOC3"), name="B")
    return a, b


def _store_state(data_dir: Path) -> dict[str, int]:
    """Every file under the data dir's images and cache folders → its size (what a collection may change)."""
    return {p.relative_to(data_dir).as_posix(): p.stat().st_size
            for folder in ("images", "cache") for p in sorted((data_dir / folder).rglob("*")) if p.is_file()}


def _n_images(db_factory) -> int:
    with db_factory() as db:
        return int(db.scalar(select(func.count()).select_from(Image)))


def _cache_images(data_dir: Path, paths: list[Path]) -> None:
    """Undistorted copies of `paths` in the viewer's cache, as building a session's recording leaves them."""
    cache = UndistortCache(data_dir / "cache")
    for p in paths:
        cache.get(p.read_bytes(), K, DIST)
    assert cache.misses == len(paths)


@pytest.fixture
def cli_env(migrated, monkeypatch):
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    if migrated.database_url:
        monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.database_url)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_deleting_one_of_two_sessions_keeps_the_shared_images_and_removes_its_own(client, db_factory,
                                                                                  migrated) -> None:
    a, b = _two_sessions(db_factory, migrated.data_dir)
    data_dir = migrated.data_dir
    shared = [b.image_paths[("LOC1", s)] for s in STOPS["LOC1"]]
    own_b = [b.image_paths[("LOC3", s)] for s in STOPS["LOC3"]]
    own_a = [a.image_paths[("LOC2", s)] for s in STOPS["LOC2"]]
    assert shared == [a.image_paths[("LOC1", s)] for s in STOPS["LOC1"]]  # one file for both sessions
    assert _n_images(db_factory) == len(shared) + len(own_a) + len(own_b)
    _cache_images(data_dir, shared + own_b)
    legacy = data_dir / "cache" / "undistorted" / "ab" / ("ab" + "0" * 62 + ".jpg")  # the flat layout before
    legacy.parent.mkdir(parents=True)
    legacy.write_bytes(b"\xff\xd8\xff old copy")
    before = _store_state(data_dir)

    response = client.delete(client.app.url_path_for("delete_session", session_id=b.session_id))
    assert response.status_code == 204  # the collection ran after the response (TestClient waits for it)

    after = _store_state(data_dir)
    gone = {k for k in before if k not in after}
    assert {data_dir / k for k in gone if k.startswith("images/")} == set(own_b)
    sha = {p: p.name.split(".")[0] for p in shared + own_b + own_a}
    assert {k.split("/")[2] for k in gone if k.startswith("cache/")} == {sha[p] for p in own_b} | {"ab"}
    assert all(p.exists() for p in shared + own_a)
    assert sorted(k.split("/")[2] for k in after if k.startswith("cache/")) == sorted(sha[p] for p in shared)
    with db_factory() as db:
        assert set(db.scalars(select(Image.sha256)).all()) == {sha[p] for p in shared + own_a}
    assert client.get(f"/api/v1/sessions/{a.session_id}/report").status_code == 200
    # The collection took everything there was to take: a second one finds nothing.
    assert collect_garbage(db_factory, data_dir).as_dict() == {
        "dry_run": False, "rows": 0, "files": 0, "bytes": 0, "cache_files": 0, "cache_bytes": 0,
        "board_rows": 0, "camera_rows": 0}  # the delete took the session's board and camera rows


def test_a_dry_run_removes_nothing_and_reports_what_the_collection_then_removes(db_factory, migrated,
                                                                               cli_env) -> None:
    data_dir = migrated.data_dir
    _, b = _two_sessions(db_factory, data_dir)
    own_b = [b.image_paths[("LOC3", s)] for s in STOPS["LOC3"]]
    _cache_images(data_dir, own_b)
    crash_leftover = data_dir / "images" / "00" / "00" / ".incoming-dead"  # a put interrupted by a crash
    crash_leftover.parent.mkdir(parents=True)
    crash_leftover.write_bytes(b"x" * 1000)
    with db_factory() as db, db.begin():
        svc.delete_session(db, b.session_id)  # the service alone: no collection
    before, n_rows = _store_state(data_dir), _n_images(db_factory)

    dry = CliRunner().invoke(cli, ["db", "gc", "--dry-run", "--json"])
    assert dry.exit_code == 0, dry.output
    assert _store_state(data_dir) == before and _n_images(db_factory) == n_rows  # nothing removed
    image_bytes = sum(p.stat().st_size for p in own_b) + 1000
    cache_bytes = sum(size for k, size in before.items() if k.startswith("cache/"))
    expected = {"rows": len(own_b), "files": len(own_b) + 1, "bytes": image_bytes,
                "cache_files": len(own_b), "cache_bytes": cache_bytes, "board_rows": 0, "camera_rows": 0}
    assert json.loads(dry.output) == {"dry_run": True, **expected}

    real = CliRunner().invoke(cli, ["db", "gc", "--json"])
    assert real.exit_code == 0, real.output
    assert json.loads(real.output) == {"dry_run": False, **expected}
    assert _n_images(db_factory) == n_rows - len(own_b)
    assert set(before) - set(_store_state(data_dir)) == {k for k in before if k.startswith("cache/")} | {
        p.relative_to(data_dir).as_posix() for p in [*own_b, crash_leftover]}
    table = CliRunner().invoke(cli, ["db", "gc"])
    assert table.exit_code == 0 and "removed: 0 image row(s), 0 image file(s) (0.0 MiB)" in table.output


def test_collection_is_refused_while_a_job_is_queued(client, db_factory, migrated, cli_env) -> None:
    data_dir = migrated.data_dir
    a, b = _two_sessions(db_factory, data_dir)
    with db_factory() as db, db.begin():
        job = Job(kind="import", session_id=a.session_id, status=JobStatus.QUEUED, params={"owner_pid": 1})
        db.add(job)
        db.flush()
        job_id = job.id
    # Deleting B succeeds; its images stay, since a queued import may be about to reuse them.
    before = _store_state(data_dir)
    assert client.delete(f"/api/v1/sessions/{b.session_id}").status_code == 204
    assert _store_state(data_dir) == before
    n_rows = _n_images(db_factory)
    with pytest.raises(ConflictError, match=f"session {a.session_id} has a queued job {job_id} \\(import, pid "):
        collect_garbage(db_factory, data_dir, dry_run=True)
    assert collect_quietly(db_factory, data_dir) is None
    result = CliRunner().invoke(cli, ["db", "gc"])
    assert result.exit_code == 1
    assert f"garbage collection refused: session {a.session_id} has a queued job {job_id}" in result.output
    assert "wait for it to finish" in result.output
    assert _store_state(data_dir) == before and _n_images(db_factory) == n_rows
    # Once the job has ended, the next collection takes B's own images.
    with db_factory() as db, db.begin():
        db.get(Job, job_id).status = JobStatus.DONE
    assert collect_garbage(db_factory, data_dir).rows == len(STOPS["LOC3"])


def test_a_job_being_queued_as_the_collection_starts_is_seen_before_anything_is_deleted(db_factory,
                                                                                      migrated) -> None:
    data_dir = migrated.data_dir
    a, b = _two_sessions(db_factory, data_dir)
    with db_factory() as db, db.begin():
        svc.delete_session(db, b.session_id)
    before, n_rows = _store_state(data_dir), _n_images(db_factory)
    outcome: list[object] = []

    def collect() -> None:
        try:
            outcome.append(collect_garbage(db_factory, data_dir))
        except ConflictError as exc:
            outcome.append(exc)

    with db_factory() as db, db.begin():  # an upload's transaction: its job is written, not yet committed
        db.add(Job(kind="import", session_id=a.session_id, status=JobStatus.QUEUED, params={}))
        db.flush()
        thread = threading.Thread(target=collect)
        thread.start()
        thread.join(0.3)
        assert thread.is_alive()  # the collection waits for the upload's transaction
    thread.join(20.0)
    assert len(outcome) == 1 and isinstance(outcome[0], ConflictError), outcome
    assert _store_state(data_dir) == before and _n_images(db_factory) == n_rows


def test_the_store_lock_keeps_the_collection_and_an_imports_persist_step_apart(db_factory, migrated) -> None:
    data_dir = migrated.data_dir
    _, b = _two_sessions(db_factory, data_dir)
    with db_factory() as db, db.begin():
        svc.delete_session(db, b.session_id)
    before = _store_state(data_dir)
    with store_lock(data_dir):  # an import between its hash look-up and its commit (another thread or process)
        with pytest.raises(ConflictError, match="an import is storing its files"):
            collect_garbage(db_factory, data_dir)
    assert _store_state(data_dir) == before
    # And the other way round: while the collection holds the lock, a persist step waits for it.
    acquired = threading.Event()

    def persist() -> None:
        with store_lock(data_dir):
            acquired.set()

    with store_lock(data_dir, exclusive=True):
        thread = threading.Thread(target=persist)
        thread.start()
        _until_a_lock_waits(data_dir)  # the persist step is in its flock, waiting (not: 0.3 s went by)
        assert not acquired.is_set()
    assert acquired.wait(60)  # at once (a blocking flock); the 60 s only bound a failure on a loaded machine
    thread.join()


def _burst(image: Path, seed: int, n: int = 3) -> list[bytes]:
    """`n` PNG frames of `image` with seeded ±2 grey-level noise (each a different file)."""
    rng = np.random.default_rng(seed)
    base = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE).astype(np.int16)
    frames = []
    for _ in range(n):
        ok, buf = cv2.imencode(".png", np.clip(base + rng.integers(-2, 3, base.shape), 0, 255).astype(np.uint8))
        assert ok
        frames.append(buf.tobytes())
    return frames


def _until_a_lock_waits(data_dir: Path, timeout_s: float = 180.0) -> None:
    """Return once a `store_lock` caller is blocked in its flock on the store's lock file (a "->" line of
    /proc/locks on the file's device and inode): a condition, not a time that has passed."""
    key = _proc_locks_key(data_dir / "images.lock")
    deadline = time.monotonic() + timeout_s
    while not any(line.split()[1:3] == ["->", "FLOCK"] and line.split()[6] == key
                  for line in Path("/proc/locks").read_text().splitlines()):
        assert time.monotonic() < deadline, f"nothing waited for the store's lock within {timeout_s:g} s"
        time.sleep(0.02)


def _proc_locks_key(path: Path) -> str:
    """`path`'s file as /proc/locks names it: "MAJ:MIN:INODE", the device's numbers in two-digit hex (the
    kernel's "%02x:%02x:%lu"); the inode alone could be another filesystem's file, locked by another run."""
    st = path.stat()
    return f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"


def test_the_lock_key_is_the_one_proc_locks_prints_for_a_held_flock(tmp_path: Path) -> None:
    """The device and inode `_until_a_lock_waits` looks for are, field for field, the ones /proc/locks prints
    for a flock held here (and no held lock of another file has them)."""
    held, other = tmp_path / "held.lock", tmp_path / "other.lock"
    held.touch()
    other.touch()
    with open(held, "rb") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        lines = Path("/proc/locks").read_text().splitlines()
        ours = [line.split() for line in lines if line.split()[1] == "FLOCK" and line.split()[4] == str(os.getpid())]
        assert _proc_locks_key(held) in [fields[5] for fields in ours], (_proc_locks_key(held), ours)
        assert _proc_locks_key(other) not in [line.split()[5] for line in lines if line.split()[1] != "->"]


def _wait_for_step(db_factory, job_id: str, step: str, timeout_s: float = 180.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with db_factory() as db:
            job = db.get(Job, job_id)
            if job is not None and (job.step == step or job.status in (JobStatus.DONE, JobStatus.FAILED)):
                return job.step == step
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("collect", ["gc", "start-up"])
def test_frames_replaced_by_an_extension_are_collected(collect: str, db_factory, migrated) -> None:
    data_dir = migrated.data_dir
    truth = make_synthetic_session(db_factory, data_dir, locations=("LOC1",))
    store = ImageStore(data_dir)
    old_paths = []
    with db_factory() as db, db.begin():  # a stored 3-frame burst at stop 01
        loc = db.scalars(select(CameraLocation).where(CameraLocation.session_id == truth.session_id)).one()
        for k, frame in enumerate(_burst(truth.image_paths[("LOC1", "01")], seed=1)):
            tmp = data_dir / f"frame{k}.png"
            tmp.write_bytes(frame)
            info = store.put(tmp)
            tmp.unlink()
            old_paths.append(store.absolute(info.rel_path))
            image = Image(sha256=info.sha256, size_bytes=info.size_bytes, path=info.rel_path,
                          media_type=info.media_type, width=640, height=480)
            loc.burst_frames.append(BurstFrame(stop_id="01", frame_index=k, image=image))
    zip_path = importer.new_upload_path(migrated)
    with zipfile.ZipFile(zip_path, "w") as z:  # the extension: a new burst at the same stop replaces it
        for k, frame in enumerate(_burst(truth.image_paths[("LOC1", "01")], seed=2)):
            z.writestr(f"LOC1/bursts/01/{k:03d}.png", frame)
    runner = JobRunner(db_factory)
    try:
        with store_lock(data_dir, exclusive=True):  # a collection running: the job's persist step waits for it
            ticket = importer.Imports(db_factory, migrated, runner).extend(zip_path, truth.session_id)
            assert _wait_for_step(db_factory, ticket.job_id, "storing images and results")
            _until_a_lock_waits(data_dir)  # the job's persist step waits in its flock
            with db_factory() as db:
                assert db.get(Job, ticket.job_id).status == JobStatus.RUNNING
        runner.wait(ticket.job_id, timeout=120)
    finally:
        runner.shutdown()
    with db_factory() as db:
        job = db.get(Job, ticket.job_id)
        assert job is not None and job.status == JobStatus.DONE, job.error if job else None
        new_paths = [store.absolute(f.image.path) for f in db.scalars(select(BurstFrame)).all()]
    assert len(new_paths) == 3 and not set(new_paths) & set(old_paths)
    assert all(p.exists() for p in old_paths)  # the extension itself leaves the replaced frames
    freed = sum(p.stat().st_size for p in old_paths)

    if collect == "gc":
        report = collect_garbage(db_factory, data_dir)
        assert (report.rows, report.files, report.bytes) == (3, 3, freed)
    else:
        with TestClient(create_app(migrated)):  # start-up runs `cleanup.recover`
            pass
    assert not any(p.exists() for p in old_paths)
    assert all(p.exists() for p in new_paths + list(truth.image_paths.values()))
    assert _n_images(db_factory) == len(STOPS["LOC1"]) + 3


def test_recover_reports_what_it_collected(db_factory, migrated) -> None:
    _, b = _two_sessions(db_factory, migrated.data_dir)
    with db_factory() as db, db.begin():
        svc.delete_session(db, b.session_id)
    result = cleanup.recover(db_factory, migrated)
    assert result == {"jobs_failed": 0, "sessions_removed": 0, "files_removed": len(STOPS["LOC3"]),
                      "images_removed": len(STOPS["LOC3"])}


def test_gc_on_a_database_without_tables_names_the_fix(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(tmp_path / "empty"))
    monkeypatch.delenv("VANTAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    try:
        result = CliRunner().invoke(cli, ["db", "gc"])
    finally:
        get_settings.cache_clear()
    assert result.exit_code == 1 and "run `vantage db upgrade` first" in result.output, result.output


def test_an_empty_database_next_to_a_full_store_deletes_no_file_unless_forced(db_factory, migrated,
                                                                              cli_env, tmp_path: Path) -> None:
    """VANTAGE_DATABASE_URL pointed at a new database, the data dir kept: the images are not orphans."""
    from vantage.store import migrate

    make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1",), name="A")
    files = _store_state(migrated.data_dir)
    assert files
    other = f"sqlite:///{tmp_path / 'other.sqlite3'}"
    migrate.upgrade(other)
    from vantage.store.db import make_engine, make_session_factory

    engine = make_engine(other)
    try:
        report = collect_garbage(make_session_factory(engine), migrated.data_dir)
        assert (report.rows, report.files, report.cache_files) == (0, 0, 0)
        assert _store_state(migrated.data_dir) == files
        forced = collect_garbage(make_session_factory(engine), migrated.data_dir, force=True)
        assert forced.files == len([f for f in files if f.startswith("images/")])
        assert not [f for f in _store_state(migrated.data_dir) if f.startswith("images/")]
    finally:
        engine.dispose()
