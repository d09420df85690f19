"""Benchmark 15: the hand-eye stage of one location against the calibration of the same views.

The candidate is what the import runs per location once the robot's poses are known (`services.handeye.solve`):
the checks before solving (rotation axes, direction and units, pairing), the seven OpenCV closed forms, the
soft-L1 refinement over every corner, exact leave-one-out (one warm-started re-solve per stop), the split-half
fits, the order shuffles, the checks after it (influence, drift, the intrinsics drift: two calibrations of a
third of the stops each) and the exports. The row's baseline is the import's calibration of the same views
(`analysis.solve_location`: Zhang, ΔY, the verdict and the resampled σ); the bare calibration without the
resampled σ (resample=0) is timed in the same rounds too, and its ratio is written beside it (`details`), so
the row cannot meet its target only because its baseline grew. Every round times the three alternately
(order rotated), and the 1-minute load is sampled before each round. All three run with one BLAS thread, as
the job runner runs every import's stages (`vantage.jobs.blas`; OpenBLAS's second thread spins on these small
matrices), as benchmark 17 does.

The process's allocator is put in one state before the warm-up, for the three runs alike (`prime_allocator`):
glibc serves a block above its mmap threshold (128 kB in a fresh process) by a fresh mmap, whose pages fault
in on first touch and go back when it is freed, and trims the heap's top above its trim threshold; freeing an
mmapped block raises both (to its size and twice that, up to 32 MiB). The calibration's jackknife frees
temporaries of a few MB each call, so `--only 15` alone, in a fresh process, cost the baseline ≈ 2 400–4 000
minor page faults a call (≈ 10–14 % of its CPU) that it no longer paid inside the suite, after earlier rows
had raised the thresholds; the stage pays ≈ 0–300 either way. The faults per call are in `details`;
bench/README.md paragraph 15 has the figures.

Top-level imports stay light (see bench/run.py).
"""

from __future__ import annotations

import os
import resource
import time
from typing import Any

from bench.common import result, summary

PRIME_BYTES = 24 * 2**20  # below glibc's 32 MiB cap on the dynamic mmap threshold (64-bit)


def prime_allocator(nbytes: int = PRIME_BYTES) -> None:
    """Allocate and free one block of `nbytes` bytes, never touched (numpy's `empty`): glibc serves it by mmap
    and, freeing it, raises its dynamic mmap threshold to its size and its trim threshold to twice that, where
    a process that has already freed a block that large (the suite's earlier rows; the module's docstring)
    has them. Later blocks up to that size come from the heap instead of a fresh, page-faulting mmap. Only
    raises thresholds; another allocator may ignore it."""
    import numpy as np

    block = np.empty(int(nbytes), dtype=np.uint8)
    del block


def bench_handeye(ctx: Any) -> dict[str, Any]:
    """Row 15 (module docstring): the simulator's pick-and-place poses of `ctx.sizes.handeye_stops` stops, the
    corners projected through the true intrinsics with 0.05 px noise (px), the robot's reported flange poses
    (base frame, mm) and the tracker's board centres (tracker frame, mm)."""
    import numpy as np

    from vantage.core.calibration import CalibrationOptions
    from vantage.core.handeye import project_corners
    from vantage.core.simulate import build_scene, scenario_from_dict
    from vantage.core.simulate.robot import robot_truth
    from vantage.services import analysis
    from vantage.services import handeye as handeye_svc

    s = ctx.sizes
    scene = build_scene(scenario_from_dict({"path": {"kind": "pickplace", "stops": s.handeye_stops},
                                            "robot": {"enabled": True}}), 4)
    truth = robot_truth(scene)
    k = len(scene.labels) // 2
    C = np.array([v.cam_from_board for v in scene.views[k]])
    corners_px = project_corners(C, scene.board.object_points(), scene.model.K, scene.model.dist)
    corners_px += 0.05 * np.random.default_rng(2).standard_normal(corners_px.shape)
    corners = dict(zip(scene.stop_ids, corners_px, strict=True))
    robot = dict(zip(scene.stop_ids, truth.base_from_flange_reported, strict=True))
    tracker = dict(zip(scene.stop_ids, scene.smr_tracker, strict=True))
    out: dict[str, Any] = {}

    def calibrate() -> None:
        out["outcome"] = analysis.solve_location(scene.labels[k], scene.board, corners, scene.model.image_size, {},
                                                 CalibrationOptions())

    def calibrate_bare() -> None:
        analysis.solve_location(scene.labels[k], scene.board, corners, scene.model.image_size, {},
                                CalibrationOptions(), resample=0)

    def handeye() -> None:
        o = out["outcome"]
        out["handeye"] = handeye_svc.solve(scene.board, o.model, handeye_svc.views_of_outcome(o), robot, tracker,
                                           o.std)

    runs = {"handeye": handeye, "calibration": calibrate, "bare": calibrate_bare}
    wall: dict[str, list[float]] = {name: [] for name in runs}
    cpu: dict[str, list[float]] = {name: [] for name in runs}
    faults: dict[str, list[int]] = {name: [] for name in runs}  # minor page faults per call
    loads: list[float] = []
    from vantage.jobs.blas import one_blas_thread

    prime_allocator()  # the allocator as after earlier work, for the three runs alike
    with one_blas_thread():  # as the job runner runs every job
        calibrate()
        handeye()  # warm-up: imports, OpenCV's first calls
        order = list(runs)
        for r in range(s.handeye_repeats):
            loads.append(os.getloadavg()[0])
            for name in order[r % 3:] + order[:r % 3]:
                f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                c0, t0 = time.process_time(), time.perf_counter()
                runs[name]()
                wall[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
                faults[name].append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)

    def ratio(a: str, b: str, clock: dict[str, list[float]]) -> list[float]:
        return [x / y for x, y in zip(clock[a], clock[b], strict=True)]

    st = summary(ratio("handeye", "calibration", wall))
    he = out["handeye"]
    B = np.asarray(he["base_from_cam"])
    checks = {c["name"]: c["status"] for c in he.get("checks", [])}
    return result(15, f"hand-eye of a location, {s.handeye_stops} stops (checks, {len(he['solvers'])} solvers, "
                  "refinement, exact leave-one-out, split-half, intrinsics drift)", st["median"], "× calibration",
                  "<= 1", f"solve_location of the same {s.handeye_stops} views (Zhang, ΔY, verdict, resampled σ), "
                  f"median {summary(wall['calibration'])['median'] * 1e3:.1f} ms", s.handeye_repeats, st,
                  handeye_ms=round(summary(wall["handeye"])["median"] * 1e3, 1),
                  vs_bare_calibration=summary(ratio("handeye", "bare", wall)),
                  bare_calibration_ms=round(summary(wall["bare"])["median"] * 1e3, 1),
                  cpu_ratio=summary(ratio("handeye", "calibration", cpu)),
                  cpu_ratio_vs_bare=summary(ratio("handeye", "bare", cpu)),
                  minor_page_faults_median={n: sorted(f)[len(f) // 2] for n, f in faults.items()},
                  loadavg_1min={"min": min(loads), "max": max(loads)},
                  loo="exact (one warm-started re-solve per stop, all stepping together)", checks=checks,
                  base_from_cam_error_mm=float(np.linalg.norm(B[:3, 3] - truth.base_from_cam[k][:3, 3])),
                  overall_mm=he["overall_mm"])
