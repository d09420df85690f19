"""Benchmark 22: how the import's time grows with the number of images (`python -m bench.run --only 22`).

Sessions of 2 locations × 25, 50, 100 and 200 stops (50 → 400 images of 1280×960, the scenario's defaults:
shared intrinsics, a tracker, resampled σ) are rendered once, then imported through the service in one child
process confined to one core with one detection worker (`bench.import_child.PinnedImporter`, as benchmark 1), the sizes
interleaved round by round (ascending, then descending: a drift of the machine's speed over a round falls on
the small and the large sessions alike). The figure is the growth exponent b of t ∝ n^b: the least-squares slope
of log t against log n over the sizes, per round, and its median over the rounds. b = 1 is linear; b ≤ 1.1 is the
target. Beside it: each round's exponent between neighbouring sizes (where any growth starts), the exponent of
the child's CPU seconds (less sensitive to other load), and those of detection alone (`bench.bare_import`'s
`detect_folder`, benchmark 20's: the same files, in the same child and round) and of what the import does beyond
it (its time less detection's: calibrations, jackknife, σ, registration, storing), which a linear detection
would otherwise hide.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from bench.common import result, summary

TARGET = 1.1
LOCATIONS = 2


def growth_exponent(n: Sequence[float], t: Sequence[float]) -> float:
    """The least-squares slope b of log t = a + b·log n over the points (n images, t seconds): t ∝ n^b.
    Needs at least two distinct n and positive figures (ValueError otherwise)."""
    if len(n) != len(t) or len(set(n)) < 2 or min(n) <= 0 or min(t) <= 0:
        raise ValueError(f"growth_exponent needs ≥ 2 distinct positive sizes and positive times, got {n}, {t}")
    import numpy as np

    return float(np.polyfit(np.log(np.asarray(n, dtype=float)), np.log(np.asarray(t, dtype=float)), 1)[0])


def bench_import_growth(ctx: Any) -> dict[str, Any]:
    """Row 22 of `bench.run` (`ctx`: its `Context`)."""
    from bench.fixtures import simulated
    from bench.import_child import PinnedImporter

    s = ctx.sizes
    zips, folders = {}, {}
    for stops in s.growth_stops:
        folders[stops], zips[stops] = simulated(ctx.root, f"growth-{LOCATIONS}x{stops}-{s.image_size}",
                                                locations=LOCATIONS, stops=stops, image_size=s.image_size)
    images = {stops: len(list(folders[stops].glob("LOC*/*.png"))) for stops in s.growth_stops}  # n of t ∝ n^b
    one = PinnedImporter(1)
    wall: dict[int, list[float]] = {stops: [] for stops in s.growth_stops}
    cpu: dict[int, list[float]] = {stops: [] for stops in s.growth_stops}
    detect: dict[int, list[float]] = {stops: [] for stops in s.growth_stops}
    try:
        one.ask(op="import", zip=str(zips[s.growth_stops[0]]), root=str(ctx.root))  # warm-up: lazy imports, caches
        for r in range(s.growth_repeats):
            for stops in s.growth_stops if r % 2 == 0 else s.growth_stops[::-1]:
                w, c = one.ask(op="import", zip=str(zips[stops]), root=str(ctx.root))
                wall[stops].append(w)
                cpu[stops].append(c)
                detect[stops].append(one.ask(op="detect", folder=str(folders[stops]))[0])
    finally:
        one.close()
    n = [images[stops] for stops in s.growth_stops]

    def per_round(times: dict[int, list[float]]) -> list[float]:
        return [growth_exponent(n, [times[stops][r] for stops in s.growth_stops]) for r in range(s.growth_repeats)]

    st = summary(per_round(wall))
    beyond = {k: [w - d for w, d in zip(wall[k], detect[k], strict=True)] for k in s.growth_stops}
    # the import less detection alone: positive at these sizes (a quick run's tiny imports may not be)
    beyond_exponent = summary(per_round(beyond)) if min(min(v) for v in beyond.values()) > 0 else None
    steps = {f"{images[a]}->{images[b]}": summary([growth_exponent([images[a], images[b]], [x, y])
                                                  for x, y in zip(wall[a], wall[b], strict=True)])
             for a, b in zip(s.growth_stops, s.growth_stops[1:], strict=False)}
    size = s.image_size or (1280, 960)
    return result(22, f"growth of the import's time in the number of images, {n[0]} → {n[-1]} images "
                  f"{size[0]}×{size[1]} ({LOCATIONS} locations), 1 worker on 1 core", st["median"],
                  "exponent b (t ∝ n^b)", f"<= {TARGET}",
                  "the same import at each size in the same round; b = 1 is linear, median time at "
                  + ", ".join(f"{images[k]}: {summary(wall[k])['median']:.2f} s" for k in s.growth_stops),
                  s.growth_repeats, st, wall_s={str(images[k]): summary(wall[k]) for k in s.growth_stops},
                  cpu_exponent=summary(per_round(cpu)), neighbour_exponents=steps,
                  detection_exponent=summary(per_round(detect)), beyond_detection_exponent=beyond_exponent,
                  detect_s={str(images[k]): summary(detect[k]) for k in s.growth_stops},
                  note="each round's least-squares slope of log t on log n over the sizes; the child pinned to one "
                  "core with one OpenCV/BLAS thread and one detection worker (benchmark 1's)")
