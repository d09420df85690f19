"""Where a pinned import spends its wall and CPU seconds, phase by phase (benchmark 2's profile; not in the table).

    python -m bench.import_phases [--workers 1 2] [--repeats 3] [--zip ZIP]

Each worker count runs in a child process confined the way benchmark 2 confines it (`bench.import_child`:
CPU affinity to one core per worker, one OpenCV / BLAS / OpenMP thread), which imports the zip once untimed
(the detection pool's spawn) and then `--repeats` times, timed. Per import it records, relative to the
import's start (s):

* `steps`: each progress step (the text before its ':'), its wall seconds and the CPU seconds of the process
  (every thread) and of its detection workers (their /proc stat) while it was the current step;
* `calls`: wall and thread CPU seconds of the import's stages, each call timed on the thread that runs it —
  the per-location solves, the joint model (its solve and its jackknife), the re-posing and σ(ΔY) under it,
  the registrations, storing — with when the first started and the last ended;
* `last_detection_s`: when the last detection came in, and `tail_cpu_s`: the calls' CPU after it (the part
  of the import that cannot overlap detection), by stage.

* `detection_workers`: the seconds the detection workers spent outside a task between the import's start and
  the last detection, summed over the workers (each task's span written by the worker to a scratch file);
* `full_collections`: every generation-2 garbage collection, when, how long and in which step.

* `sched`: run and runqueue-wait seconds of the process's live threads and of the workers (schedstat), and the
  idle seconds of the child's CPUs before the first submit, to the last submit, to the last detection and after
  it (/proc/stat every 20 ms: machine-wide, so only an otherwise idle machine's figures say where the import
  leaves a core idle); per worker, between its tasks, the seconds on a CPU, runnable and asleep (waiting for
  its next task from the parent).

Prints one JSON document (the medians over the repeats, and every import's figures) and the machine's
1-minute load. VANTAGE_PHASES_EXTRA_QUEUED=N (an experiment) makes the pool's call queue N tasks deeper than
one a worker (`concurrent.futures`' own is 1). The default zip is
benchmark 2's (13 locations × 8 stops, 1280×960), rendered once under bench/out. Frames and units: seconds of wall
time (perf_counter) and CPU time. The instruments cost the 1-core child more than the 2-core one (the sampler
shares its core): compare the sides' figures with `bench.run --only 2`, not with these.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
_TICK = os.sysconf("SC_CLK_TCK")


def _children_cpu_s() -> float:
    """CPU seconds (user + system) of this process's live child processes (the detection workers)."""
    total = 0.0
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            kids = (task / "children").read_text().split()
        except OSError:
            continue
        for pid in kids:
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            total += (int(fields[11]) + int(fields[12])) / _TICK
    return total


