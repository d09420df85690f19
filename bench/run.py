"""The Vantage benchmarks, one function each; `python -m bench.run [--quick] [--only N]`.

Every figure is a ratio against a baseline timed in the same run, interleaved round by round (see
`bench.common`); row 22's is the exponent of the import's time in the number of images, fitted to each round's
times (`bench.import_growth`). Full mode writes bench/results.json and prints the table; `--quick` runs every benchmark
on tiny inputs in seconds and writes into a temporary folder (the test suite runs it so the code
cannot rot; its figures mean nothing).

Top-level imports stay light: spawned detection workers re-import this module as `__mp_main__`.
"""

from __future__ import annotations

import argparse
import gc
import itertools
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.common import Pairs, interleave, per_call, percentile, result, round_details, rounds, summary, table, timed
from bench.frontend import bench_bytes_before_viewer, bench_cli_startup, bench_page_weight, bench_time_to_headline
from bench.handeye_stage import bench_handeye
from bench.import_child import PinnedImporter
from bench.import_growth import bench_import_growth
from bench.resolve import bench_resolve
from bench.server import Server

BENCH_DIR = Path(__file__).resolve().parent
RESULTS = BENCH_DIR / "results.json"


@dataclass(frozen=True)
class Sizes:
    """Input sizes and repeats of one mode."""

    import_locations: int = 13  # × import_stops images of image_size: 104 images
    import_stops: int = 8
    image_size: tuple[int, int] | None = None  # None = the scenario's 1280×960
    import_repeats: int = 5
    rss_locations: int = 4  # × rss_stops × (1 + rss_burst) images: 1188 PNGs, ≈ 570 MB
    rss_stops: int = 9
    rss_burst: int = 32
    rss_big_locations: int = 16  # × rss_stops × (1 + rss_burst): 4752 PNGs, ≈ 2.1 GiB, rendered in a temp dir
    reg_stops: int = 12
    reg_repeats: int = 15
    reg_svd_calls: int = 500
    sessions: int = 10_000
    requests: int = 200  # per block, each of placements and health
    blocks: int = 3
    rrd_locations: int = 20
    rrd_views: int = 30
    rrd_repeats: int = 5
    avg_frames: int = 32
    avg_shape: tuple[int, int] = (960, 1280)
    avg_repeats: int = 15
    avg_calls: int = 5
    partial_stops: int = 16
    partial_repeats: int = 5
    filt_stops: int = 6
    filt_burst: int = 16
    filt_repeats: int = 3
    resample_locations: int = 6  # × resample_stops images: the import with and without resampling
    resample_stops: int = 8
    resample_repeats: int = 5
    weight_locations: int = 6
    weight_views: int = 12
    startup_repeats: int = 15
    handeye_stops: int = 30
    handeye_repeats: int = 9
    scale_views: tuple[int, ...] = (50, 200, 500)
    scale_repeats: int = 3
    headline_repeats: int = 9
    growth_stops: tuple[int, ...] = (25, 50, 100, 200)  # × 2 locations: 50 → 400 images (benchmark 22)
    growth_repeats: int = 3


FULL = Sizes()
QUICK = Sizes(import_locations=1, import_stops=4, import_repeats=1, rss_locations=1,
              rss_stops=3, rss_burst=2, rss_big_locations=2, reg_stops=6, reg_repeats=2, reg_svd_calls=20,
              sessions=40, requests=10,
              blocks=1, rrd_locations=2, rrd_views=3, rrd_repeats=1, avg_frames=4, avg_shape=(48, 64),
              avg_repeats=2, avg_calls=1, partial_stops=4, partial_repeats=1,
              filt_stops=3, filt_burst=4, filt_repeats=1, resample_locations=2, resample_stops=4,
              resample_repeats=1, weight_locations=2, weight_views=3, startup_repeats=2,
              handeye_stops=8, handeye_repeats=2, scale_views=(10, 20), scale_repeats=1,
              headline_repeats=1, growth_stops=(4, 8), growth_repeats=1)


class Context:
    def __init__(self, sizes: Sizes, root: Path, quick: bool) -> None:
        self.sizes, self.root, self.quick = sizes, root, quick
        self.cache: dict[str, Any] = {}
        root.mkdir(parents=True, exist_ok=True)


# --- 1 and 2: import + analysis through the service ---------------------------------------------------------


def _service_import(ctx: Context, zip_path: Path, workers: int) -> tuple[float, float]:
    """(wall s, CPU s of this process) of start_import + run_import of `zip_path` into a fresh migrated data
    dir (setup untimed). CPU time counts every thread of this process, not the detection workers."""
    from bench.fixtures import data_dir, timed_import

    return timed_import(data_dir(ctx.root, f"import-w{workers}", workers), zip_path)


def bare_opencv(folder: Path) -> tuple[float, float]:
    """Seconds of the bare OpenCV calls the service makes, on the same files: per location read + imdecode and
    the detector's passes (`bench.bare_import._detect`: the classic detector on a ≤ 800 px copy, then on a blurred
    ≤ 1600 px copy, SB at full size where both fail, cornerSubPix with the service's window), then
    `calibrateCamera` with the service's flags and criteria (`bench.import_parts`' baseline; benchmark 1's is
    `bench.bare_import.bare_loop`)."""
    import cv2
    import numpy as np

    from bench.bare_import import _detect
    from vantage.core.calibration import CalibrationOptions

    manifest = json.loads((folder / "session.json").read_text())
    b = manifest["board"]
    pattern = (b["cols"], b["rows"])
    obj = np.zeros((b["cols"] * b["rows"], 3), np.float32)
    obj[:, :2] = np.mgrid[0:b["cols"], 0:b["rows"]].T.reshape(-1, 2) * b["square_mm"]
    solve = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    flags = CalibrationOptions(dist_model=manifest.get("analysis", {}).get("dist_model", "k1k2p1p2k3")).cv_flags()
    t0, c0 = time.perf_counter(), time.process_time()
    for loc in manifest["locations"]:
        objs, imgs, size = [], [], None
        for path in sorted((folder / loc["label"]).glob("*.png")):
            corners, size = _detect(path, pattern)
            if corners is not None:
                objs.append(obj)
                imgs.append(corners)
        cv2.calibrateCamera(objs, imgs, size, np.eye(3), None, flags=flags, criteria=solve)
    return time.perf_counter() - t0, time.process_time() - c0


