"""Imports in a child process: one import with its peak RSS (benchmark 3), or a pinned server (benchmarks 1, 2).

    python -m bench.import_child ZIP DATA_DIR WORKERS     # one import; prints its peak RSS as JSON
    python -m bench.import_child --serve CORES WORKERS    # CORES "0,1": serve timed runs, one JSON line each

Peak RSS: `ru_maxrss` of this process (RUSAGE_SELF) and of its detection workers (RUSAGE_CHILDREN, the
largest one), KiB → MiB. The parent also polls /proc for the sum over the process tree.

The server confines itself to its share of the machine before importing anything heavy: CPU affinity to
CORES (the detection pool, spawned on the first import, inherits it), one OpenCV thread; the parent sets one
BLAS/OpenMP thread in its environment (`pinned_env`), which must be in place before numpy loads. It then
reads one JSON request a line from stdin and answers one JSON line on stdout:
`{"op": "import", "zip": Z, "root": R}` (a fresh migrated data dir under R, untimed, then start_import +
run_import of Z with WORKERS workers), `{"op": "bare", "folder": F}` (`bench.bare_import.bare_loop` of the
session folder F) or `{"op": "detect", "folder": F}` (`bench.bare_import.detect_folder`); the answer is
`{"wall_s", "cpu_s"}`: wall seconds and CPU seconds of this process.
The pool stays up between requests, so only the first import pays its spawn (the parent reports it apart).
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import sys
import time
from pathlib import Path

# One BLAS / OpenMP / OpenCV thread per process: the benchmark's workers are its processes, one core each.
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")


def pinned_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """`base` (default os.environ) with one thread for OpenBLAS, OpenMP, MKL and OpenCV's parallel loops."""
    return {**(os.environ if base is None else base), **dict.fromkeys(THREAD_VARS, "1")}


def cores_for(workers: int) -> list[int]:
    """The first `workers` CPUs this process may run on (fewer if the machine has fewer): one per worker."""
    return sorted(os.sched_getaffinity(0))[:max(1, workers)]


def main() -> None:
    zip_src, data, workers = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
    from vantage.services import detection_pool, importer
    from vantage.settings import Settings
    from vantage.store import migrate
    from vantage.store.db import make_engine, make_session_factory

    settings = Settings(data_dir=data, workers=workers)
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    upload = importer.new_upload_path(settings)
    shutil.copyfile(zip_src, upload)
    t0 = time.perf_counter()
    with factory() as db, db.begin():
        ticket = importer.start_import(db, settings, upload)
    importer.run_import(factory, settings, ticket, lambda *a, **k: None)
    seconds = time.perf_counter() - t0
    detection_pool.shutdown_pools()
    engine.dispose()
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(json.dumps({"self_mib": own, "worker_mib": kids, "seconds": seconds, "session_id": ticket.session_id}))


def serve(cores: set[int], workers: int) -> None:
    """Pin this process to `cores`, then answer timed import / bare-loop requests from stdin (see above)."""
    os.sched_setaffinity(0, cores)
    import cv2

    cv2.setNumThreads(1)
    from bench.bare_import import bare_loop, detect_folder
    from bench.fixtures import data_dir, timed_import
    from vantage.services import detection_pool

    out = sys.stdout
    sys.stdout = sys.stderr  # only the answers go to the parent's pipe
    try:
        for line in sys.stdin:
            req = json.loads(line)
            if req["op"] == "import":
                settings = data_dir(Path(req["root"]), f"import-w{workers}", workers)
                wall, cpu = timed_import(settings, Path(req["zip"]))
            elif req["op"] == "bare":
                wall, cpu = bare_loop(Path(req["folder"]))
            elif req["op"] == "detect":
                wall, cpu = detect_folder(Path(req["folder"]))
            else:
                raise ValueError(f"unknown request op {req['op']!r}; expected 'import', 'bare' or 'detect'")
            out.write(json.dumps({"wall_s": wall, "cpu_s": cpu, "cores": sorted(os.sched_getaffinity(0))}) + "\n")
            out.flush()
    finally:
        detection_pool.shutdown_pools()


if __name__ == "__main__":
    if sys.argv[1] == "--serve":
        serve({int(c) for c in sys.argv[2].split(",")}, int(sys.argv[3]))
    else:
        main()
