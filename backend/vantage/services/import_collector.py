"""The import's serial tail without a full pass of Python's cyclic garbage collector.

After the last detection an import runs on this process alone (the joint model, σ(ΔY), registration,
storing, the commit) while the detection workers wait. A full collection that lands there traverses every
tracked object of the process with the GIL held (≈ 0.07–0.15 CPU-s at the benchmark's 13 × 8 import, one
import in two or more, with the previous import's ORM rows as its garbage) and no other thread moves
meanwhile. `paused()` holds the collector off for that stretch (reference counting still frees everything
that is not in a cycle at once). The pass it held off runs at the collector's next trigger after it, or at
the latest in the next import where the process otherwise waits (`collect_deferred()`: when its first
detection comes back, every image being queued to the workers by then) — unless a full pass has run since.
That can add a pass the collector would have run later (at most one an import, ≈ 0.07–0.1 CPU-s, off the
serial tail). The tail allocates one import's rows and results: the memory held back is bounded.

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
#: The number of full passes (`gc.get_stats()[2]["collections"]`) when the last pause ended, None before.
_deferred_at: int | None = None


@contextmanager
def paused() -> Iterator[None]:
    """The cyclic garbage collector disabled for the block (reentrant and thread-safe; see the module)."""
    global _depth, _was_enabled, _deferred_at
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
                _deferred_at = _full_passes()


def _full_passes() -> int:
    return int(gc.get_stats()[2]["collections"])


def collect_deferred() -> bool:
    """The full pass the last pause held off, now, if no full pass has run since it ended (even while another
    pause holds the collector); whether it ran."""
    global _deferred_at
    with _lock:
        if _deferred_at is None or _full_passes() != _deferred_at:
            _deferred_at = None
            return False
        _deferred_at = None
    gc.collect()
    return True