def _import_rounds(ctx: Context) -> dict[str, Any]:
    """Interleaved rounds of (detection alone, bare loop, service with 1 worker on 1 core, service with 2 workers
    on 2 cores, the service's detection alone with 1 worker on 1 core and with 2 on 2), order rotating. The
    1-worker runs and the bare ones run in the 1-core child, the 2-worker ones in the 2-core one."""
    if "import" in ctx.cache:
        return ctx.cache["import"]
    from bench.fixtures import simulated

    s = ctx.sizes
    folder, zip_path = simulated(ctx.root, f"import-{s.import_locations}x{s.import_stops}-{s.image_size}",
                                 locations=s.import_locations, stops=s.import_stops, image_size=s.image_size)
    n_images = len(list(folder.glob("LOC*/*.png")))
    one, two = PinnedImporter(1), PinnedImporter(2)
    try:
        runs: dict[str, Callable[[], tuple[float, float]]] = {
            "detect": lambda: one.ask(op="detect", folder=str(folder)),
            "bare": lambda: one.ask(op="bare", folder=str(folder)),
            "w1": lambda: one.ask(op="import", zip=str(zip_path), root=str(ctx.root)),
            "w2": lambda: two.ask(op="import", zip=str(zip_path), root=str(ctx.root)),
            "dw1": lambda: one.ask(op="detect_service", folder=str(folder)),
            "dw2": lambda: two.ask(op="detect_service", folder=str(folder)),
        }
        cold_w2 = runs["w2"]()[0]  # the 2-core child's first import spawns its pool: the cold start, apart
        for name in ("detect", "bare", "w1", "dw1", "dw2"):
            runs[name]()  # warm-up (page cache, lazy imports)
        times: dict[str, list[float]] = {k: [] for k in runs}
        cpu: dict[str, list[float]] = {k: [] for k in runs}
        order = list(runs)
        for r in range(s.import_repeats):
            k = r % len(order)
            for name in order[k:] + order[:k]:
                wall, used = runs[name]()
                times[name].append(wall)
                cpu[name].append(used)
    finally:
        one.close()
        two.close()
    out = {"times": times, "cpu": cpu, "n_images": n_images, "cold_w2_s": cold_w2,
           "zip_mb": zip_path.stat().st_size / 1e6, "image_size": s.image_size or (1280, 960),
           "cores": {"w1": one.cores, "w2": two.cores}}
    ctx.cache["import"] = out
    return out


def _ratio_of(d: dict[str, Any], key: str, num: str, den: str) -> list[float]:
    return [a / b for a, b in zip(d[key][num], d[key][den], strict=True)]


def bench_import_one_worker(ctx: Context) -> dict[str, Any]:
    d = _import_rounds(ctx)
    st = summary(_ratio_of(d, "times", "w1", "bare"))
    return result(1, f"import + analysis, {d['n_images']} images {d['image_size'][0]}×{d['image_size'][1]}, "
                  "1 worker on 1 core (service)", st["median"], "× bare loop", "<= 1.15",
                  "a bare loop of the same computation (detection, calibrations, jackknife, σ(ΔY), registration) "
                  f"on the same files and core, median {summary(d['times']['bare'])['median']:.2f} s",
                  _rounds(d), st, service_s=summary(d["times"]["w1"]), bare_s=summary(d["times"]["bare"]),
                  cpu_time_ratio=summary(_ratio_of(d, "cpu", "w1", "bare")), zip_mb=round(d["zip_mb"], 1),
                  cores=d["cores"]["w1"],
                  note="both in one child process pinned to one core with one OpenCV/BLAS thread; cpu_time_ratio: "
                  "the same ratio in CPU seconds of that process, less sensitive to other load")


def _rounds(d: dict[str, Any]) -> int:
    """Interleaved rounds of `_import_rounds`."""
    return len(d["times"]["w1"])


def bench_import_vs_detection(ctx: Context) -> dict[str, Any]:
    d = _import_rounds(ctx)
    st = summary(_ratio_of(d, "times", "w1", "detect"))
    return result(20, f"import + analysis, {d['n_images']} images, 1 worker on 1 core, against detection alone "
                  "(information)", st["median"], "× detection alone", ">= 1",
                  "the bare loop's detection only (read, decode, find corners, cornerSubPix) on the same files and "
                  f"core, median {summary(d['times']['detect'])['median']:.2f} s", _rounds(d), st,
                  detect_s=summary(d["times"]["detect"]), service_s=summary(d["times"]["w1"]),
                  cpu_time_ratio=summary(_ratio_of(d, "cpu", "w1", "detect")),
                  note="information (the target only says that the import includes detection): what the "
                  "analysis beyond detection costs (calibrations, jackknife, σ, registration, storing)")


def bench_import_two_workers(ctx: Context) -> dict[str, Any]:
    d = _import_rounds(ctx)
    st = summary(_ratio_of(d, "times", "w1", "w2"))
    # The 1-worker child is pinned to one core, so its CPU s / wall s is ≤ 1: below 1 it waits (I/O, or the
    # core taken by the machine's other load). The speedup on 2 cores is bounded by 2 and by the serial phases.
    busy = summary([c / w for c, w in zip(d["cpu"]["w1"], d["times"]["w1"], strict=True)])
    # What this machine gives the part that runs in parallel, in the same rounds: the import's own detection alone,
    # 1 worker on 1 core against 2 on 2. The import's ratio can reach this only if nothing else in it were serial.
    per_round = _ratio_of(d, "times", "dw1", "dw2")
    detection = summary(per_round)
    return result(2, f"import + analysis, {d['n_images']} images, 2 workers on 2 cores", st["median"], "× faster",
                  ">= 1.8", f"the same with 1 worker on 1 core, median {summary(d['times']['w1'])['median']:.2f} s",
                  _rounds(d), st, two_workers_s=summary(d["times"]["w2"]),
                  cold_first_import_s=round(d["cold_w2_s"], 2), one_worker_cores_busy=busy,
                  cores={"one_worker": d["cores"]["w1"], "two_workers": d["cores"]["w2"]},
                  detection_alone=detection, detection_one_worker_s=summary(d["times"]["dw1"]),
                  detection_two_workers_s=summary(d["times"]["dw2"]),
                  of_detection_alone=summary([a / b for a, b in zip(_ratio_of(d, "times", "w1", "w2"), per_round,
                                                                    strict=True)]),
                  note="each side in a child process pinned to one core per worker (its detection pool inherits "
                  "the affinity), one OpenCV/BLAS thread per process; rounds after the 2-core child's first import, "
                  "which spawns its pool (cold_first_import_s). detection_alone: the same ratio for the import's "
                  "detection alone (`analysis.detect_many` of the same images, 1 worker on 1 core against 2 on 2) "
                  "in the same rounds, what this machine gives the import's parallel part; of_detection_alone: "
                  "round by round the import's ratio over that one (1: nothing in the import is serial)")


# --- 3: peak RSS of a big import ------------------------------------------------------------------------------


