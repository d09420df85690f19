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
session folder F), `{"op": "detect", "folder": F}` (`bench.bare_import.detect_folder`) or
`{"op": "detect_service", "folder": F}` (`detect_service`: the import's own detection with WORKERS workers); the
answer is
`{"wall_s", "cpu_s"}`: wall seconds and CPU seconds of this process.
The pool stays up between requests, so only the first import pays its spawn (the parent reports it apart).
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

#: The repository (the child runs `python -m bench.import_child` from it).
REPO_ROOT = Path(__file__).resolve().parent.parent

# One BLAS / OpenMP / OpenCV thread per process: the benchmark's workers are its processes, one core each.
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")


def pinned_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """`base` (default os.environ) with one thread for OpenBLAS, OpenMP, MKL and OpenCV's parallel loops."""
    return {**(os.environ if base is None else base), **dict.fromkeys(THREAD_VARS, "1")}


def cores_for(workers: int) -> list[int]:
    """The first `workers` CPUs this process may run on (fewer if the machine has fewer): one per worker."""
    return sorted(os.sched_getaffinity(0))[:max(1, workers)]


class PinnedImporter:
    """A child process (`bench.import_child --serve`) confined to `workers` cores, one per worker (CPU
    affinity of the process and so of the detection pool it spawns; one OpenCV and one BLAS/OpenMP thread),
    that runs timed imports with `workers` detection workers and bare loops on request."""

    def __init__(self, workers: int) -> None:
        self.workers, self.cores = workers, cores_for(workers)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.import_child", "--serve", ",".join(map(str, self.cores)), str(workers)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=REPO_ROOT, env=pinned_env(), text=True)

    def ask(self, **request: str) -> tuple[float, float]:
        """(wall s, CPU s of the child process) of one request (see `bench.import_child.serve`)."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"pinned import child ({self.workers} worker(s)) exited with code {self.proc.wait()}")
        answer = json.loads(line)
        if answer["cores"] != self.cores:
            raise RuntimeError(f"pinned import child runs on cores {answer['cores']}, expected {self.cores}")
        return answer["wall_s"], answer["cpu_s"]

    def close(self) -> None:
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                pipe.close()
        self.proc.wait(timeout=120)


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
    sampler = RssSampler()
    t0 = time.perf_counter()
    with factory() as db, db.begin():
        ticket = importer.start_import(db, settings, upload)
    importer.run_import(factory, settings, ticket, sampler.progress)
    seconds = time.perf_counter() - t0
    sampler.stop()
    detection_pool.shutdown_pools()
    engine.dispose()
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(json.dumps({"self_mib": own, "worker_mib": kids, "seconds": seconds, "session_id": ticket.session_id,
                      "rss_by_step": sampler.by_step()}))


def rss_mib() -> float:
    """VmRSS of this process, MiB (Linux /proc)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class RssSampler:
    """This process's RSS every 0.1 s, each sample filed under the import's current progress message with
    its number ("detecting the board: 120/4752 images" → "detecting the board"), for `by_step`: where the
    resident memory grows while the zip is read."""

    def __init__(self) -> None:
        import threading

        self.step, self.samples = "starting", [("starting", 0.0, rss_mib(), time.perf_counter())]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def progress(self, fraction: float, message: str, *args: object, **kwargs: object) -> None:
        self.step = message.split(":")[0]
        self.samples.append((self.step, fraction, rss_mib(), time.perf_counter()))

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self.samples.append((self.step, -1.0, rss_mib(), time.perf_counter()))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def by_step(self) -> list[dict[str, object]]:
        """Per step in the order first seen: the RSS at its first sample and its peak, MiB, and the wall seconds
        from its first sample to the last before another step's (`seconds`, ±0.1 s); for the detection step
        also the RSS at each tenth of its progress reports (does it grow with the images read?)."""
        steps: dict[str, dict[str, object]] = {}
        for step, fraction, mib, t in self.samples:
            entry = steps.setdefault(step, {"step": step, "first_mib": round(mib, 1), "peak_mib": mib, "at": [],
                                            "t0": t})
            entry["peak_mib"] = round(max(float(entry["peak_mib"]), mib), 1)  # type: ignore[arg-type]
            entry["seconds"] = round(t - float(entry["t0"]), 2)  # type: ignore[arg-type]
            if fraction >= 0:
                entry["at"].append((round(fraction, 3), round(mib, 1)))  # type: ignore[union-attr]
        for entry in steps.values():
            entry.pop("t0")
            at = entry.pop("at")
            if len(at) > 10:  # type: ignore[arg-type]
                entry["progress_mib"] = [at[i * (len(at) - 1) // 10] for i in range(11)]  # type: ignore[index]
        return list(steps.values())


def detect_service(folder: Path, workers: int) -> tuple[float, float]:
    """(wall s, CPU s of this process) of the import's own detection (`analysis.detect_many`, the session's board,
    the default detector) of every location image of the session folder `folder` with `workers` workers: in this
    process with one, on the process-wide detection pool with more. The part of an import that runs in parallel,
    timed alone: how this machine scales it, in the same rounds as the imports (benchmark 2)."""
    from vantage.core import targets
    from vantage.services import analysis
    from vantage.services.manifest import parse_manifest

    manifest = parse_manifest((folder / "session.json").read_bytes())
    board = targets.target_from_fields(manifest.board.model_dump())
    images = {(loc.label, p.stem): p for loc in manifest.locations for p in sorted((folder / loc.label).glob("*.png"))}
    t0, c0 = time.perf_counter(), time.process_time()
    analysis.detect_many(images, board, workers=workers)
    return time.perf_counter() - t0, time.process_time() - c0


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
            elif req["op"] == "detect_service":
                wall, cpu = detect_service(Path(req["folder"]), workers)
            else:
                raise ValueError(f"unknown request op {req['op']!r}; expected 'import', 'bare', 'detect' or "
                                 "'detect_service'")
            out.write(json.dumps({"wall_s": wall, "cpu_s": cpu, "cores": sorted(os.sched_getaffinity(0))}) + "\n")
            out.flush()
    finally:
        detection_pool.shutdown_pools()


if __name__ == "__main__":
    if sys.argv[1] == "--serve":
        serve({int(c) for c in sys.argv[2].split(",")}, int(sys.argv[3]))
    else:
        main()
