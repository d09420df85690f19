"""Corner detection of image files in worker processes, with a pool that lives as long as the process.

Workers are `spawn`-started (docs/opencv-notes.md: fork-started OpenCV workers can hang). A spawned worker
imports what unpickling its task needs, so the task lives here, in a module that imports only the
numeric core and the file helpers (≈ 0.3 s) — not `vantage.services.analysis`, whose scipy and
SQLAlchemy imports took 2–4 s per worker on the 2-core machines and made a 2-worker import of 48
images 6× slower than a 1-worker one. The pool is created on first use and kept, so later imports in
the same process (the server) start detecting at once.

Who stops it: each owner of a stretch of work (the app's lifespan, `vantage import`, `vantage worker`) calls
`hold()` at its start and `release()` at its end, and the last `release()` stops the workers. A process that
runs many apps or imports in a row (a test run, a script) holds the pools itself around them all, so the
workers — each ≈ 1 CPU-s to spawn and import numpy and OpenCV — start once, not once per app. Workers left at
interpreter exit are stopped by `concurrent.futures`' own exit hook.

A worker exits as soon as the process that started it dies (`_exit_with_parent`): a server killed with
SIGKILL, or by the kernel's OOM killer, runs no shutdown, and its workers would otherwise wait for tasks
under PID 1 for good — and keep multiprocessing's resource tracker alive with them, which exits once the
last of them has closed its pipe.
"""

from __future__ import annotations

import multiprocessing
import os
import select
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from vantage.core.board import Board
from vantage.core.detection import Detection, Detector, detect_file
from vantage.core.targets import detect_file_as_detection, kind_of
from vantage.errors import InvalidInputError
from vantage.jobs.blas import one_thread_environment
from vantage.store.files import image_dimensions


def detect_image_file(path: Path, board: Board, detector: Detector, max_pixels: int) -> Detection:
    """Detect `board` in one image file, refusing (as data) files that are not images or are too large."""
    try:
        w, h = image_dimensions(path)
    except InvalidInputError as exc:
        return Detection(path.name, (0, 0), reason="unreadable", message=str(exc))
    if w * h > max_pixels:
        return Detection(path.name, (0, 0), reason="unreadable",
                         message=f"{w}×{h} px is over the limit of {max_pixels / 1e6:g} megapixels "
                                 "(VANTAGE_MAX_IMAGE_MEGAPIXELS)")
    if kind_of(board) != "chessboard":  # a ChArUco target: its corners by id, NaN rows for those not seen
        return detect_file_as_detection(path, board)
    return detect_file(path, board, detector=detector)


#: How often a worker checks on its parent where the kernel has no pidfd (Linux < 5.3), s.
PARENT_POLL_S = 1.0


def _exit_with_parent(parent_pid: int) -> None:
    """Start a daemon thread that ends this process (`os._exit`) when `parent_pid`, its parent, has exited:
    it waits on a pidfd of the parent (readable once the parent is gone), or polls `os.getppid()`."""

    def watch() -> None:
        try:
            pidfd: int | None = os.pidfd_open(parent_pid)
        except ProcessLookupError:
            os._exit(0)
        except (AttributeError, OSError):
            pidfd = None
        if os.getppid() != parent_pid:  # died (and was replaced as parent) before the pidfd was taken
            os._exit(0)
        if pidfd is not None:
            select.select([pidfd], [], [])
        else:
            while os.getppid() == parent_pid:
                time.sleep(PARENT_POLL_S)
        os._exit(0)

    threading.Thread(target=watch, name="vantage-parent-watch", daemon=True).start()


def _worker_init(parent_pid: int) -> None:
    _exit_with_parent(parent_pid)
    import cv2

    cv2.setNumThreads(1)  # one process per core; OpenCV threads would oversubscribe


def detect_task(path: str, board: Board, detector: Detector, max_pixels: int) -> Detection:
    """The picklable pool task: `detect_image_file` on a path given as text."""
    return detect_image_file(Path(path), board, detector, max_pixels)


_pools: dict[int, ProcessPoolExecutor] = {}
_lock = threading.Lock()


def pool(workers: int) -> ProcessPoolExecutor:
    """The process-wide pool of `workers` spawned detection workers (created on first use, then reused).
    Creating it sets one BLAS/OpenMP thread in this process's environment where the user set none
    (`jobs.blas.one_thread_environment`): the workers start with it."""
    with _lock:
        p = _pools.get(workers)
        if p is None or getattr(p, "_broken", False) or getattr(p, "_shutdown_thread", False):
            # one BLAS/OpenMP thread in the workers, which inherit the environment and load numpy on start
            one_thread_environment()
            p = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                    initializer=_worker_init, initargs=(os.getpid(),))
            _pools[workers] = p
        return p


def running(workers: int) -> ProcessPoolExecutor | None:
    """The process-wide pool of `workers` workers if it is running now (made by an earlier `pool(workers)` and
    not broken or shut down), else None: never starts one. For work that may use the workers while they are
    idle (the import's tail, after its last detection) but is not worth their spawn."""
    with _lock:
        p = _pools.get(workers)
        if p is None or getattr(p, "_broken", False) or getattr(p, "_shutdown_thread", False):
            return None
        return p


#: How many owners hold the pools now (`hold` / `release`).
_holders = 0


def hold() -> None:
    """Keep the pools until the matching `release()`: an owner's start (an app's lifespan, a one-off import)."""
    global _holders
    with _lock:
        _holders += 1


def release() -> None:
    """An owner's end: stop the pools' workers if no other owner still holds them (see `hold`).

    Raises RuntimeError when called more often than `hold()` (a caller's bug, not bad input)."""
    global _holders
    with _lock:
        if _holders == 0:
            raise RuntimeError("detection_pool.release() called without a matching hold()")
        _holders -= 1
        if _holders:
            return
    shutdown_pools()


def shutdown_pools() -> None:
    """Stop every pool's workers now, whoever holds them (they also stop when the process exits)."""
    with _lock:
        pools = list(_pools.values())
        _pools.clear()
    for p in pools:
        p.shutdown(wait=True, cancel_futures=True)