def _tree_rss_mib(pid: int) -> float:
    """Sum of VmRSS over `pid` and its descendants, MiB (Linux /proc)."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1]) / 1024
            with open(f"/proc/{p}/task/{p}/children") as f:
                todo += [int(c) for c in f.read().split()]
        except (FileNotFoundError, ProcessLookupError, ValueError):
            continue
    return total


#: Bytes of one rendered 1280×960 PNG of the simulation, about (for the free-disk check of the 2 GiB case).
PNG_BYTES = 0.47 * 2**20


def _import_peak(ctx: Context, zip_path: Path) -> dict[str, Any]:
    """One import of `zip_path` in a child process (`bench.import_child`): its peak RSS, its workers', the
    process tree's (polled here) and the child's RSS by import step."""
    data = Path(tempfile.mkdtemp(prefix="rss-", dir=ctx.root))
    workers = "1" if ctx.quick else "2"  # quick: no second pool to spawn
    proc = subprocess.Popen([sys.executable, "-m", "bench.import_child", str(zip_path), str(data), workers],
                            stdout=subprocess.PIPE, cwd=BENCH_DIR.parent, text=True)
    tree_peak = 0.0
    while proc.poll() is None:
        tree_peak = max(tree_peak, _tree_rss_mib(proc.pid))
        time.sleep(0.05)
    out, _ = proc.communicate()
    shutil.rmtree(data, ignore_errors=True)
    if proc.returncode != 0:
        raise RuntimeError(f"import child failed with exit code {proc.returncode}")
    child = json.loads(out.strip().splitlines()[-1])
    return {"zip_mib": round(zip_path.stat().st_size / 2**20, 1), "self_mib": round(child["self_mib"], 1),
            "worker_peak_mib": round(child["worker_mib"], 1), "tree_sum_peak_mib": round(tree_peak, 1),
            "import_s": round(child["seconds"], 1), "rss_by_step": child["rss_by_step"]}


def bench_peak_rss(ctx: Context) -> dict[str, Any]:
    """Peak RSS of the importing process for a 547 MiB zip (4 locations, rendered once into the bench's
    folder) and a 2 GiB one (16 locations, the same stops and bursts, rendered into a temporary folder and
    removed afterwards: ≈ 20 min of rendering on 2 cores). The value is the 2 GiB import's."""
    import zipfile

    from bench.fixtures import simulated

    s = ctx.sizes
    size = s.image_size if ctx.quick else None
    _, small_zip = simulated(ctx.root, f"rss-{s.rss_locations}x{s.rss_stops}x{s.rss_burst}-{size}",
                             locations=s.rss_locations, stops=s.rss_stops, burst=s.rss_burst, image_size=size)
    small = _import_peak(ctx, small_zip)
    images = s.rss_big_locations * s.rss_stops * (1 + s.rss_burst)
    need = 3.5 * images * PNG_BYTES  # the rendered folder, its zip, the upload's copy, what the job unpacks
    free = shutil.disk_usage(ctx.root).free
    if free < need:
        raise RuntimeError(f"benchmark 3 needs {need / 2**30:.1f} GiB free under {ctx.root} for its 2 GiB zip; "
                           f"{free / 2**30:.1f} GiB are")
    scratch = Path(tempfile.mkdtemp(prefix="rss-big-", dir=ctx.root))
    try:
        render_s, (_, big_zip) = timed(lambda: simulated(
            scratch, "big", locations=s.rss_big_locations, stops=s.rss_stops, burst=s.rss_burst, image_size=size))
        with zipfile.ZipFile(big_zip) as z:
            pngs = [i for i in z.infolist() if i.filename.endswith(".png")]
        big = _import_peak(ctx, big_zip)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return result(3, f"peak RSS importing a {big['zip_mib'] / 1024:.2f} GiB zip", big["self_mib"], "MiB",
                  "<= 300", "— (absolute; the import process itself)", 1, None,
                  zip_mib=big["zip_mib"],
                  zip_holds=f"{len(pngs)} PNGs ({sum(i.file_size for i in pngs) / 2**20:.0f} MiB): "
                            f"{s.rss_big_locations} locations × {s.rss_stops} stops, each stop 1 image + a burst of "
                            f"{s.rss_burst} frames", render_s=round(render_s, 1), big=big,
                  small=small, small_locations=s.rss_locations,
                  growth_mib_per_location=round((big["self_mib"] - small["self_mib"])
                                                / (s.rss_big_locations - s.rss_locations), 2))


# --- 4: registration ------------------------------------------------------------------------------------------


def bench_registration(ctx: Context) -> dict[str, Any]:
    import numpy as np

    from vantage.core.registration import kabsch, simplex_fit
    from vantage.core.rotation import matrix_from_zyx

    s = ctx.sizes
    rng = np.random.default_rng(11)
    t = np.linspace(0, 1, s.reg_stops)
    c = np.column_stack([-225 + 450 * t, 55 - 110 * t + 85 * np.sin(np.pi * t), 1000 + 195 * np.sin(np.pi * t)])
    R = matrix_from_zyx(0.6, -0.07, 0.04)
    p = c @ R.T + np.array([2500.0, 800.0, -300.0]) + rng.normal(0, 0.02, c.shape)
    fits: dict[str, Any] = {}

    def svd_time() -> float:
        fits["svd"] = kabsch(c, p)
        return per_call(lambda: kabsch(c, p), s.reg_svd_calls)

    def simplex_time() -> float:
        seconds, fits["simplex"] = timed(lambda: simplex_fit(c, p))
        return seconds

    pairs = interleave(lambda: None, lambda: None, s.reg_repeats, warmup=1, candidate_time=simplex_time,
                       baseline_time=svd_time)
    res = {k: c @ Rk.T + tk - p for k, (Rk, tk) in fits.items()}
    diff = float(np.max(np.abs(res["svd"] - res["simplex"])))
    st = summary(pairs.ratios())
    return result(4, f"closed-form registration (SVD), {s.reg_stops} stops", st["median"], "× faster",
                  ">= 50", "Nelder–Mead simplex on the same points, median "
                  f"{summary(pairs.candidate_s)['median'] * 1e3:.1f} ms",
                  s.reg_repeats, st, svd_us=round(summary(pairs.baseline_s)["median"] * 1e6, 1),
                  max_residual_difference_mm=diff, residual_ok=diff <= 1e-6)


# --- 5: the placements API ------------------------------------------------------------------------------------


PLACEMENT_FILTERS = {
    "board + error": "/api/v1/placements?board=11x8&max_error_mm=0.3",
    "error only": "/api/v1/placements?max_error_mm=0.3",
    "last week": "/api/v1/placements?date_from=2026-11-24",
    "camera text": "/api/v1/placements?camera=cam-07",
    "|ΔY| band": "/api/v1/placements?max_abs_delta_y_mm=0.05",
}
PRIMARY_FILTER = "board + error"
#: The primary filter as a page never answered before (0.3 mm plus n × 1e-13 mm: the same rows, a new key), so
#: it is read from the database each time, past the server's memo of pages (`vantage.api.response_memo`).
FRESH_PRIMARY = PLACEMENT_FILTERS[PRIMARY_FILTER].replace("max_error_mm=0.3", "max_error_mm=0.3{i}")
_FRESH = itertools.count(1)


def _latencies(server: Server, paths: list[str], n: int) -> dict[str, list[float]]:
    """n GETs of each path, interleaved request by request on one keep-alive connection; seconds each. A path
    ending in `{i}` is a new URL each time (a number never used before formatted in, `FRESH_PRIMARY`)."""
    conn = server.connection()
    out: dict[str, list[float]] = {p: [] for p in paths}
    try:
        for i in range(n):
            for p in paths[i % len(paths):] + paths[:i % len(paths)]:
                url = p.replace("{i}", f"{next(_FRESH):012d}") if p.endswith("{i}") else p
                t0 = time.perf_counter()
                status, body = server.get(url, conn)
                out[p].append(time.perf_counter() - t0)
                if status != 200:
                    raise RuntimeError(f"GET {url} answered {status}: {body[:200]!r}")
    finally:
        conn.close()
    return out


def _p95_ratios(blocks: list[dict[str, list[float]]], primary: str, health: str) -> tuple[float, list[float]]:
    """(pooled p95 of `primary` / pooled p95 of `health`, the same ratio per block)."""
    per_block = [percentile(b[primary], 95) / percentile(b[health], 95) for b in blocks]
    pooled = percentile([x for b in blocks for x in b[primary]], 95) / percentile([x for b in blocks
                                                                                   for x in b[health]], 95)
    return pooled, per_block


