"""Extending a session under `analysis.adjustment: joint`: new locations (whose stops already have robot poses,
so no robot.csv comes with them) re-solve the whole session, as a full re-solve of the same stored inputs does;
and the extension's re-solve holds no write lock while it runs, so other writers are not kept waiting."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import pytest
from sqlalchemy import create_engine, update

from tests.sessions_support import wait_for_job
from vantage.services import import_extend, resolve
from vantage.services.sessions import get_session
from vantage.store.job_models import Job

pytestmark = pytest.mark.slow


def _zip(folder: Path, keep: set[str], extension: bool) -> bytes:
    """The simulated session restricted to the locations `keep`: as an import (`extension` False, its session.json
    set to the joint adjustment of per-location models, so a new location's own model does not re-solve the
    session for its own sake) or as an extension (its session.json naming only those locations, no robot.csv)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.rglob("*")):
            rel = p.relative_to(folder).as_posix()
            top = rel.split("/")[0]
            if not p.is_file() or rel == "ground_truth.json" or (top.startswith("LOC") and top not in keep):
                continue
            if extension and rel in ("robot.csv", "tracker.csv"):
                continue
            data = p.read_bytes()
            if rel == "session.json":
                doc = json.loads(data)
                doc["locations"] = [loc for loc in doc["locations"] if loc["label"] in keep]
                if extension:
                    doc = {"locations": doc["locations"]}
                else:
                    doc["analysis"] = {"adjustment": "joint", "intrinsics": "per_location"}
                data = json.dumps(doc).encode()
            z.writestr(rel, data)
    return buf.getvalue()


def _post(client, url: str, archive: bytes) -> dict:
    r = client.post(url, files={"archive": ("s.zip", archive, "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", (job.get("error"), job.get("step"))
    return r.json()


def _handeye(client, sid: int) -> dict:
    report = client.get(f"/api/v1/sessions/{sid}/report").json()
    return {loc["label"]: loc["handeye"] for loc in report["locations"]}


def test_new_locations_of_a_joint_session_re_solve_it_without_holding_the_write_lock(
        client, simulated, db_factory, migrated, monkeypatch) -> None:
    """Import LOC1 under the joint adjustment, extend it with LOC2 (its images and 2-frame bursts; its stops' robot
    poses are stored, no robot.csv): every location's hand-eye, and the whole report, equal what a full re-solve of
    the stored inputs gives (before, LOC1 kept the joint solution of LOC1 alone). Then extend it with its
    tracker.csv. While each extension's re-solve runs, another connection writes the job's progress without waiting
    (a short lock timeout, no busy wait), and the re-solve is given the job's progress to report to."""
    folder, _ = simulated(locations=2, stops=6, robot=True, burst=2)
    sid = _post(client, "/api/v1/sessions/import", _zip(folder, {"LOC1"}, extension=False))["session_id"]

    url = migrated.resolved_database_url
    sqlite = url.startswith("sqlite")
    other = create_engine(url, connect_args={"timeout": 0.2} if sqlite else {"options": "-c lock_timeout=200"})
    writes: list[str] = []
    real = resolve.resolve_session

    def resolve_and_write(session, *args, **kwargs):  # type: ignore[no-untyped-def]
        writes.append("progress given" if kwargs.get("progress") is not None else "no progress")
        for when in ("before", "after"):
            if when == "after":
                real(session, *args, **kwargs)
            try:  # the extension job's progress row, as another worker's progress report writes it
                with other.begin() as conn:
                    conn.execute(update(Job).where(Job.session_id == sid, Job.status == "running").values(
                        step=f"written {when} the re-solve"))
                writes.append(when)
            except Exception as exc:  # the write lock held: "database is locked" / lock timeout
                writes.append(f"{when}: {exc}")

    monkeypatch.setattr(import_extend.resolve, "resolve_session", resolve_and_write)
    try:
        _post(client, f"/api/v1/sessions/{sid}/extend", _zip(folder, {"LOC2"}, extension=True))
        assert writes == ["progress given", "before", "after"], writes
        extended = _handeye(client, sid)
        assert set(extended) == {"LOC1", "LOC2"} and all(h["adjustment"] for h in extended.values()), extended
        report = client.get(f"/api/v1/sessions/{sid}/report").json()
        with db_factory() as db:  # the new frames' image rows, inserted after the re-solve, name the stored files
            loc2 = next(loc for loc in get_session(db, sid).locations if loc.label == "LOC2")
            assert len(loc2.burst_frames) == 12 and loc2.filter_study
            assert all((migrated.data_dir / f.image.path).is_file() for f in loc2.burst_frames)
            assert all(v.image is not None for v in loc2.views)
        with db_factory() as db, db.begin():
            real(get_session(db, sid), migrated.data_dir, resample=migrated.resample)
        assert _handeye(client, sid) == extended
        assert client.get(f"/api/v1/sessions/{sid}/report").json() == report

        writes.clear()
        _post(client, f"/api/v1/sessions/{sid}/extend", _zip_tracker(folder))
        assert writes == ["progress given", "before", "after"], writes
    finally:
        other.dispose()


def _zip_tracker(folder: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("tracker.csv", (folder / "tracker.csv").read_bytes())
    return buf.getvalue()
