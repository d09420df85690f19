"""The import's serial tail without a full pass of Python's cyclic garbage collector.

After the last detection an import runs on this process alone (the joint model, σ(ΔY), registration,
storing, the commit) while the detection workers wait. A full collection that lands there traverses every
tracked object of the process with the GIL held (≈ 0.07–0.15 CPU-s at the benchmark's 13 × 8 import, one
import in two or more, with the previous import's ORM rows as its garbage) and no other thread moves
meanwhile. `paused()` holds the collector off for that stretch (reference counting still frees everything
that is not in a cycle at once), and the import runs the full pass itself, `collect()`, where the process
otherwise waits: when its first detection comes back, every image being queued to the workers by then (the
previous import's rows are that pass's garbage). Each import so pays for one full pass inside its own run,
off the serial tail. The tail allocates one import's rows and results: the memory held back is bounded.

Process-wide (the collector is): nested or concurrent pauses (two import jobs in one process) re-enable
the collector only when the last one ends, and only if it was enabled when the first began.
"""

from __future__ import annotations

import gc
import threading
from collections.abc import Iterator
from contextlib import contextmanager

_lock = threading.Lock()
_depth = 0
_was_enabled = False


@contextmanager
def paused() -> Iterator[None]:
    """The cyclic garbage collector disabled for the block (reentrant and thread-safe; see the module)."""
    global _depth, _was_enabled
    with _lock:
        if _depth == 0:
            _was_enabled = gc.isenabled()
            gc.disable()
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0 and _was_enabled:
                gc.enable()


def collect() -> int:
    """One full pass of the cyclic collector now (even while `paused`); the number of objects it found
    unreachable."""
    return gc.collect()
