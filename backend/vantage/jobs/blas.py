"""One BLAS thread while a job runs (`one_blas_thread`, around every job of the job runner and of a
`vantage worker`).

A job's numpy/SciPy work is many small matrices (6 × 6 pose blocks, 14 × 88 Jacobians, 3 × 3 rotations):
with OpenBLAS's default of one thread per core, the second thread mostly spins on them, and the detection
processes of the same job and the other requests need that core (docs/configuration.md has the figures).
OpenBLAS's thread count belongs to the process, not to a thread: the limit holds from the first job that
starts until the last running one ends (`VANTAGE_JOBS` > 1), for every thread of the process meanwhile; then
the count before it is restored. `OPENBLAS_NUM_THREADS` (and its like) set for the process still decide
outside jobs.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

_lock = threading.Lock()
_running = 0
_limit: Any = None  # the threadpoolctl limiter while a job runs (it restores the counts before it)


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit the BLAS libraries numpy and SciPy load (OpenBLAS, MKL, BLIS) to one thread for the block;
    nested and concurrent blocks share one limit, lifted when the last one ends."""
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
