"""Benchmark 13: 8 simulated imports through 2 `vantage worker` processes vs 1 (VANTAGE_QUEUE=procrastinate).

    python -m bench.queue_workers                     # needs PostgreSQL: VANTAGE_BENCH_DATABASE_URL, else .ci/postgres
    make bench-queue                                  # the same, with .ci/postgres started first

Not part of `bench.run` (whose eight run on SQLite and in the test suite's quick run): this one needs a
PostgreSQL server. Each round gets a fresh database and data folder: the workers are started and
registered with the queue first (untimed), then the 8 imports are queued in one transaction; the time
runs from that commit to the last job's `finished_at` (database clock). Each worker runs one job at a
time with VANTAGE_WORKERS=1 (detection in its own process) and is confined to one core of its own: CPU
affinity set before it starts (its threads inherit it), one OpenBLAS/OpenMP/OpenCV thread in its
environment (`bench.import_child.pinned_env`). So one worker uses one core and two use two, and the ratio
measures the queue's scaling rather than how many cores one unpinned worker's threads already fill.
Rounds alternate which side goes first; the figure is the median of the per-round throughput ratios
(2 workers / 1 worker). The row is merged into bench/results.json as id 13.

What the queue itself adds to the timed span is reported too (`queue_gaps_s`): per worker, the time from
the commit to its first job's start plus the gaps between the end of one of its jobs (`finished_at`, set
when its commit begins) and the start of its next (`started_at`) — the commit, the clean-up, fetching
the next task and taking the job.

With VANTAGE_BENCH_PROFILE=DIR each worker runs through `python -m bench.queue_workers --profiled-worker`: the
same `vantage worker`, with every job's thread under cProfile (one `.prof` per job in DIR, named by worker
process and job number) and each job's wall, thread-CPU and process-CPU seconds in DIR/jobs-PID.jsonl; the
run then prints the first job's and the later jobs' figures per worker (`profile_summary`). The timed figures
of such a run are not the row's (the profiler's own cost).
"""

from __future__ import annotations

import argparse
import functools
import io
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import create_engine, func, select, text
from sqlalchemy.engine import make_url

from bench.common import result, summary, table
from bench.import_child import cores_for, pinned_env
from bench.run import BENCH_DIR, RESULTS, LoadSampler, machine

REPO = BENCH_DIR.parent
IMPORTS = 8
#: Set to a folder: profile every job of every worker into it (module docstring).
PROFILE_ENV = "VANTAGE_BENCH_PROFILE"


def server_url() -> str:
    """A PostgreSQL server URL (any database the role may connect to and create databases from)."""
    url = os.environ.get("VANTAGE_BENCH_DATABASE_URL") or os.environ.get("VANTAGE_TEST_DATABASE_URL")
    if url:
        return url
    return subprocess.run(["bash", str(REPO / ".ci" / "postgres")], check=True, capture_output=True,
                          text=True).stdout.strip()


@contextmanager
def fresh_database(server: str) -> Iterator[str]:
    name = f"vantage_bench_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        yield make_url(server).set(database=name).render_as_string(hide_password=False)
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


