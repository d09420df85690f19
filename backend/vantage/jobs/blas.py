"""One BLAS thread while a job runs (`one_blas_thread`, around every job of the job runner and of a
`vantage worker`), and from the start in the processes that only run jobs or detect (`one_thread_environment`).

A job's numpy/SciPy work is many small matrices (6 × 6 pose blocks, 14 × 88 Jacobians, 3 × 3 rotations):
with OpenBLAS's default of one thread per core, the second thread mostly spins on them, and the detection
processes of the same job and the other requests need that core (docs/configuration.md has the figures).

What the limit reaches: threadpoolctl sets the thread count of the BLAS libraries loaded when the first job
enters it (numpy's and SciPy's, loaded by then). For the pthreads OpenBLAS that numpy and SciPy ship, and for
MKL, that count belongs to the process: it holds from the first job that starts until the last running one
ends (`VANTAGE_JOBS` > 1), for every thread of the process meanwhile (requests too), then the count before it
is restored. An OpenMP-built OpenBLAS or BLIS keeps a count per thread: there it holds in the job's thread
only. A library loaded later is not limited. The count changes while another thread of the process (a
request) may be inside a BLAS call; that call goes on with the threads it started with. `OPENBLAS_NUM_THREADS`
(and its like) set for the process still decide outside jobs.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator, MutableMapping
from contextlib import contextmanager
from typing import Any

from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

_lock = threading.Lock()
_running = 0
_limit: Any = None  # the threadpoolctl limiter while a job runs (it restores the counts before it)


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit the BLAS libraries numpy and SciPy have loaded to one thread for the block (for the whole process
    with the pthreads OpenBLAS and MKL, for this thread with an OpenMP one: the module's docstring); nested and
    concurrent blocks share one limit, lifted when the last one ends."""
    global _running, _limit
    with _lock:
        if _running == 0:
            _limit = threadpool_limits(limits=1, user_api="blas")
        _running += 1
    try:
        yield
    finally:
        with _lock:
            _running -= 1
            if _running == 0 and _limit is not None:
                _limit.restore_original_limits()
                _limit = None


#: The environment variables that set the BLAS and OpenMP thread counts when numpy loads.
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def one_thread_environment(env: MutableMapping[str, str] | None = None) -> list[str]:
    """Set each of `THREAD_VARS` the user did not set to "1" in `env` (default: this process's environment),
    and return the names it set. It takes effect in a process that loads numpy after it: call it before
    numpy is imported (`vantage worker`), or before starting processes that inherit it (the detection pool's
    spawned workers). A value already set, even to another count, is the user's and stays."""
    target = os.environ if env is None else env
    unset = [name for name in THREAD_VARS if name not in target]
    for name in unset:
        target[name] = "1"
    return unset