def bench_placements(ctx: Context) -> dict[str, Any]:
    """Placements p95 against health p95, on the machine as it is and under a CPU load the benchmark makes
    (`bench.load.CpuLoad`: two busy processes per core, each ending by itself); the value is the larger of
    the two pooled ratios, so the row meets its target only if both do. The repeated page is answered from
    the server's memo of pages by data version after its first request; each block also times the same
    filter as a page never asked before (`FRESH_PRIMARY`: read from the database), reported beside it."""
    from bench.fixtures import bulk_placements, data_dir
    from bench.load import CpuLoad, default_processes

    s = ctx.sizes
    settings = data_dir(ctx.root, "placements")
    insert_s, _ = timed(lambda: bulk_placements(settings, s.sessions))
    server = Server(settings.data_dir)
    health = "/api/v1/health"
    primary = PLACEMENT_FILTERS[PRIMARY_FILTER]
    series = [health, primary, FRESH_PRIMARY]
    busy = 1 if ctx.quick else default_processes()
    loaded_load: list[float] = []
    try:
        status, body = server.get(primary)
        total = json.loads(body)["total"]
        _latencies(server, [*series, *PLACEMENT_FILTERS.values()], 5)  # warm-up
        blocks = [_latencies(server, series, s.requests) for _ in range(s.blocks)]
        others = _latencies(server, [health, *[p for k, p in PLACEMENT_FILTERS.items() if k != PRIMARY_FILTER]],
                            max(s.requests // 2, 5))
        loaded = []
        for _ in range(s.blocks):  # each block under a fresh load of at most 120 s (a block takes a few)
            with CpuLoad(busy, 120.0) as load:
                loaded.append(_latencies(server, series, s.requests))
                loaded_load.append(os.getloadavg()[0])
                if load.running() < busy:
                    raise RuntimeError("the CPU load ended before its block of requests: raise CpuLoad's seconds")
    finally:
        server.stop()
        shutil.rmtree(settings.data_dir, ignore_errors=True)
    value_idle, ratios = _p95_ratios(blocks, primary, health)
    value_loaded, ratios_loaded = _p95_ratios(loaded, primary, health)
    fresh_idle, fresh_ratios = _p95_ratios(blocks, FRESH_PRIMARY, health)
    fresh_loaded, fresh_ratios_loaded = _p95_ratios(loaded, FRESH_PRIMARY, health)

    def p95_ms(bs: list[dict[str, list[float]]], path: str, q: float = 95) -> float:
        return round(percentile([x for b in bs for x in b[path]], q) * 1e3, 2)

    other = {k: round(percentile(others[p], 95) / percentile(others[health], 95), 2)
             for k, p in PLACEMENT_FILTERS.items() if k != PRIMARY_FILTER}
    return result(5, f"GET /api/v1/placements?{primary.split('?')[1]}, {s.sessions} sessions × 6 locations, p95, "
                     f"as is and with {busy} busy processes", max(value_idle, value_loaded), "× health p95", "<= 2",
                  f"GET /api/v1/health on the same server, p95 {p95_ms(blocks, health):.2f} ms "
                  f"({p95_ms(loaded, health):.2f} ms under the load)",
                  s.blocks, summary(ratios + ratios_loaded), requests_each=sum(len(b[primary]) for b in blocks),
                  ratio_as_is=round(value_idle, 3), ratio_as_is_blocks=summary(ratios),
                  ratio_loaded=round(value_loaded, 3), ratio_loaded_blocks=summary(ratios_loaded),
                  never_asked_ratio_as_is=round(fresh_idle, 3), never_asked_ratio_as_is_blocks=summary(fresh_ratios),
                  never_asked_ratio_loaded=round(fresh_loaded, 3),
                  never_asked_ratio_loaded_blocks=summary(fresh_ratios_loaded),
                  busy_processes=busy, load_1min_at_loaded_blocks=[round(x, 2) for x in loaded_load],
                  placements_p95_ms=p95_ms(blocks, primary), placements_p50_ms=p95_ms(blocks, primary, 50),
                  never_asked_p95_ms=p95_ms(blocks, FRESH_PRIMARY),
                  never_asked_p50_ms=p95_ms(blocks, FRESH_PRIMARY, 50),
                  loaded_placements_p95_ms=p95_ms(loaded, primary), loaded_health_p95_ms=p95_ms(loaded, health),
                  loaded_never_asked_p95_ms=p95_ms(loaded, FRESH_PRIMARY), matching_rows=total,
                  other_filters_p95_ratio=other, bulk_insert_s=round(insert_s, 2))


# --- 6: the Rerun recording -----------------------------------------------------------------------------------


def _bare_arrays(session: Any) -> list[tuple[str, str, dict[str, Any]]]:
    """Every array the recording of `session` carries, computed up front (untimed): a list of (entity, kind,
    arrays) for `_bare_columns`; arrays with a "seq" go on the `stop` timeline, the others are static. Images
    are the stored files' bytes and their undistorted JPEGs as the scene's cache holds them (so the recording
    must have been built once before, as the benchmark does)."""
    import numpy as np

    from vantage_viewer.geometry import (
        FRUSTUM_PATH,
        board_parts,
        frustum_points,
        image_plane_mm,
        place_locations,
        stacked_poses,
        transform_points,
    )
    from vantage_viewer.scene import location_path
    from vantage_viewer.undistort import UndistortCache

    placement = place_locations(session.locations)
    cache = UndistortCache(session.cache_dir)
    parts = board_parts(session.board)
    mesh, nv = parts.mesh, len(parts.mesh.vertex_positions)
    depth = 0.3 * max(session.board.width_mm, session.board.height_mm)
    stops = {s: i for i, s in enumerate(session.stops)}
    out: list[tuple[str, str, dict[str, Any]]] = []
    for loc in session.locations:
        base = location_path(loc.label, placement)
        views, cam = loc.posed_views(), loc.camera
        rs, ts = stacked_poses(views)
        n = len(views)
        seq = np.array([stops[v.stop] for v in views])
        first = seq[:1]  # every location of the fixture sees every stop: its current board appears once
        if loc.label in placement.world_from_cam:
            r, t = placement.world_from_cam[loc.label]
            out.append((base, "transform", {"mat3x3": r[None], "translation": t[None]}))
        out.append((f"{base}/camera", "pinhole", {"K": cam.K, "resolution": list(cam.image_size),
                                                  "distance": image_plane_mm(loc)}))
        out.append((f"{base}/boards", "points3d", {"positions": transform_points(rs, ts, parts.centre[None])[:, 0]}))
        out.append((f"{base}/boards/mesh", "mesh", {
            "vertex_positions": transform_points(rs, ts, mesh.vertex_positions).reshape(-1, 3),
            "triangle_indices": (mesh.triangle_indices[None] + nv * np.arange(n, dtype=np.uint32)[:, None, None]
                                 ).reshape(-1, 3), "vertex_colors": np.tile(mesh.vertex_colors, (n, 1))}))
        out.append((f"{base}/boards/outline", "strips", {"strips": transform_points(rs, ts, mesh.outline)}))
        out.append((f"{base}/boards/corners", "points3d", {
            "positions": transform_points(rs, ts, parts.corners).reshape(-1, 3)}))
        out.append((f"{base}/board", "transform", {"seq": seq, "mat3x3": rs, "translation": ts}))
        out.append((f"{base}/board/mesh", "mesh", {"seq": first, "vertex_positions": mesh.vertex_positions,
                                                   "triangle_indices": mesh.triangle_indices,
                                                   "vertex_colors": mesh.vertex_colors}))
        out.append((f"{base}/board/outline", "strips", {"seq": first, "strips": mesh.outline[None]}))
        out.append((f"{base}/board/corners", "points3d", {"seq": first, "positions": parts.corners}))
        out.append((f"{base}/board/centre", "points3d", {"seq": first, "positions": parts.centre[None]}))
        blobs = [v.image_path.read_bytes() for v in views]
        out.append((f"{base}/camera/image", "images", {"seq": seq, "blobs": blobs, "media": [v.media_type
                                                                                            for v in views]}))
        out.append((f"{base}/camera/undistorted", "images", {
            "seq": seq, "blobs": [cache.get(b, cam.K, cam.dist) for b in blobs], "media": ["image/jpeg"] * n}))
        for name, points in (("detected", [v.corners_px for v in views]),
                             ("reprojected", [v.corners_px + v.residuals_px for v in views])):
            out.append((f"{base}/camera/corners/{name}", "points2d", {
                "seq": seq, "positions": np.concatenate(points), "lengths": [len(p) for p in points]}))
        for name in ("rms_px", "delta_y_mm"):
            out.append((f"metrics/{name}/{loc.label}", "scalars", {
                "seq": seq, "values": np.array([getattr(v, name) for v in views])}))
        r_bc = np.transpose(rs, (0, 2, 1))
        t_bc = -np.einsum("nij,nj->ni", r_bc, ts)
        frustums = transform_points(r_bc, t_bc, frustum_points(cam.K, *cam.image_size, depth))
        out.append((f"pattern/{loc.label}/frustums", "strips", {"strips": frustums[:, FRUSTUM_PATH]}))
        out.append((f"pattern/{loc.label}/centres", "points3d", {"positions": t_bc}))
    if misses := cache.misses:
        raise RuntimeError(f"{misses} undistorted images were not cached: build the recording once first")
    return out


def _bare_columns(arrays: list[tuple[str, str, dict[str, Any]]]) -> bytes:
    """The bare baseline: each entry of `_bare_arrays` sent with one `send_columns` (static without a "seq",
    else one row per stop index; the geometry entries are one row of all their instances) into a memory
    recording, drained to bytes.

    Both sides carry the same arrays: per location its world transform and pinhole, every board pose's centre,
    mesh (vertices, triangles, colours), outline and corners in the camera frame, the current board's poses and
    geometry, the stored image bytes and undistorted JPEG per stop, detected and reprojected corners, rms and
    Δy per view, and the pattern-centric frustums and optical centres. What only the recording has is our
    overhead: reading the database and the files, computing the placement and the geometry, the README, labels,
    styles (colours, radii, draw order), the exact float64 poses as AnyValues, the empty rows that hide things
    at stops a location did not see, and the blueprint.
    """
    import numpy as np
    import rerun as rr

    rec = rr.RecordingStream("vantage-bench", recording_id="bare")
    memory = rec.memory_recording()
    for entity, kind, a in arrays:
        index = [rr.TimeColumn("stop", sequence=a["seq"])] if "seq" in a else []

        def one_row(columns: Any, n: int) -> Any:  # geometry entries are one row (static, or at one stop)
            return columns.partition([n])

        if kind == "transform":
            columns = rr.Transform3D.columns(translation=a["translation"], mat3x3=a["mat3x3"])
        elif kind == "pinhole":
            columns = rr.Pinhole.columns(image_from_camera=a["K"][None], resolution=[a["resolution"]],
                                         image_plane_distance=[a["distance"]])
        elif kind == "points3d":
            columns = one_row(rr.Points3D.columns(positions=a["positions"]), len(a["positions"]))
        elif kind == "mesh":
            columns = [*one_row(rr.Mesh3D.columns(vertex_positions=a["vertex_positions"],
                                                  vertex_colors=a["vertex_colors"]), len(a["vertex_positions"])),
                       *one_row(rr.Mesh3D.columns(triangle_indices=a["triangle_indices"]),
                                len(a["triangle_indices"]))]
        elif kind == "strips":
            columns = one_row(rr.LineStrips3D.columns(strips=a["strips"]), len(a["strips"]))
        elif kind == "images":
            columns = rr.EncodedImage.columns(blob=a["blobs"], media_type=a["media"])
        elif kind == "points2d":
            columns = rr.Points2D.columns(positions=a["positions"]).partition(a["lengths"])
        elif kind == "scalars":
            columns = rr.Scalars.columns(scalars=np.asarray(a["values"]))
        else:
            raise ValueError(f"unknown kind {kind!r}")
        rec.send_columns(entity, indexes=index, columns=columns)
    rec.flush()
    return memory.drain_as_bytes()


def bench_recording(ctx: Context) -> dict[str, Any]:
    """The .rrd of a stored session as the dashboard's route builds it (read the session from the database,
    place the cameras, log the scene with its undistorted images from the cache, drain to bytes) against
    `_bare_columns` of the same arrays. The first build fills the undistortion cache and is timed apart
    (`cold_first_build_s`); `build_only_ratio` times the build from the session already read. `rounds`: every
    round's wall ratio and, per side, its CPU seconds (every thread), the collector's seconds and the page faults
    (`bench.common.rounds`), so a slow round can be told apart: the build's own work, or the machine."""
    from bench.fixtures import data_dir, stored_session
    from vantage.store.db import make_engine, make_session_factory
    from vantage_viewer.reader import read_session
    from vantage_viewer.recording import recording_bytes, session_recording_bytes

    s = ctx.sizes
    settings = data_dir(ctx.root, "recording")
    sid = stored_session(settings, s.rrd_locations, s.rrd_views)
    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    sizes: dict[str, int] = {}
    try:
        with factory() as db:
            session = read_session(db, sid, settings.data_dir)

        def candidate() -> None:
            with factory() as db:
                sizes["recording"] = len(session_recording_bytes(db, sid, settings.data_dir))

        cold_s, _ = timed(candidate)  # the first build undistorts every image into the cache
        arrays = _bare_arrays(session)

        def baseline() -> None:
            sizes["bare"] = len(_bare_columns(arrays))

        def build_only() -> None:  # from the session already read, as the baseline starts from its arrays
            recording_bytes(session)

        gc.collect()  # the setup's garbage (the stored session, the cold build), untimed: not in the first round
        sides = rounds(candidate, baseline, s.rrd_repeats)  # interleave's order, each side's CPU and gc as well
        build = interleave(build_only, baseline, s.rrd_repeats)
    finally:
        engine.dispose()
        shutil.rmtree(settings.data_dir, ignore_errors=True)
    pairs = Pairs([c.wall_s for c, _ in sides], [b.wall_s for _, b in sides])
    st = summary(pairs.ratios())
    return result(6, f".rrd of a stored session, {s.rrd_locations} locations × {s.rrd_views} views", st["median"],
                  "× bare send_columns", "<= 2",
                  f"bare send_columns of the same arrays (poses, board geometry, image and undistorted bytes, "
                  f"corners, scalars, frustums), median {summary(pairs.baseline_s)['median'] * 1e3:.0f} ms",
                  s.rrd_repeats, st, recording_s=summary(pairs.candidate_s), baseline_s=summary(pairs.baseline_s),
                  build_only_ratio=summary(build.ratios()), build_only_s=summary(build.candidate_s),
                  cold_first_build_s=round(cold_s, 3), recording_mb=round(sizes["recording"] / 1e6, 2),
                  bare_mb=round(sizes["bare"] / 1e6, 2), rounds=round_details(sides))


# --- 7: frame averaging ---------------------------------------------------------------------------------------


def bench_averaging(ctx: Context) -> dict[str, Any]:
    import numpy as np

    from vantage.core.averaging import mean_frames

    s = ctx.sizes
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, s.avg_shape, dtype=np.uint8) for _ in range(s.avg_frames)]

    def read_only() -> int:
        return sum(int(np.add.reduce(f, axis=None, dtype=np.uint32)) for f in frames)

    pairs = interleave(lambda: None, lambda: None, s.avg_repeats,
                       candidate_time=lambda: per_call(lambda: mean_frames(frames), s.avg_calls),
                       baseline_time=lambda: per_call(read_only, s.avg_calls))
    st = summary(pairs.ratios())
    h, w = s.avg_shape
    return result(7, f"mean_frames of {s.avg_frames} frames {w}×{h} uint8", st["median"], "× read-only pass",
                  "<= 1.5", f"np.add.reduce of each frame into uint32, median "
                  f"{summary(pairs.baseline_s)['median'] * 1e3:.2f} ms", s.avg_repeats, st,
                  mean_frames_ms=round(summary(pairs.candidate_s)["median"] * 1e3, 2))


