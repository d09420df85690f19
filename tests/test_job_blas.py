"""A job runs its numpy/SciPy work with one BLAS thread (`vantage.jobs.blas`), whatever the process had before,
and the count before it comes back when the last job ends. (The suite itself runs with OPENBLAS_NUM_THREADS=1,
so each test first raises the count to two — otherwise a job would see one thread with or without the limit —
from a thread of its own: once the main thread sets the count, OpenBLAS ignores the other threads' settings.)"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Iterator

from threadpoolctl import threadpool_info, threadpool_limits

from vantage.jobs.blas import one_blas_thread
from vantage.jobs.runner import JobRunner
from vantage.store.models import Job, JobStatus


def _blas_threads() -> set[int]:
    return {int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"}


@contextlib.contextmanager
def _two_blas_threads() -> Iterator[None]:
    """Two BLAS threads for the block (set and restored from a thread other than the main one)."""
    limits: list[threadpool_limits] = []
    _in_a_thread(lambda: limits.append(threadpool_limits(2, user_api="blas")))
    try:
        yield
    finally:
        _in_a_thread(limits[0].restore_original_limits)


def _in_a_thread(fn: Callable[[], object]) -> None:
    thread = threading.Thread(target=fn)
    thread.start()
    thread.join(timeout=30)


def test_nested_and_concurrent_jobs_share_one_limit_lifted_by_the_last() -> None:
    with _two_blas_threads():
        assert _blas_threads() == {2}
        first_in, second_done = threading.Event(), threading.Event()
        seen: dict[str, set[int]] = {}

        def first() -> None:
            with one_blas_thread():
                first_in.set()
                assert second_done.wait(timeout=30)
                seen["first, after the second ended"] = _blas_threads()

        thread = threading.Thread(target=first)
        thread.start()
        assert first_in.wait(timeout=30)
        with one_blas_thread():
            seen["second"] = _blas_threads()
            with one_blas_thread():
                seen["nested"] = _blas_threads()
        second_done.set()
        thread.join(timeout=30)
        assert seen == {"second": {1}, "nested": {1}, "first, after the second ended": {1}}
        assert _blas_threads() == {2}


def test_a_job_of_the_runner_sees_one_blas_thread(db_factory) -> None:
    with db_factory() as db, db.begin():
        job = Job(kind="import", step="queued", params={})
        db.add(job)
        db.flush()
        job_id = job.id
    seen: list[set[int]] = []
    with _two_blas_threads():
        runner = JobRunner(db_factory)
        try:
            runner.submit(job_id, lambda progress: seen.append(_blas_threads()))
            runner.wait(job_id, timeout=60)
        finally:
            runner.shutdown()
        assert _blas_threads() == {2}
    assert seen == [{1}]
    with db_factory() as db:
        assert db.get(Job, job_id).status == JobStatus.DONE


def test_the_thread_environment_sets_only_what_the_user_left_unset() -> None:
    from vantage.jobs.blas import THREAD_VARS, one_thread_environment

    env = {"PATH": "/bin"}
    assert one_thread_environment(env) == list(THREAD_VARS)
    assert env == {"PATH": "/bin", **dict.fromkeys(THREAD_VARS, "1")}
    mine = {"OPENBLAS_NUM_THREADS": "4"}
    assert one_thread_environment(mine) == ["OMP_NUM_THREADS", "MKL_NUM_THREADS"]
    assert mine["OPENBLAS_NUM_THREADS"] == "4"  # the user's, kept


def test_the_detection_pool_starts_its_workers_with_one_blas_thread(monkeypatch) -> None:
    """The spawned workers inherit the environment the pool is created under, before they load numpy: it has
    one BLAS/OpenMP thread where the user set none, the user's count where they did."""
    from vantage.jobs.blas import THREAD_VARS
    from vantage.services import detection_pool

    seen: list[dict[str, str | None]] = []

    class Recorded:
        def __init__(self, *args: object, **kwargs: object) -> None:
            seen.append({name: os.environ.get(name) for name in THREAD_VARS})

    for name in THREAD_VARS:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    monkeypatch.setattr(detection_pool, "ProcessPoolExecutor", Recorded)
    monkeypatch.setattr(detection_pool, "_pools", {})
    detection_pool.pool(2)
    assert seen == [{"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "3"}]