class Recorder:
    """Timed calls (name, thread CPU s, wall start / end s from the import's start) and progress steps."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        """Start a new import's record."""
        self.t0 = time.perf_counter()
        self.c0 = time.process_time()
        self.k0 = _children_cpu_s()
        self.calls: list[tuple[str, float, float, float]] = []
        self.marks: list[tuple[str, float, float, float]] = [("start", 0.0, 0.0, 0.0)]
        self.last_detection = 0.0
        self.submits: list[float] = []  # perf_counter s of each detection task's submit
        self.gc: list[tuple[int, float, float]] = []  # (generation, start s, seconds) of each collection
        self._gc_start = 0.0

    def on_gc(self, phase: str, info: dict[str, int]) -> None:
        """`gc.callbacks` hook: every collection of generation 2 with when and how long (wall s)."""
        if info["generation"] != 2:
            return
        if phase == "start":
            self._gc_start = self.now()
        else:
            self.gc.append((2, round(self._gc_start, 3), round(self.now() - self._gc_start, 4)))

    def now(self) -> float:
        return time.perf_counter() - self.t0

    def progress(self, fraction: float, message: str, *args: object, **kwargs: object) -> None:
        step = message.split(":")[0]
        if step.startswith("registering"):
            step = "registering"
        elif step.startswith("frame-processing"):
            step = "frame-processing study"
        if step != self.marks[-1][0]:
            self.marks.append((step, self.now(), time.process_time() - self.c0, _children_cpu_s() - self.k0))

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            w0, c0 = self.now(), time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                with self._lock:
                    self.calls.append((name, time.thread_time() - c0, w0, self.now()))
        return timed

    def summary(self, wall: float, cpu: float) -> dict[str, Any]:
        marks = [*self.marks, ("end", wall, cpu, _children_cpu_s() - self.k0)]
        steps: dict[str, dict[str, float]] = {}
        for (name, w, c, k), (_, w2, c2, k2) in zip(marks, marks[1:], strict=False):
            s = steps.setdefault(name, {"wall_s": 0.0, "cpu_s": 0.0, "worker_cpu_s": 0.0})
            s["wall_s"] += w2 - w
            s["cpu_s"] += c2 - c
            s["worker_cpu_s"] += k2 - k
        calls: dict[str, dict[str, float]] = {}
        tail: dict[str, float] = {}
        for name, c, w0, w1 in self.calls:
            e = calls.setdefault(name, {"n": 0, "cpu_s": 0.0, "wall_s": 0.0, "first_start_s": w0, "last_end_s": w1})
            e["n"] += 1
            e["cpu_s"] += c
            e["wall_s"] += w1 - w0
            e["first_start_s"], e["last_end_s"] = min(e["first_start_s"], w0), max(e["last_end_s"], w1)
            if w1 > self.last_detection:  # the share after the last detection, pro rata of its wall
                share = (w1 - max(w0, self.last_detection)) / max(w1 - w0, 1e-9)
                tail[name] = tail.get(name, 0.0) + c * share
        r = {k: {kk: round(vv, 4) for kk, vv in v.items()} for k, v in steps.items()}
        return {"wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "worker_cpu_s": round(marks[-1][3], 3),
                "last_detection_s": round(self.last_detection, 3), "tail_wall_s": round(wall - self.last_detection, 3),
                "steps": r, "calls": {k: {kk: round(vv, 4) for kk, vv in v.items()} for k, v in calls.items()},
                "tail_cpu_s": {k: round(v, 4) for k, v in tail.items()},
                "full_collections": [{"start_s": a, "seconds": b, "step": self.step_at(a)} for _, a, b in self.gc]}

    def step_at(self, t: float) -> str:
        """The progress step current at `t` s from the import's start."""
        return [name for name, w, _, _ in self.marks if w <= t][-1]


#: Where the detection workers append "pid start end run0 wait0 run1 wait1" per task: perf_counter s (the
#: system-wide monotonic clock) and the worker thread's schedstat at the task's start and end (s on a CPU, s
#: runnable waiting for one).
#: On tmpfs where there is one (a write to a journalled file system can sleep under other processes' I/O), one
#: file per child (`child` names it in the environment, which its workers inherit).
def _spans() -> Path:
    name = os.environ.get("VANTAGE_PHASES_SPANS")
    if name:
        return Path(name)
    tmp = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
    return Path(tmp) / f"vantage-phases-spans-{os.getpid()}.txt"


def timed_detect_task(*args: Any) -> Any:
    """`detection_pool.detect_task` in a worker, its span appended to `_spans()` (when the worker waited)."""
    from vantage.services import detection_pool

    stat = Path("/proc/thread-self/schedstat")  # its run time is stale for a running thread: thread_time is not
    s0 = [time.thread_time_ns(), *stat.read_text().split()[1:]]
    t0 = time.perf_counter()
    try:
        return detection_pool.detect_task(*args)
    finally:
        t1 = time.perf_counter()
        s1 = [time.thread_time_ns(), *stat.read_text().split()[1:]]
        with _spans().open("a") as f:
            f.write(f"{os.getpid()} {t0} {t1} {int(s0[0]) / 1e9} {int(s0[1]) / 1e9} {int(s1[0]) / 1e9} "
                    f"{int(s1[1]) / 1e9}\n")


