"""The detection workers' BLAS threads: one import's CPU with the workers started under one BLAS/OpenMP
thread (`jobs.blas.one_thread_environment`, the thread variables unset) against the same import with two
(OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=MKL_NUM_THREADS=2, as the user would set them, which Vantage keeps).

    python -m bench.blas_env [ROUNDS]

Each import runs in a fresh process (`bench.import_child`: the detection pool is spawned there, and its
workers inherit the environment at that moment); its CPU is the child's and its descendants' (the workers,
joined before it exits: `os.wait4`'s rusage), seconds. The two run alternately, the order flipped each round,
the load average (1 min) beside each pair. The job's own numpy work runs with one thread either way
(`one_blas_thread`), so the difference is the workers' only. Prints one JSON line a round and a summary.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.fixtures import simulated
from vantage.jobs.blas import THREAD_VARS


def _import_cpu(zip_path: Path, root: Path, env: dict[str, str]) -> float:
    data = Path(tempfile.mkdtemp(prefix="data-", dir=root))
    proc = subprocess.Popen([sys.executable, "-m", "bench.import_child", str(zip_path), str(data), "2"], env=env,
                            stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"bench.import_child failed ({proc.returncode})")
    return usage.ru_utime + usage.ru_stime


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    root = Path(tempfile.mkdtemp(prefix="blas-env-"))
    _, zip_path = simulated(root, "sim", locations=2, stops=8)
    unset = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env = {"one": unset, "two": {**unset, **dict.fromkeys(THREAD_VARS, "2")}}
    cpu: dict[str, list[float]] = {"one": [], "two": []}
    _import_cpu(zip_path, root, env["one"])  # warm the file cache
    for r in range(rounds):
        for name in (("one", "two") if r % 2 == 0 else ("two", "one")):
            cpu[name].append(_import_cpu(zip_path, root, env[name]))
        print(json.dumps({"round": r, "one_s": cpu["one"][-1], "two_s": cpu["two"][-1],
                          "load_1min": os.getloadavg()[0]}), flush=True)
    ratios = [a / b for a, b in zip(cpu["one"], cpu["two"], strict=True)]
    print(json.dumps({"ratio_one_over_two": {"median": statistics.median(ratios), "min": min(ratios),
                                             "max": max(ratios)},
                      "one_s_median": statistics.median(cpu["one"]), "two_s_median": statistics.median(cpu["two"]),
                      "rounds": rounds}))


if __name__ == "__main__":
    main()
