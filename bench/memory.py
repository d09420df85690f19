"""Peak RSS of one import of a rendered session, by import step: benchmark 3's proxy on a zip small enough to
render in seconds (`python -m bench.memory [--locations 1] [--stops 3] [--burst 32] [--repeats 2]`).

Each repeat is one `bench.import_child` process (2 workers) importing the zip rendered once into bench/out
(`bench.fixtures.simulated`; 1 location × 3 stops × (1 + 32) images is 99 PNGs, 45 MiB). Printed per repeat:
the child's peak RSS (MiB), its detection workers' largest, the import's seconds, and for each progress step
the RSS at its first sample and its peak; the last line is the whole result as JSON, with the 1-minute load
before and after. Benchmark 3 itself (`bench.run --only 3`) imports a 2 GiB zip of 16 locations: its peak is
one location's frame-processing study over the base, so this proxy's peak tracks it (bench/README.md, 3).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from bench.fixtures import simulated
from bench.run import BENCH_DIR, QUICK, Context, _import_peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--locations", type=int, default=1)
    ap.add_argument("--stops", type=int, default=3)
    ap.add_argument("--burst", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    root = BENCH_DIR / "out"
    ctx = Context(QUICK, root, quick=False)  # full mode: 2 workers, as benchmark 3
    name = f"rss-{args.locations}x{args.stops}x{args.burst}-None"
    _, zip_path = simulated(root, name, locations=args.locations, stops=args.stops, burst=args.burst)
    load = [os.getloadavg()[0]]
    runs = []
    for _ in range(args.repeats):
        run = _import_peak(ctx, Path(zip_path))
        runs.append(run)
        steps = " | ".join(f"{s['step'].split(' (')[0]} {s['first_mib']}/{s['peak_mib']}" for s in run["rss_by_step"])
        print(f"peak {run['self_mib']} MiB (workers {run['worker_peak_mib']}), {run['import_s']} s: {steps}")
    load.append(os.getloadavg()[0])
    print(json.dumps({"zip": name, "zip_mib": runs[0]["zip_mib"], "peak_mib": [r["self_mib"] for r in runs],
                      "load_1min": load, "runs": runs}))


if __name__ == "__main__":
    main()