def worker_gaps(t0: float, last: float, submits: list[float] | None = None) -> dict[str, Any]:
    """From `_spans()` (then emptied): per worker the seconds it was not in a task between the import's start
    `t0` and the last detection `last` (perf_counter s), summed over the workers, and the tasks' seconds;
    that idle time split into before each worker's first task (`idle_start_s`), between its tasks
    (`idle_between_s`: of it `idle_no_task_s` while no submitted task was waiting — the images were not yet
    unpacked, `submits` the perf_counter s of each submit) and after its last one (`idle_end_s`); and the
    seconds with both workers in a task (`both_busy_s`) against the span of the tasks."""
    if not _spans().exists():
        return {}
    spans: dict[str, list[tuple[float, float]]] = {}
    sched: dict[str, list[tuple[float, float, float, float]]] = {}
    for line in _spans().read_text().splitlines():
        pid, a, b, *rw = line.split()
        spans.setdefault(pid, []).append((float(a), float(b)))
        sched.setdefault(pid, []).append(tuple(float(x) for x in rw))  # type: ignore[arg-type]
    _spans().unlink()
    # between two tasks of a worker: on a CPU (its own overhead), runnable but off a CPU (other load), asleep
    # (waiting for its next task on the pipe); the sleep split at the last submit (before it the tasks come in
    # as the zip is unpacked)
    gap_run = gap_wait = task_wait = asleep_early = 0.0
    last_submit = max(submits) if submits else 0.0
    for pid, ss in sched.items():
        ss.sort()
        task_wait += sum(w1 - w0 for _, w0, _, w1 in ss)
        sp = sorted(spans[pid])
        for k, ((_, _, r1, w1), (r2, w2, _, _)) in enumerate(zip(ss, ss[1:], strict=False)):
            gap_run, gap_wait = gap_run + r2 - r1, gap_wait + w2 - w1
            if sp[k + 1][0] <= last_submit:
                asleep_early += max(0.0, sp[k + 1][0] - sp[k][1]) - (r2 - r1) - (w2 - w1)
    idle = busy = start = between = end = 0.0
    edges: list[tuple[float, int]] = []
    starts = sorted(a for ss in spans.values() for a, _ in ss)
    subs = sorted(submits or [])
    no_task = 0.0
    for ss in spans.values():
        ss.sort()
        busy += sum(b - a for a, b in ss)
        start += ss[0][0] - t0
        for (_, b1), (a2, _) in zip(ss, ss[1:], strict=False):
            between += max(0.0, a2 - b1)
            if subs and a2 > b1:
                # the task it started at a2 was submitted when? idle for want of a task: from b1 to that submit
                k = sum(1 for a in starts if a < a2)  # tasks start in submit order (one FIFO queue)
                if k < len(subs):
                    no_task += max(0.0, min(a2, subs[k]) - b1)
        end += max(0.0, last - ss[-1][1])
        edges += [(a, 1) for a, _ in ss] + [(b, -1) for _, b in ss]
    idle = start + between + end
    edges.sort()
    both = 0.0
    level, prev = 0, t0
    for t, d in edges:
        if level >= 2:
            both += t - prev
        level, prev = level + d, t
    return {"workers": len(spans), "idle_s": round(idle, 4), "in_tasks_s": round(busy, 4),
            "idle_start_s": round(start, 4), "idle_between_s": round(between, 4),
            "idle_no_task_s": round(no_task, 4), "idle_end_s": round(end, 4), "both_busy_s": round(both, 4),
            "tasks_span_s": round(max(b for ss in spans.values() for _, b in ss) - min(starts), 4),
            "between_on_cpu_s": round(gap_run, 4), "between_runnable_s": round(gap_wait, 4),
            "between_asleep_s": round(between - gap_run - gap_wait, 4),
            "between_asleep_to_last_submit_s": round(asleep_early, 4), "in_tasks_runnable_s": round(task_wait, 4),
            "first_submit_s": round(subs[0] - t0, 4) if subs else None,
            "last_submit_s": round(subs[-1] - t0, 4) if subs else None}


def _sched_s(pid: int) -> tuple[float, float]:
    """(s on a CPU, s runnable waiting for one) summed over the threads of `pid` (/proc/PID/task/*/schedstat)."""
    run = wait = 0.0
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return 0.0, 0.0
    for task in tasks:
        try:
            a, b, _ = (task / "schedstat").read_text().split()
        except (OSError, ValueError):
            continue
        run, wait = run + int(a) / 1e9, wait + int(b) / 1e9
    return run, wait


def _children() -> list[int]:
    kids: list[int] = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            continue
    return kids


def _cpu_idle_s() -> float:
    """Idle + iowait seconds of every CPU this process may run on, since boot (/proc/stat)."""
    mine = {f"cpu{c}" for c in os.sched_getaffinity(0)}
    total = 0
    for line in Path("/proc/stat").read_text().splitlines():
        f = line.split()
        if f and f[0] in mine:
            total += int(f[4]) + int(f[5])
    return total / _TICK


