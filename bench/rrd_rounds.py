"""Benchmark 6 taken apart round by round: `python -m bench.rrd_rounds [--rounds N] [--locations L] [--views V]`.

Builds the benchmark's stored session, then times the candidate (the route's .rrd) and the bare baseline
alternately, as `bench.common.interleave` does, and prints per round and per side what the ratio of a round is
made of: wall seconds, CPU seconds of the process (every thread: rerun's batcher and encoder included) and of
the calling thread, the cyclic garbage collector's passes and seconds per generation (`gc.callbacks`), context
switches (voluntary: waiting; involuntary: preempted, i.e. the machine's load), page faults, bytes read from the
disk (page-cache misses), and the 1-minute load. Information for bench/README.md paragraph 6; no figure of it goes
into `results.json`.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


def _disk_read_bytes() -> int:
    """Bytes this process made the kernel read from a block device (/proc/self/io read_bytes; 0 if absent)."""
    try:
        with open("/proc/self/io") as f:
            for line in f:
                if line.startswith("read_bytes:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


@dataclass
class Side:
    """What one timed call cost (seconds, counts)."""

    wall_s: float = 0.0
    cpu_s: float = 0.0  # process CPU, every thread
    thread_cpu_s: float = 0.0  # the calling thread only
    gc_s: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # seconds in the collector, per generation
    gc_n: list[int] = field(default_factory=lambda: [0, 0, 0])  # passes per generation
    involuntary_cs: int = 0
    voluntary_cs: int = 0
    minor_faults: int = 0
    disk_read_bytes: int = 0
    load_1m: float = 0.0


class _GcClock:
    """Seconds and passes of the cyclic collector per generation while `side` is set (a `gc.callbacks` entry)."""

    def __init__(self) -> None:
        self.side: Side | None = None
        self._t0 = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if self.side is None:
            return
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            g = int(info["generation"])
            self.side.gc_s[g] += time.perf_counter() - self._t0
            self.side.gc_n[g] += 1


def measure(fn: Callable[[], Any], clock: _GcClock) -> Side:
    """Run `fn` once and say what it cost (`Side`)."""
    side = Side(load_1m=os.getloadavg()[0])
    r0, io0 = resource.getrusage(resource.RUSAGE_SELF), _disk_read_bytes()
    c0, t0, w0 = time.process_time(), time.thread_time(), time.perf_counter()
    clock.side = side
    try:
        fn()
    finally:
        clock.side = None
    side.wall_s = time.perf_counter() - w0
    side.cpu_s, side.thread_cpu_s = time.process_time() - c0, time.thread_time() - t0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    side.involuntary_cs, side.voluntary_cs = r1.ru_nivcsw - r0.ru_nivcsw, r1.ru_nvcsw - r0.ru_nvcsw
    side.minor_faults, side.disk_read_bytes = r1.ru_minflt - r0.ru_minflt, _disk_read_bytes() - io0
    return side


def rounds(candidate: Callable[[], Any], baseline: Callable[[], Any], n: int, warmup: int = 1
           ) -> list[tuple[Side, Side]]:
    """(candidate, baseline) per round, the order swapped every round after `warmup` untimed rounds, as
    `bench.common.interleave` times them."""
    clock = _GcClock()
    gc.callbacks.append(clock)
    try:
        for _ in range(warmup):
            candidate()
            baseline()
        out = []
        for r in range(n):
            if r % 2 == 0:
                c = measure(candidate, clock)
                b = measure(baseline, clock)
            else:
                b = measure(baseline, clock)
                c = measure(candidate, clock)
            out.append((c, b))
        return out
    finally:
        gc.callbacks.remove(clock)


def round_details(pairs: list[tuple[Side, Side]]) -> list[dict[str, float]]:
    """Per round, for `results.json`: the wall and CPU ratios, and each side's CPU ms, collector ms and page
    faults (c_: the candidate, b_: the baseline)."""
    return [{"wall_ratio": round(c.wall_s / b.wall_s, 3), "cpu_ratio": round(c.cpu_s / b.cpu_s, 3),
             "c_cpu_ms": round(c.cpu_s * 1e3, 1), "b_cpu_ms": round(b.cpu_s * 1e3, 1),
             "c_gc_ms": round(sum(c.gc_s) * 1e3, 1), "b_gc_ms": round(sum(b.gc_s) * 1e3, 1),
             "c_faults": c.minor_faults, "b_faults": b.minor_faults, "load_1m": c.load_1m} for c, b in pairs]


def print_rounds(pairs: list[tuple[Side, Side]]) -> None:
    """One line per round: the wall and CPU ratios, then each side's wall, CPU, gc and preemptions."""
    print(f"{'rnd':>3} {'wall×':>6} {'cpu×':>6} | {'c wall':>7} {'c cpu':>6} {'c thr':>6} {'c gc':>6} {'c gc2':>5} "
          f"{'c ics':>5} {'c MB rd':>7} | {'b wall':>7} {'b cpu':>6} {'b thr':>6} {'b gc':>6} {'b gc2':>5} "
          f"{'b ics':>5} | load")
    for i, (c, b) in enumerate(pairs):
        print(f"{i:>3} {c.wall_s / b.wall_s:6.2f} {c.cpu_s / b.cpu_s:6.2f} | {c.wall_s * 1e3:7.1f} "
              f"{c.cpu_s * 1e3:6.1f} {c.thread_cpu_s * 1e3:6.1f} {sum(c.gc_s) * 1e3:6.1f} {c.gc_n[2]:>5} "
              f"{c.involuntary_cs:>5} {c.disk_read_bytes / 1e6:7.2f} | {b.wall_s * 1e3:7.1f} {b.cpu_s * 1e3:6.1f} "
              f"{b.thread_cpu_s * 1e3:6.1f} {sum(b.gc_s) * 1e3:6.1f} {b.gc_n[2]:>5} {b.involuntary_cs:>5} | "
              f"{c.load_1m:.2f}")


def main(argv: list[str] | None = None) -> None:
    from bench.fixtures import data_dir, stored_session
    from bench.run import _bare_arrays, _bare_columns
    from vantage.store.db import make_engine, make_session_factory
    from vantage_viewer.reader import read_session
    from vantage_viewer.recording import session_recording_bytes

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--locations", type=int, default=20)
    parser.add_argument("--views", type=int, default=30)
    parser.add_argument("--json", type=Path, help="also write every round's figures here")
    args = parser.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="rrd-rounds-"))
    try:
        settings = data_dir(root, "recording")
        sid = stored_session(settings, args.locations, args.views)
        engine = make_engine(settings.resolved_database_url)
        factory = make_session_factory(engine)
        with factory() as db:
            session = read_session(db, sid, settings.data_dir)

        def candidate() -> None:
            with factory() as db:
                session_recording_bytes(db, sid, settings.data_dir)

        candidate()  # fills the undistortion cache
        arrays = _bare_arrays(session)
        pairs = rounds(candidate, lambda: _bare_columns(arrays), args.rounds)
        engine.dispose()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print_rounds(pairs)
    if args.json:
        args.json.write_text(json.dumps([{"candidate": asdict(c), "baseline": asdict(b)} for c, b in pairs], indent=1))


if __name__ == "__main__":
    main()