# --- 8: a location with boards partly out of frame -------------------------------------------------------------


def bench_partial(ctx: Context) -> dict[str, Any]:
    from bench.fixtures import partial_stops, simulated
    from vantage.core.calibration import CalibrationOptions
    from vantage.services import analysis

    s = ctx.sizes
    folder, _ = simulated(ctx.root, f"partial-{s.partial_stops}-{s.image_size}", locations=1, stops=s.partial_stops,
                          image_size=s.image_size if ctx.quick else None, path="linear", partial=0.25)
    manifest = json.loads((folder / "session.json").read_text())
    board = analysis.board_from_manifest(type("B", (), manifest["board"]))
    label = manifest["locations"][0]["label"]
    partial = partial_stops(folder)[label]
    every = {(label, p.stem): p for p in sorted((folder / label).glob("*.png"))}
    whole = {k: p for k, p in every.items() if k[1] not in partial}
    counts: dict[str, int] = {}
    lost: set[str] = set()
    cpu: dict[str, list[float]] = {"all": [], "whole": []}  # CPU seconds of the process (every thread)

    def analyse(images: dict[tuple[str, str], Path], name: str) -> None:
        c0 = time.process_time()
        dets = analysis.detect_many(images, board, workers=1)
        corners, failures, size = analysis.detections_to_corners(label, {k[1]: d for k, d in dets.items()})
        analysis.solve_location(label, board, corners, size, failures, CalibrationOptions())
        cpu[name].append(time.process_time() - c0)
        counts[name] = len(failures)
        lost.update(stop for stop in failures if stop not in partial)

    pairs = interleave(lambda: analyse(every, "all"), lambda: analyse(whole, "whole"), s.partial_repeats)
    if lost:  # the figure is only honest with every whole view found
        raise SystemExit(f"benchmark 8: whole views not found: {sorted(lost)}")
    st = summary(pairs.ratios())
    rounds = slice(1, None)  # the warm-up round is not timed
    cpu_ratios = [a / b for a, b in zip(cpu["all"][rounds], cpu["whole"][rounds], strict=True)]
    return result(8, f"analysis of a location, {len(partial)} of {len(every)} images with the board partly out of "
                  "frame", st["median"], "× without them", "<= 1.5",
                  f"the same location without those images ({len(whole)} images), median "
                  f"{summary(pairs.baseline_s)['median']:.2f} s", s.partial_repeats, st,
                  with_partial_s=summary(pairs.candidate_s), not_found=counts.get("all"),
                  not_found_without=counts.get("whole"), whole_views_lost=len(lost),
                  cpu_time_ratio=summary(cpu_ratios), cut_views_cpu_s=round(statistics.median(
                      a - b for a, b in zip(cpu["all"][rounds], cpu["whole"][rounds], strict=True)), 3),
                  load_1min=round(os.getloadavg()[0], 1),
                  **({} if ctx.quick else _large_view_detection(s.partial_repeats)))