class IdleSampler:
    """Every `period` s the idle seconds of this process's CPUs (`_cpu_idle_s`), for `by_phase`: where in an
    import the cores were idle (machine-wide: only meaningful on an otherwise idle machine)."""

    def __init__(self, period: float = 0.02) -> None:
        self.samples: list[tuple[float, float]] = [(time.perf_counter(), _cpu_idle_s())]
        self._stop = threading.Event()
        self._period = period
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            self.samples.append((time.perf_counter(), _cpu_idle_s()))

    def by_phase(self, t0: float, marks: dict[str, float]) -> dict[str, float]:
        """Idle core-seconds from `t0` to each of `marks` (name → s after t0, ascending) and after the last."""
        self._stop.set()
        self._thread.join()
        self.samples.append((time.perf_counter(), _cpu_idle_s()))
        out: dict[str, float] = {}
        prev_name, prev_idle = "before", self.samples[0][1]
        names = sorted(marks.items(), key=lambda kv: kv[1])
        for name, at in names:
            idle = next((i for t, i in self.samples if t - t0 >= at), self.samples[-1][1])
            out[f"to {name}"] = round(idle - prev_idle, 3)
            prev_name, prev_idle = name, idle
        out[f"after {prev_name}"] = round(self.samples[-1][1] - prev_idle, 3)
        return out


class Sched:
    """Run and runqueue-wait seconds of this process's threads and of its children over an import, and the
    idle seconds of its CPUs (machine-wide: any other load fills them)."""

    def __init__(self) -> None:
        self.kids = _children()
        self.me0 = _sched_s(os.getpid())
        self.kids0 = [_sched_s(k) for k in self.kids]
        self.idle0 = _cpu_idle_s()

    def done(self) -> dict[str, float]:
        me = _sched_s(os.getpid())
        kids = [_sched_s(k) for k in self.kids]
        return {"process_run_s": round(me[0] - self.me0[0], 4), "process_wait_s": round(me[1] - self.me0[1], 4),
                "workers_run_s": round(sum(k[0] - k0[0] for k, k0 in zip(kids, self.kids0, strict=True)), 4),
                "workers_wait_s": round(sum(k[1] - k0[1] for k, k0 in zip(kids, self.kids0, strict=True)), 4),
                "cpus_idle_s": round(_cpu_idle_s() - self.idle0, 3)}


def _instrument(rec: Recorder) -> None:
    """Wrap the import's stages (module attributes the import looks up when it calls them) with `rec`."""
    from vantage.core import intrinsics as core_intr
    from vantage.core import resampling
    from vantage.services import analysis, archive, detection_pool, import_run, intrinsics
    from vantage.store import files

    pipeline_analyse = importlib.import_module("vantage.services.pipeline.analyse")  # the package exports the function

    detect_many = analysis.detect_many

    def detect(*args: Any, **kwargs: Any) -> Any:
        inner = kwargs.get("on_result")

        def on_result(key: Any, det: Any) -> None:
            rec.last_detection = rec.now()
            if inner is not None:
                inner(key, det)
        return detect_many(*args, **{**kwargs, "on_result": on_result})

    analysis.detect_many = detect  # type: ignore[assignment]
    make_pool = detection_pool.pool

    class _Timed:
        def __init__(self, executor: Any) -> None:
            self._executor = executor

        def submit(self, *args: Any, **kwargs: Any) -> Any:
            rec.submits.append(time.perf_counter())
            return self._executor.submit(*args, **kwargs)

    detection_pool.pool = lambda workers: _Timed(make_pool(workers))  # type: ignore[assignment]
    detection_pool.detect_task = timed_detect_task  # type: ignore[assignment]
    for mod, name, label in [
        (import_run, "_solve_location", "own solve"),
        (analysis, "calibrate", "own solve: calibrate"),
        (resampling, "resample_calibration", "jackknife (own and joint)"),
        (intrinsics, "joint_model_of", "joint model (solve + jackknife)"),
        (core_intr, "joint_calibrate", "joint model: solve"),
        (intrinsics, "_under_mode", "re-posing + σ(ΔY)"),
        (intrinsics, "_delta_y_sigma", "σ(ΔY)"),
        (intrinsics, "used_views", "used_views"),
        (pipeline_analyse, "calibrate", "intrinsics phase"),
        (pipeline_analyse, "measure", "registration"),
        (import_run, "persist_plan", "storing (rows)"),
        (detection_pool, "detect_image_file", "detection (in this process)"),
        (archive.ZipExtraction, "_run", "unzip threads"),
        (files.StagedFiles, "_prepare", "hash + fsync"),
    ]:
        setattr(mod, name, rec.wrap(label, getattr(mod, name)))