def one_round(server: str, zip_path: Path, workers: int, root: Path) -> dict[str, float]:
    """Seconds from queueing `IMPORTS` imports of `zip_path` to the last one done, on `workers` workers."""
    from vantage.jobs.contrib import procrastinate as queue
    from vantage.services import importer
    from vantage.settings import Settings
    from vantage.store import migrate
    from vantage.store.db import make_engine, make_session_factory
    from vantage.store.models import Job, JobStatus

    data = Path(tempfile.mkdtemp(prefix=f"queue-w{workers}-", dir=root))
    with fresh_database(server) as url:
        settings = Settings(data_dir=data, database_url=url, queue="procrastinate", workers=1)
        migrate.upgrade(url)
        engine = make_engine(url)
        factory = make_session_factory(engine)
        queue.claim_store(factory, data)
        env = pinned_env({**os.environ, "VANTAGE_DATA_DIR": str(data), "VANTAGE_DATABASE_URL": url,
                          "VANTAGE_QUEUE": "procrastinate", "VANTAGE_WORKERS": "1"})
        cores = cores_for(workers)
        logs = [open(data / f"worker{k}.log", "wb") for k in range(workers)]  # noqa: SIM115 (closed below)
        # each worker process on its own core (set before it runs anything: its threads inherit it)
        command = ["-m", "bench.queue_workers", "--profiled-worker"] if os.environ.get(PROFILE_ENV) else [
            "-m", "vantage.cli.main", "worker"]
        procs = [subprocess.Popen([sys.executable, *command], env=env, cwd=REPO,
                                  stdout=subprocess.DEVNULL, stderr=log, start_new_session=True,
                                  preexec_fn=functools.partial(os.sched_setaffinity, 0, {cores[k % len(cores)]}))
                 for k, log in enumerate(logs)]
        try:
            deadline = time.monotonic() + 120
            with engine.connect() as conn:
                while conn.execute(text("SELECT count(*) FROM procrastinate_workers")).scalar() < workers:
                    if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                        raise RuntimeError(f"workers did not start: {(data / 'worker0.log').read_text()[-2000:]}")
                    conn.rollback()
                    time.sleep(0.1)
            uploads = []
            for _ in range(IMPORTS):
                upload = importer.new_upload_path(settings)
                shutil.copyfile(zip_path, upload)
                uploads.append(upload)
            with factory() as db, db.begin():  # all 8 become visible to the workers at this commit
                job_ids = []
                for upload in uploads:
                    ticket = importer.start_import(db, settings, upload)
                    queue.enqueue(db, ticket.job_id, upload)
                    job_ids.append(ticket.job_id)
                t0 = db.execute(text("SELECT clock_timestamp()")).scalar()
            deadline = time.monotonic() + 1800
            while True:
                with factory() as db:
                    jobs = db.scalars(select(Job).where(Job.id.in_(job_ids))).all()
                    if all(j.status in (JobStatus.DONE, JobStatus.FAILED) for j in jobs):
                        failed = [j.error for j in jobs if j.status == JobStatus.FAILED]
                        if failed:
                            raise RuntimeError(f"imports failed: {failed}")
                        t1 = db.scalar(select(func.max(Job.finished_at)).where(Job.id.in_(job_ids)))
                        used = {j.worker for j in jobs}
                        gaps = _queue_gaps(t0, jobs)
                        break
                if time.monotonic() > deadline:
                    raise RuntimeError("imports did not finish in 30 min")
                time.sleep(0.2)
            cpu_s = sum(_cpu_seconds(p.pid) for p in procs)
        finally:
            for p in procs:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGTERM)
            for p, log in zip(procs, logs, strict=True):
                p.wait(timeout=120)
                log.close()
            engine.dispose()
    shutil.rmtree(data, ignore_errors=True)
    seconds = (t1 - t0).total_seconds()
    return {"seconds": seconds, "imports_per_s": IMPORTS / seconds, "workers_used": len(used), "cpu_s": cpu_s,
            "queue_gaps_s": gaps}


def _queue_gaps(t0: Any, jobs: list[Any]) -> float:
    """Seconds the workers were not running a job within the timed span, summed over workers: from `t0`
    to each worker's first `started_at`, and from each `finished_at` to that worker's next `started_at`."""
    by_worker: dict[str, list[Any]] = {}
    for j in jobs:
        by_worker.setdefault(j.worker, []).append(j)
    total = 0.0
    for mine in by_worker.values():
        mine.sort(key=lambda j: j.started_at)
        total += (mine[0].started_at - t0).total_seconds()
        total += sum((b.started_at - a.finished_at).total_seconds() for a, b in itertools.pairwise(mine))
    return total


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process and its waited-for children, from /proc (its whole life:
    the start-up before the timed span is included, ≈ 1–2 s)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(f) for f in fields[11:15]) / os.sysconf("SC_CLK_TCK")


def run(rounds: int, locations: int, stops: int, out: Path) -> dict[str, Any]:
    from bench.fixtures import simulated

    root = BENCH_DIR / "out"
    root.mkdir(parents=True, exist_ok=True)
    _, zip_path = simulated(root, f"queue-l{locations}-s{stops}", locations=locations, stops=stops)
    server = server_url()
    load = LoadSampler()
    one_s, two_s, used, cpu1, cpu2, gaps1, gaps2 = [], [], [], [], [], [], []
    for r in range(rounds):
        order = (1, 2) if r % 2 == 0 else (2, 1)
        for workers in order:
            got = one_round(server, zip_path, workers, root)
            (one_s if workers == 1 else two_s).append(got["seconds"])
            (cpu1 if workers == 1 else cpu2).append(got["cpu_s"])
            (gaps1 if workers == 1 else gaps2).append(got["queue_gaps_s"])
            if workers == 2:
                used.append(got["workers_used"])
            print(f"round {r + 1}, {workers} worker(s): {got['seconds']:.2f} s, {got['imports_per_s']:.2f} imports/s, "
                  f"worker CPU {got['cpu_s']:.1f} s, workers idle between jobs {got['queue_gaps_s']:.2f} s", flush=True)
    ratios = [a / b for a, b in zip(one_s, two_s, strict=True)]
    spread = summary(ratios)
    entry = result(13, f"{IMPORTS} simulated imports ({locations}×{stops} images 1280×960) through 2 worker "
                   "processes, one core each (procrastinate, PostgreSQL)", spread["median"], "× throughput", ">= 1.8",
                   f"the same through 1 worker process, median {summary(one_s)['median']:.1f} s",
                   rounds, spread, one_worker_s=summary(one_s), two_workers_s=summary(two_s),
                   one_worker_cpu_s=summary(cpu1), two_workers_cpu_s=summary(cpu2),
                   one_worker_cores_busy=summary([c / w for c, w in zip(cpu1, one_s, strict=True)]),
                   one_worker_queue_gaps_s=summary(gaps1), two_workers_queue_gaps_s=summary(gaps2),
                   workers_used_with_two=used, cores={"one_worker": cores_for(1), "two_workers": cores_for(2)},
                   load_1min=load.stop(), machine=machine())
    doc = json.loads(out.read_text()) if out.exists() else {"results": []}
    # (An earlier version wrote this row as id 9, which is the filter study's: that row goes too.)
    doc["results"] = sorted([r for r in doc.get("results", []) if r["id"] != 13 and not (
        r["id"] == 9 and "worker processes (procrastinate" in r["name"])] + [entry], key=lambda r: r["id"])
    out.write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
    return entry


