"""Benchmark 1 taken apart: the import against the bare OpenCV loop, with the analysis the loop does not do
turned off step by step (bench/README.md, paragraph 1).

    uv run --frozen python -m bench.import_parts [--repeats N]

Interleaved rounds (order rotating) on benchmark 1's zip, 1 detection worker, each import into a fresh
migrated data dir (setup untimed): the bare loop (`bench.run.bare_opencv`); the import as benchmark 1 runs
it (session.json without an `analysis` block: intrinsics "shared", VANTAGE_RESAMPLE=20); the same with
VANTAGE_RESAMPLE=0 (no jackknife: σ from the covariance only); and with intrinsics "per_location" as well
(no joint solve: one calibration per location, as the bare loop). Prints the medians and their ratios to
the bare loop, in wall and in CPU seconds of the process (every thread; with one worker detection runs in
it too), and the 1-minute load.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import zipfile
from collections.abc import Callable
from pathlib import Path

from bench.fixtures import data_dir, simulated
from bench.run import BENCH_DIR, FULL, bare_opencv


def _with_analysis(zip_path: Path, analysis: dict[str, str], dest: Path) -> Path:
    """A copy of `zip_path` whose session.json has `analysis`."""
    if dest.exists():
        return dest
    buf = io.BytesIO()
    with zipfile.ZipFile(zip_path) as src, zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as out:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.rsplit("/", 1)[-1] == "session.json":
                data = json.dumps({**json.loads(data), "analysis": analysis}).encode()
            out.writestr(info, data)
    dest.write_bytes(buf.getvalue())
    return dest


def _import(root: Path, zip_path: Path, resample: int) -> tuple[float, float]:
    from bench.fixtures import timed_import

    return timed_import(data_dir(root, "parts", 1).model_copy(update={"resample": resample}), zip_path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.import_parts", description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    root = BENCH_DIR / "out"
    s = FULL
    folder, zip_path = simulated(root, f"import-{s.import_locations}x{s.import_stops}-{s.image_size}",
                                 locations=s.import_locations, stops=s.import_stops, image_size=s.image_size)
    per_location = _with_analysis(zip_path, {"intrinsics": "per_location"}, zip_path.with_name(
        zip_path.stem + "-per-location.zip"))
    runs: dict[str, Callable[[], tuple[float, float]]] = {
        "bare loop": lambda: bare_opencv(folder),
        "import (benchmark 1)": lambda: _import(root, zip_path, 20),
        "resample 0": lambda: _import(root, zip_path, 0),
        "resample 0, per_location": lambda: _import(root, per_location, 0),
    }
    for run in runs.values():
        run()  # warm-up: page cache, lazy imports
    times: dict[str, list[float]] = {k: [] for k in runs}
    cpu: dict[str, list[float]] = {k: [] for k in runs}
    loads = []
    order = list(runs)
    for r in range(args.repeats):
        for name in order[r % len(order):] + order[:r % len(order)]:
            wall, used = runs[name]()
            times[name].append(wall)
            cpu[name].append(used)
            loads.append(os.getloadavg()[0])
    bare, bare_cpu = statistics.median(times["bare loop"]), statistics.median(cpu["bare loop"])
    for name, ts in times.items():
        med, med_cpu = statistics.median(ts), statistics.median(cpu[name])
        print(f"{name:28s} wall {med:6.2f} s ({min(ts):.2f}…{max(ts):.2f}) {med / bare:5.2f} × bare loop;  "
              f"CPU {med_cpu:6.2f} s {med_cpu / bare_cpu:5.2f} ×")
    print(f"1-minute load during the rounds: {min(loads):.1f}…{max(loads):.1f} (median {statistics.median(loads):.1f})")


if __name__ == "__main__":
    main()