def child(workers: int, zip_path: Path, repeats: int, root: Path) -> None:
    """In a process pinned to one core per worker: one untimed import, then `repeats` timed ones (JSON out)."""
    from bench.import_child import cores_for

    os.sched_setaffinity(0, set(cores_for(workers)))
    os.environ["VANTAGE_PHASES_SPANS"] = str(_spans())  # this process's file, for its workers too
    import cv2

    cv2.setNumThreads(1)
    from bench.fixtures import data_dir
    from vantage.services import detection_pool, importer
    from vantage.store.db import make_engine, make_session_factory

    extra = os.environ.get("VANTAGE_PHASES_EXTRA_QUEUED")
    if extra:  # an experiment: the pool's call queue deeper than max_workers + 1
        import concurrent.futures.process

        setattr(concurrent.futures.process, "EXTRA_QUEUED_CALLS", int(extra))  # noqa: B010 (typeshed: Final)
    out = []
    rec = Recorder()
    _instrument(rec)
    import gc

    gc.callbacks.append(rec.on_gc)
    detection_pool.hold()
    try:
        for r in range(repeats + 1):
            settings = data_dir(root, f"phases-w{workers}", workers)
            engine = make_engine(settings.resolved_database_url)
            factory = make_session_factory(engine)
            upload = importer.new_upload_path(settings)
            shutil.copyfile(zip_path, upload)
            rec.reset()
            sched = Sched()
            sampler = IdleSampler()
            t0, c0 = time.perf_counter(), time.process_time()
            with factory() as db, db.begin():
                ticket = importer.start_import(db, settings, upload)
            importer.run_import(factory, settings, ticket, rec.progress)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            scheduled = sched.done()
            subs = [t - rec.t0 for t in rec.submits] or [0.0]
            scheduled.update(sampler.by_phase(rec.t0, {"first submit": subs[0], "last submit": subs[-1],
                                                        "last detection": rec.last_detection}))
            gaps = worker_gaps(rec.t0, rec.t0 + rec.last_detection, rec.submits)
            if r:
                out.append({**rec.summary(wall, cpu), "detection_workers": gaps, "sched": scheduled,
                            "load_1min": os.getloadavg()[0]})
            engine.dispose()
            shutil.rmtree(settings.data_dir, ignore_errors=True)
    finally:
        detection_pool.release()
    print(json.dumps(out))


def _median_of(runs: list[dict[str, Any]], *path: str) -> float:
    vals = []
    for r in runs:
        v: Any = r
        for p in path:
            v = v.get(p, {}) if isinstance(v, dict) else {}
        if isinstance(v, int | float):
            vals.append(float(v))
    return round(statistics.median(vals), 4) if vals else 0.0


def medians(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per figure of `Recorder.summary`, its median over `runs`."""
    steps = {s for r in runs for s in r["steps"]}
    calls = {c for r in runs for c in r["calls"]}
    tail = {c for r in runs for c in r["tail_cpu_s"]}
    return {
        **{k: _median_of(runs, k) for k in ("wall_s", "cpu_s", "worker_cpu_s", "last_detection_s", "tail_wall_s")},
        "steps": {s: {k: _median_of(runs, "steps", s, k) for k in ("wall_s", "cpu_s", "worker_cpu_s")} for s in steps},
        "calls": {c: {k: _median_of(runs, "calls", c, k) for k in ("n", "cpu_s", "wall_s", "first_start_s",
                                                                      "last_end_s")} for c in calls},
        "tail_cpu_s": {c: _median_of(runs, "tail_cpu_s", c) for c in tail},
        **{group: {k: _median_of(runs, group, k) for k in {k for r in runs for k in r.get(group, {})}}
           for group in ("detection_workers", "sched")},
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.import_phases", description=__doc__.split("\n")[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--zip", type=Path, default=None)
    parser.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    root = BENCH_DIR / "out"
    if args.zip is None:
        from bench.fixtures import simulated

        _, args.zip = simulated(root, "import-13x8-None", locations=13, stops=8)
    if args.child is not None:
        child(args.child, args.zip, args.repeats, root)
        return
    from bench.import_child import pinned_env

    doc: dict[str, Any] = {"zip": str(args.zip), "load_1min_before": os.getloadavg()[0]}
    for w in args.workers:
        proc = subprocess.run([sys.executable, "-m", "bench.import_phases", "--child", str(w), "--repeats",
                               str(args.repeats), "--zip", str(args.zip)], cwd=BENCH_DIR.parent, env=pinned_env(),
                              stdout=subprocess.PIPE, text=True, check=True)
        runs = json.loads(proc.stdout.strip().splitlines()[-1])
        doc[f"w{w}"] = {"median": medians(runs), "runs": runs}
    doc["load_1min_after"] = os.getloadavg()[0]
    print(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