#: A real 1920×1200 view (rwhe-kuka-2, 24x17 inner corners), for the detection time against plain SB.
LARGE_VIEW = ("rwhe-kuka-2", "im_10.png", (24, 17))


def _large_view_detection(repeats: int) -> dict[str, Any]:
    """Vantage's detection of one real 1920×1200 file (default and "sb" detectors, decode included) against
    cv2.imread + `findChessboardCornersSB(flags=0)` on the same file, interleaved; {} where the data is absent."""
    import cv2

    from vantage.core.board import Board
    from vantage.core.detection import DETECTORS, Detector, detect_file

    shared = Path(os.environ.get("VANTAGE_SHARED_DIR", Path(__file__).resolve().parents[2] / "shared"))
    folder = shared / "datasets" / LARGE_VIEW[0]
    if not (folder / LARGE_VIEW[1]).is_file():
        return {}
    path, board = folder / LARGE_VIEW[1], Board(*LARGE_VIEW[2], 15.0)

    def plain() -> None:
        ok, _ = cv2.findChessboardCornersSB(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), board.pattern_size, flags=0)
        assert ok, path

    out: dict[str, Any] = {"large_view": f"{LARGE_VIEW[0]}/{LARGE_VIEW[1]} (1920×1200)"}
    for detector in DETECTORS:
        if not detect_file(path, board, detector=detector).found:
            out[f"large_view_{detector}_found"] = False  # no time for a view not found
            continue

        def ours(detector: Detector = detector) -> None:
            assert detect_file(path, board, detector=detector).found, path

        pairs = interleave(ours, plain, repeats)
        out[f"large_view_{detector}_vs_plain_sb"] = summary(pairs.ratios())
        out[f"large_view_{detector}_s"] = summary(pairs.candidate_s)
        out["large_view_plain_sb_s"] = summary(pairs.baseline_s)
    return out


# --- 9: the filter study ---------------------------------------------------------------------------------------


def bench_filters(ctx: Context) -> dict[str, Any]:
    import numpy as np

    from bench.fixtures import simulated
    from vantage.core.camera_model import CameraModel
    from vantage.core.filters import parse_filters
    from vantage.services import analysis

    s = ctx.sizes
    folder, _ = simulated(ctx.root, f"filters-{s.filt_stops}-{s.filt_burst}-{s.image_size}", locations=1,
                          stops=s.filt_stops, burst=s.filt_burst, image_size=s.image_size if ctx.quick else None)
    manifest = json.loads((folder / "session.json").read_text())
    truth = json.loads((folder / "ground_truth.json").read_text())["intrinsics"]
    board = analysis.board_from_manifest(type("B", (), manifest["board"]))
    model = CameraModel(truth["fx"], truth["fy"], truth["cx"], truth["cy"], np.array(truth["dist"]),
                        truth["dist_model"], tuple(truth["image_size"]))
    label = manifest["locations"][0]["label"]
    bursts = {p.name: sorted(p.glob("*.png")) for p in sorted((folder / label / "bursts").iterdir())}
    n = min(8, s.filt_burst)
    # The six default candidates (N reduced to the burst length in --quick).
    candidates = parse_filters([{"kind": "mean", "n": 1}, {"kind": "mean", "n": n}, {"kind": "median", "n": n},
                                {"kind": "gaussian", "sigma_px": 1.0}, {"kind": "bilateral"},
                                {"kind": "mean+gaussian", "n": n, "sigma_px": 0.8}])
    studies: list[Any] = []
    pairs = interleave(
        lambda: studies.append(analysis.filter_study(board, model, bursts, None, candidates, workers=2)),
        lambda: analysis.averaging_study(board, model, bursts, None, workers=2), s.filt_repeats)
    st = summary(pairs.ratios())
    costs = {r.spec.name: round(r.cost_ms, 1) for r in studies[-1].results}
    return result(9, f"filter study of one location, 6 candidates, {s.filt_stops} stops × {s.filt_burst} frames",
                  st["median"], "× averaging study", "<= 3",
                  "the averaging study (N = 1…32) of the same bursts, median "
                  f"{summary(pairs.baseline_s)['median']:.2f} s",
                  s.filt_repeats, st, filter_study_s=summary(pairs.candidate_s), cost_ms_per_frame=costs,
                  decode_ms=round(studies[-1].decode_ms, 2))


