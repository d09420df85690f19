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
import json
import shutil
import tempfile
from dataclasses import asdict
from pathlib import Path

from bench.common import Side, rounds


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
