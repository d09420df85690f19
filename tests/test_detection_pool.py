"""Who stops the detection workers: the last owner to `release()` (an app's lifespan, a CLI import), so a process
that holds the pools around many apps (this test run) keeps one set of workers, and an app on its own stops its
workers when its lifespan ends."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from vantage.api.app import create_app
from vantage.services import detection_pool
from vantage.settings import Settings


def _started_workers(workers: int) -> list[int]:
    """The PIDs of the pool of `workers` after it has run a task on every worker."""
    pool = detection_pool.pool(workers)
    assert sorted(pool.map(abs, range(-4 * workers, 0))) == list(range(1, 4 * workers + 1))
    return sorted(pool._processes)  # type: ignore[attr-defined]


def _alive(pids: list[int]) -> bool:
    return all(Path(f"/proc/{pid}").exists() for pid in pids)


@pytest.fixture
def alone(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """As if nothing else in the process held the pools (the run holds them: `tests/conftest.py`)."""
    monkeypatch.setattr(detection_pool, "_holders", 0)
    yield


def test_an_app_inside_a_holder_leaves_the_workers_running(migrated: Settings) -> None:
    pids = _started_workers(1)
    with TestClient(create_app(migrated)) as c:
        assert c.get("/api/v1/health").status_code == 200
    assert detection_pool.pool(1) is detection_pool.pool(1)
    assert _started_workers(1) == pids and _alive(pids)


def test_an_app_alone_stops_the_workers_when_its_lifespan_ends(alone: None, migrated: Settings) -> None:
    with TestClient(create_app(migrated)) as c:
        pids = _started_workers(1)
        assert c.get("/api/v1/health").status_code == 200
        assert _alive(pids)
    assert not detection_pool._pools  # type: ignore[attr-defined]
    # shutdown(wait=True) joined them: their /proc entries are gone once they have been reaped
    assert not any(_alive([pid]) for pid in pids)


def test_nested_owners_stop_the_workers_at_the_last_release(alone: None) -> None:
    detection_pool.hold()
    detection_pool.hold()
    pids = _started_workers(1)
    detection_pool.release()
    assert _started_workers(1) == pids
    detection_pool.release()
    assert not any(_alive([pid]) for pid in pids)


def test_a_release_without_a_hold_is_refused(alone: None) -> None:
    with pytest.raises(RuntimeError, match="without a matching hold"):
        detection_pool.release()
