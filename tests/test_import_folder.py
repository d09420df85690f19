"""`vantage import DIR` reads the folder in place — no zip is made of it — and gives the same result as the zip of
the same session; a bad folder fails in the request with the layout's message and leaves nothing behind."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner
from sqlalchemy import func, select

from vantage.cli.main import cli
from vantage.settings import get_settings
from vantage.store.db import make_engine, make_session_factory
from vantage.store.models import CameraLocation, Image, Job
from vantage.store.models import Session as SessionRow


@pytest.fixture
def data_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    if os.environ.get("VANTAGE_TEST_DATABASE_URL"):
        pytest.skip("these CLI tests use the SQLite file of their own data dir")
    data_dir = tmp_path / "data"
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(data_dir))
    monkeypatch.delenv("VANTAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    yield data_dir
    get_settings.cache_clear()


def _import(source: Path, *extra: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, ["import", str(source), *extra])
    return result.exit_code, result.output


def _snapshot(folder: Path) -> dict[str, tuple[int, int, str]]:
    return {p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns,
                                               hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _rows(data_dir: Path, session_id: int) -> list[tuple]:
    engine = make_engine(f"sqlite:///{data_dir / 'vantage.sqlite3'}")
    try:
        with make_session_factory(engine)() as db:
            return [(loc.label, loc.n_views, round(loc.delta_y_mean_mm, 9), round(loc.rms_px, 9),
                     round(loc.overall_error_mm, 9), len(loc.burst_frames))
                    for loc in db.scalars(select(CameraLocation).where(CameraLocation.session_id == session_id)
                                          .order_by(CameraLocation.label))]
    finally:
        engine.dispose()


@pytest.mark.slow  # set-up > 3 CPU-s (the edit loop's budget); `make test` and CI run it
def test_a_folder_is_read_in_place_and_matches_its_zip(data_env: Path, simulated) -> None:
    folder, zip_path = simulated(locations=2, stops=5, burst=2)
    before = _snapshot(folder)
    code, out = _import(folder)
    assert code == 0, out
    folder_id = int(re.search(r"session (\d+) imported", out).group(1))
    assert _snapshot(folder) == before  # nothing renamed away, written or touched in the user's folder
    code, out = _import(zip_path)
    assert code == 0, out
    zip_id = int(re.search(r"session (\d+) imported", out).group(1))
    rows = _rows(data_env, folder_id)
    assert len(rows) == 2 and all(r[1] == 5 and r[5] == 2 * 5 for r in rows)
    assert rows == _rows(data_env, zip_id)
    engine = make_engine(f"sqlite:///{data_env / 'vantage.sqlite3'}")
    try:
        with make_session_factory(engine)() as db:
            job = db.scalars(select(Job).where(Job.session_id == folder_id)).one()
            assert job.params["source"] == str(folder.resolve()) and "zip" not in job.params
            assert job.plan is not None and job.plan["source"] == "folder"
            assert db.scalars(select(Job.plan).where(Job.session_id == zip_id)).one()["source"] == "zip"
            # The images were copied into the store (the zip's import found them there: no new rows).
            n_images = sum(1 for name in before if name.endswith(".png"))
            assert db.scalar(select(func.count()).select_from(Image)) == n_images
            for image in db.scalars(select(Image)):
                assert (data_env / image.path).is_file()
    finally:
        engine.dispose()
    staging = data_env / "staging"
    assert not staging.exists() or list(staging.iterdir()) == []


def test_a_bad_folder_fails_in_the_request_and_leaves_nothing(data_env: Path, simulated, tmp_path: Path) -> None:
    folder, _ = simulated(locations=2, stops=5)
    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    (bad / "LOC9").mkdir()
    shutil.copyfile(bad / "LOC1" / "01.png", bad / "LOC9" / "01.png")
    code, out = _import(bad)
    assert code != 0 and "folder LOC9/ is not a location of session.json" in out
    assert (bad / "LOC9" / "01.png").is_file()
    engine = make_engine(f"sqlite:///{data_env / 'vantage.sqlite3'}")
    try:
        with make_session_factory(engine)() as db:
            assert db.scalar(select(func.count()).select_from(SessionRow)) == 0
            assert db.scalar(select(func.count()).select_from(Job)) == 0
    finally:
        engine.dispose()
    images = data_env / "images"
    assert not images.exists() or not any(p.is_file() for p in images.rglob("*"))


def test_a_folder_extends_a_stored_session_in_place(data_env: Path, simulated, tmp_path: Path) -> None:
    folder, zip_path = simulated(locations=2, stops=5)
    code, out = _import(zip_path)
    assert code == 0, out
    session_id = int(re.search(r"session (\d+) imported", out).group(1))
    ext = tmp_path / "ext"
    (ext / "LOC1" / "bursts" / "01").mkdir(parents=True)
    for k in range(3):
        shutil.copyfile(folder / "LOC1" / "01.png", ext / "LOC1" / "bursts" / "01" / f"{k:03d}.png")
    before = _snapshot(ext)
    code, out = _import(ext, "--into", str(session_id))
    assert code == 0, out
    assert _snapshot(ext) == before
    rows = {r[0]: r for r in _rows(data_env, session_id)}
    assert rows["LOC1"][5] == 3 and rows["LOC2"][5] == 0


def test_a_folder_index_leaves_out_hidden_folders_and_keeps_the_zip_limits(tmp_path: Path) -> None:
    from vantage.errors import InvalidInputError
    from vantage.services.archive import ZipLimits
    from vantage.services.import_plan import index_folder

    for name in ("session.json", "LOC1/01.png", "LOC1/._01.png", ".git/objects/ab/cd", "__MACOSX/LOC1/x"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    index = index_folder(tmp_path, ZipLimits())
    assert sorted(n.as_posix() for n in index.names) == ["LOC1/01.png", "session.json"]
    assert index.read("session.json", 10) == b"x" and index.read("tracker.csv", 10) is None
    (tmp_path / "LOC1" / "02.png").write_bytes(b"x")
    with pytest.raises(InvalidInputError, match="folder 'LOC1'/ of the session folder has 2 files; at most 1 per"):
        index_folder(tmp_path, ZipLimits(max_entries_per_location=1))