def profiled_worker(out: Path) -> None:
    """`vantage worker` with each job's thread profiled (cProfile) into `out`: one `.prof` per job, and a JSON
    line per job in `jobs-PID.jsonl` (wall s, CPU s of the job's thread, CPU s of the process over the job)."""
    import cProfile

    from vantage.cli.worker import worker
    from vantage.jobs.contrib import procrastinate as queue

    out.mkdir(parents=True, exist_ok=True)
    execute = queue.WorkerRuntime.execute
    count = itertools.count(1)

    def profiled(self: queue.WorkerRuntime, job_id: str, attempt: int) -> None:
        n = next(count)
        prof = cProfile.Profile()
        t0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
        prof.enable()
        try:
            execute(self, job_id, attempt)
        finally:
            prof.disable()
            wall, cpu, proc = time.perf_counter() - t0, time.thread_time() - c0, time.process_time() - p0
            prof.dump_stats(out / f"worker-{os.getpid()}-job{n}.prof")
            with open(out / f"jobs-{os.getpid()}.jsonl", "a") as f:
                f.write(json.dumps({"job": n, "wall_s": wall, "thread_cpu_s": cpu, "process_cpu_s": proc}) + "\n")

    queue.WorkerRuntime.execute = profiled  # type: ignore[method-assign]
    worker.main(args=[], standalone_mode=True)


def profile_summary(folder: Path, top: int = 25) -> str:
    """Per worker process of a profiled run: its first job's and its later jobs' median wall / thread-CPU /
    process-CPU seconds, then the `top` functions by own time of the later jobs and of the first job apart."""
    import pstats
    import statistics

    lines = []
    firsts: list[str] = []
    laters: list[str] = []
    for log in sorted(folder.glob("jobs-*.jsonl")):
        jobs = [json.loads(line) for line in log.read_text().splitlines()]
        for j in jobs:
            (firsts if j["job"] == 1 else laters).append(log.stem.split("-")[1] + f"-job{j['job']}")
        fmt = ", ".join(f"job {j['job']} {j['wall_s']:.2f} / {j['thread_cpu_s']:.2f} / {j['process_cpu_s']:.2f}"
                        for j in jobs)
        med = [statistics.median(j[k] for j in jobs[1:]) for k in ("wall_s", "thread_cpu_s", "process_cpu_s")] \
            if len(jobs) > 1 else []
        lines.append(f"{log.stem}: wall / thread CPU / process CPU s: {fmt}"
                     + (f"; later jobs' median {med[0]:.2f} / {med[1]:.2f} / {med[2]:.2f}" if med else ""))
    for name, keys in (("later jobs", laters), ("first jobs", firsts)):
        files = [str(folder / f"worker-{k}.prof") for k in keys if (folder / f"worker-{k}.prof").exists()]
        if not files:
            continue
        buf = io.StringIO()
        stats = pstats.Stats(*files, stream=buf)
        stats.sort_stats("tottime").print_stats(top)
        stats.sort_stats("cumulative").print_stats(top)
        lines.append(f"--- {name} ({len(files)}), summed ---\n" + buf.getvalue())
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    if argv is None and sys.argv[1:2] == ["--profiled-worker"]:
        profiled_worker(Path(os.environ[PROFILE_ENV]))
        return
    parser = argparse.ArgumentParser(prog="python -m bench.queue_workers", description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds of each side (default 3)")
    parser.add_argument("--locations", type=int, default=3)
    parser.add_argument("--stops", type=int, default=8)
    parser.add_argument("--out", type=Path, default=RESULTS, help="results.json to merge the row into")
    args = parser.parse_args(argv)
    entry = run(args.rounds, args.locations, args.stops, args.out)
    print()
    print(table([entry]))
    print(f"\n1-min load during the run {entry['details']['load_1min']}")
    if os.environ.get(PROFILE_ENV):
        print(profile_summary(Path(os.environ[PROFILE_ENV])))


if __name__ == "__main__":
    main()