# --- 10: the cost of resampled uncertainty -----------------------------------------------------------------------


def _import_resampled(ctx: Context, zip_path: Path, resample: int) -> float:
    """Wall seconds of start_import + run_import of `zip_path` with VANTAGE_RESAMPLE = `resample` (2 workers)."""
    from bench.fixtures import data_dir
    from vantage.services import importer
    from vantage.store.db import make_engine, make_session_factory

    settings = data_dir(ctx.root, f"resample-{resample}", 2).model_copy(update={"resample": resample})
    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    upload = importer.new_upload_path(settings)
    shutil.copyfile(zip_path, upload)
    try:
        t0 = time.perf_counter()
        with factory() as db, db.begin():
            ticket = importer.start_import(db, settings, upload)
        importer.run_import(factory, settings, ticket, lambda *a, **k: None)
        return time.perf_counter() - t0
    finally:
        engine.dispose()
        shutil.rmtree(settings.data_dir, ignore_errors=True)


def bench_resampling(ctx: Context) -> dict[str, Any]:
    """Import of a 6-location session (shared intrinsics, the default) with the jackknife σ against the same
    import with resampling off: what the honest σ costs."""
    from bench.fixtures import simulated
    from vantage.core.resampling import DEFAULT_GROUPS

    s = ctx.sizes
    folder, zip_path = simulated(ctx.root, f"resample-{s.resample_locations}x{s.resample_stops}",
                                 locations=s.resample_locations, stops=s.resample_stops,
                                 image_size=s.image_size if ctx.quick else None)
    n_images = len(list(folder.glob("LOC*/*.png")))
    pairs = interleave(lambda: None, lambda: None, s.resample_repeats,
                       candidate_time=lambda: _import_resampled(ctx, zip_path, DEFAULT_GROUPS),
                       baseline_time=lambda: _import_resampled(ctx, zip_path, 0))
    st = summary(pairs.ratios())
    return result(10, f"import of {s.resample_locations} locations × {s.resample_stops} stops ({n_images} images) "
                  f"with resampled σ (jackknife, ≤ {DEFAULT_GROUPS} groups)", st["median"], "× without resampling",
                  "<= 1.25",
                  f"the same import with VANTAGE_RESAMPLE=0, median {summary(pairs.baseline_s)['median']:.2f} s",
                  s.resample_repeats, st, with_resampling_s=summary(pairs.candidate_s))


# --- 14: the planner -------------------------------------------------------------------------------------------


def bench_plan(ctx: Context) -> dict[str, Any]:
    """A 200-candidate rail plan of the default scene against simulating and importing one candidate."""
    from vantage.core.plan_cell import cell_from_dict, plan_cell
    from vantage.core.simulate import Scenario, scenario_from_dict, simulate_session, with_overrides

    n_candidates, repeats = (20, 1) if ctx.quick else (200, 5)
    size = with_overrides(Scenario(), image_size=(640, 480)).to_dict() if ctx.quick else {}
    cell = cell_from_dict({**size, "candidates": {"rail": {"start_mm": [-840.0, -1050.0, 385.0],
                                                           "direction": [1.0, 0.0, 0.0], "length_mm": 1330.0,
                                                           "step_mm": 1330.0 / (n_candidates - 1)}}})
    one = scenario_from_dict({**size, "rail": {**size.get("rail", {}), "d_mm": [0.0]}})
    rounds = iter(range(10_000))

    def simulate_and_import() -> float:
        # a fresh folder per run and round: a folder left by an interrupted run must not stop this one
        folder = Path(tempfile.mkdtemp(prefix=f"plan-one-{next(rounds)}-", dir=ctx.root))
        t0 = time.perf_counter()
        gt = simulate_session(one, folder, 4, zip_output=True, workers=1)
        seconds = time.perf_counter() - t0
        assert gt.zip_path is not None
        seconds += _service_import(ctx, gt.zip_path, 1)[0]
        shutil.rmtree(folder, ignore_errors=True)
        gt.zip_path.unlink(missing_ok=True)
        return seconds

    plans: list[dict[str, Any]] = []
    plan_cpu_s: list[float] = []

    def one_plan() -> None:
        t0 = time.process_time()
        plans.append(plan_cell(cell, 4))
        plan_cpu_s.append(time.process_time() - t0)

    pairs = interleave(one_plan, lambda: None, repeats, warmup=1, baseline_time=simulate_and_import)
    st = summary(pairs.ratios())
    return result(14, f"plan of {n_candidates} rail candidates (default scene, 8 stops)", st["median"],
                  "× simulate + import of one candidate", "<= 0.02",
                  f"simulate + import one candidate (8 images, 1 worker), median "
                  f"{summary(pairs.baseline_s)['median']:.2f} s", repeats, st,
                  plan_s=summary(pairs.candidate_s), plan_cpu_s=summary(plan_cpu_s[1:]),
                  usable=sum(c["usable"] for c in plans[-1]["candidates"]))


# --- 16: calibration at scale -------------------------------------------------------------------------------------


def _scale_views(n: int, seed: int = 16) -> tuple[Any, list[Any]]:
    """(board, n views) of an 11x8 board (15 mm) at random poses 0.5–1.1 m before a 1920×1200 camera (fx 1800 px,
    k1 −0.12), every corner ≥ 20 px inside the image, projected with the simulator's distortion + 0.08 px noise."""
    import cv2
    import numpy as np

    from vantage.core.board import Board
    from vantage.core.calibration import ViewCorrespondence
    from vantage.core.camera_model import CameraModel
    from vantage.core.simulate.geometry import project

    board = Board(11, 8, 15.0)
    model = CameraModel(fx=1800.0, fy=1800.0, cx=959.5, cy=599.5, dist=np.array([-0.12, 0.08, 5e-4, -3e-4, 0.0]),
                        dist_model="k1k2p1p2k3", image_size=(1920, 1200))
    rng = np.random.default_rng(seed)
    obj = board.object_points()
    views: list[Any] = []
    while len(views) < n:
        R = cv2.Rodrigues(rng.uniform(-0.6, 0.6, 3) * np.array([1.0, 1.0, 0.5]))[0]
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.array([rng.uniform(-250, 250), rng.uniform(-150, 150), rng.uniform(500, 1100)]) - R @ obj.mean(0)
        uv = project(model, T, obj)
        if uv.min() < 20 or uv[:, 0].max() > 1899 or uv[:, 1].max() > 1179:
            continue
        views.append(ViewCorrespondence(f"{len(views):03d}", uv + rng.normal(0, 0.08, uv.shape), obj))
    return board, views


def _scale_pairs(views: list[Any], options: Any, criteria: tuple[int, int, float], repeats: int) -> dict[str, Any]:
    """Interleaved rounds of Vantage's calibration + jackknife of `views` against plain calibrateCamera."""
    import cv2

    from vantage.core.calibration import calibrate
    from vantage.core.resampling import resample_calibration

    obj = [v.object_points_mm.astype("float32") for v in views]
    img = [v.image_points_px.astype("float32").reshape(-1, 1, 2) for v in views]
    calib_s: list[float] = []
    jk_s: list[float] = []

    def ours() -> float:
        t0 = time.perf_counter()
        result = calibrate(views, (1920, 1200), options)
        t1 = time.perf_counter()
        resample_calibration(result)
        t2 = time.perf_counter()
        calib_s.append(t1 - t0)
        jk_s.append(t2 - t1)
        return t2 - t0

    def plain() -> None:
        cv2.calibrateCamera(obj, img, (1920, 1200), None, None, flags=options.cv_flags(),  # type: ignore[call-overload]
                            criteria=criteria)

    pairs = interleave(lambda: None, plain, repeats, warmup=0, candidate_time=ours)
    return {"ratio": summary(pairs.ratios()), "plain_s": summary(pairs.baseline_s),
            "calibrate_s": summary(calib_s), "jackknife_s": summary(jk_s),
            "calibrate_only_ratio": summary([c / b for c, b in zip(calib_s, pairs.baseline_s, strict=True)])}


def bench_calibration_scale(ctx: Context) -> dict[str, Any]:
    """Vantage's calibration with its σ (`calibrate`: the solve, OpenCV's analytic σ of every parameter and pose,
    per-view residuals) against `cv2.calibrateCamera` on the same corners, flags and criteria, at 50, 200 and 500
    views of 1920×1200. The value is the largest ratio over the sizes; the jackknife of `resample_calibration`
    is timed in the same rounds ("ratio" per size: calibration + jackknife)."""
    import cv2

    from vantage.core.calibration import CalibrationOptions

    s = ctx.sizes
    options = CalibrationOptions()
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    per_size: dict[str, Any] = {}
    worst: dict[str, float] | None = None
    for n in s.scale_views:
        _, views = _scale_views(n)
        per_size[str(n)] = _scale_pairs(views, options, criteria, s.scale_repeats)
        st = per_size[str(n)]["calibrate_only_ratio"]
        if worst is None or st["median"] > worst["median"]:
            worst = st
    assert worst is not None
    sizes = ", ".join(map(str, s.scale_views))
    # The value is `calibrate` (the solve, OpenCV's analytic σ of every parameter and pose, per-view residuals);
    # the jackknife (the resampled σ, benchmark 10's subject) is timed beside it in each size's "ratio".
    return result(16, f"calibration of {sizes} views (corners, 1920×1200) with its analytic σ",
                  worst["median"], "× cv2.calibrateCamera (worst size)", "<= 1.2",
                  "cv2.calibrateCamera on the same corners, flags and criteria", s.scale_repeats, worst,
                  per_size=per_size)


BENCHMARKS: dict[int, Callable[[Context], dict[str, Any]]] = {
    1: bench_import_one_worker, 2: bench_import_two_workers, 3: bench_peak_rss, 4: bench_registration,
    5: bench_placements, 6: bench_recording, 7: bench_averaging, 8: bench_partial, 9: bench_filters,
    10: bench_resampling, 11: bench_page_weight, 12: bench_cli_startup, 14: bench_plan, 15: bench_handeye,
    16: bench_calibration_scale, 17: bench_resolve, 18: bench_bytes_before_viewer, 19: bench_time_to_headline,
    20: bench_import_vs_detection, 22: bench_import_growth,
}


# --- the run --------------------------------------------------------------------------------------------------


def machine() -> dict[str, Any]:
    """nproc, CPU model, RAM, Python, OpenCV, load average: where the figures were measured."""
    import cv2

    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    mem = next((int(line.split()[1]) for line in Path("/proc/meminfo").read_text().splitlines()
                if line.startswith("MemTotal")), 0)
    return {"nproc": os.cpu_count(), "cpu": cpu, "ram_gib": round(mem / 2**20, 1),
            "python": platform.python_version(), "opencv": cv2.__version__, "loadavg": list(os.getloadavg())}


class LoadSampler:
    """Samples the 1-minute load average every few seconds while the benchmarks run."""

    def __init__(self) -> None:
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(5.0):
            self.samples.append(os.getloadavg()[0])

    def stop(self) -> dict[str, float]:
        self._stop.set()
        xs = self.samples or [os.getloadavg()[0]]
        return {"min": min(xs), "median": sorted(xs)[len(xs) // 2], "max": max(xs)}


def run(quick: bool = False, only: list[int] | None = None, out: Path | None = None,
        root: Path | None = None) -> dict[str, Any]:
    """Run the benchmarks (all, or the ids in `only`) and write the JSON document to `out`; return it."""
    ids = sorted(only or BENCHMARKS)
    unknown = [i for i in ids if i not in BENCHMARKS]
    if unknown:
        raise SystemExit(f"unknown benchmark id(s) {unknown}; ids are {', '.join(map(str, sorted(BENCHMARKS)))}")
    temp = None
    if root is None:
        if quick:
            temp = root = Path(tempfile.mkdtemp(prefix="vantage-bench-quick-"))
        else:
            root = BENCH_DIR / "out"
    out = out or (root / "results.json" if quick else RESULTS)
    ctx = Context(QUICK if quick else FULL, root, quick)
    load = LoadSampler()
    started = time.time()
    results = []
    try:
        for i in ids:
            gc.collect()  # the previous row's garbage, untimed: a row's full collections are its own
            t0 = time.perf_counter()
            entry = BENCHMARKS[i](ctx)
            entry["seconds"] = round(time.perf_counter() - t0, 1)
            results.append(entry)
            print(f"[{i}] {entry['name']}: {entry['value']:.3g} {entry['unit']} (target {entry['target']}, "
                  f"{'met' if entry['meets'] else 'MISSED'}; {entry['seconds']} s)", flush=True)
    finally:
        from vantage.services import detection_pool

        detection_pool.shutdown_pools()
        if temp is not None:
            shutil.rmtree(temp, ignore_errors=True)
    previous = []
    if only and out.exists():
        previous = [r for r in json.loads(out.read_text()).get("results", []) if r["id"] not in ids]
    merged = sorted(previous + results, key=lambda r: r["id"])
    doc = {"quick": quick, "machine": machine(), "load_1min_during_run": load.stop(),
           "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started)),
           "wall_s": round(time.time() - started, 1), "results": merged}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
    return doc


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny inputs, seconds; writes to a temp dir")
    parser.add_argument("--only", type=int, action="append", help="run only benchmark N (repeatable)")
    parser.add_argument("--out", type=Path, default=None, help="where to write the JSON (default bench/results.json)")
    args = parser.parse_args(argv)
    doc = run(args.quick, args.only, args.out)
    m = doc["machine"]
    print()
    print(table(doc["results"]))
    print(f"\n{m['nproc']} × {m['cpu']}, {m['ram_gib']} GiB, Python {m['python']}, OpenCV {m['opencv']}; "
          f"1-min load during the run {doc['load_1min_during_run']}; {doc['wall_s']} s")


if __name__ == "__main__":
    main()
