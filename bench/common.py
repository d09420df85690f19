"""Timing helpers: interleaved candidate/baseline runs, medians and spreads, the results table.

The machines are shared 2-core VMs, so no absolute time is a result: each benchmark times its candidate
and its baseline alternately (order swapped every round), forms one ratio per round, and reports the
median ratio with its spread (min…max over the rounds).
"""

from __future__ import annotations

import gc
import math
import os
import resource
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    """(seconds, result) of one call."""
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def per_call(fn: Callable[[], Any], calls: int) -> float:
    """Mean seconds per call over `calls` back-to-back calls."""
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


@dataclass
class Pairs:
    """Seconds of the candidate and the baseline, one pair per interleaved round."""

    candidate_s: list[float] = field(default_factory=list)
    baseline_s: list[float] = field(default_factory=list)

    def ratios(self, invert: bool = False) -> list[float]:
        """candidate / baseline per round (baseline / candidate with `invert`: a speed-up)."""
        pairs = zip(self.candidate_s, self.baseline_s, strict=True)
        return [b / c if invert else c / b for c, b in pairs]


def interleave(candidate: Callable[[], Any], baseline: Callable[[], Any], repeats: int, *,
               warmup: int = 1, candidate_time: Callable[[], float] | None = None,
               baseline_time: Callable[[], float] | None = None) -> Pairs:
    """Time `candidate` and `baseline` alternately for `repeats` rounds after `warmup` untimed rounds.

    `*_time` (optional) return the seconds themselves (for functions that time an inner loop).
    """
    def once(fn: Callable[[], Any], own: Callable[[], float] | None) -> float:
        return own() if own is not None else timed(fn)[0]

    for _ in range(warmup):
        once(candidate, candidate_time)
        once(baseline, baseline_time)
    pairs = Pairs()
    for r in range(repeats):
        if r % 2 == 0:
            c = once(candidate, candidate_time)
            b = once(baseline, baseline_time)
        else:
            b = once(baseline, baseline_time)
            c = once(candidate, candidate_time)
        pairs.candidate_s.append(c)
        pairs.baseline_s.append(b)
    return pairs


def summary(values: list[float]) -> dict[str, float]:
    """Median, min and max of a list of figures."""
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile (0…100) by linear interpolation between order statistics."""
    xs = sorted(values)
    k = (len(xs) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)


def result(id_: int, name: str, value: float, unit: str, target: str, baseline: str, repeats: int,
           spread: dict[str, float] | None = None, **details: Any) -> dict[str, Any]:
    """One entry of results.json. `target` is '<= X' or '>= X' against `value`."""
    op, bound = target.split()
    meets = value <= float(bound) if op == "<=" else value >= float(bound)
    if "residual_ok" in details:
        meets = meets and bool(details["residual_ok"])
    entry: dict[str, Any] = {"id": id_, "name": name, "value": float(value), "unit": unit, "target": target,
                             "meets": bool(meets), "baseline": baseline, "repeats": repeats}
    if spread is not None:
        entry["spread"] = spread
    if details:
        entry["details"] = details
    return entry


def table(results: list[dict[str, Any]]) -> str:
    """The results as a Markdown table (value with its min…max spread)."""
    rows = ["| # | benchmark | value | spread (min…max) | target | meets | baseline | repeats |",
            "|---|---|---|---|---|---|---|---|"]
    for r in results:
        s = r.get("spread")
        spread = f"{s['min']:.3g}…{s['max']:.3g}" if s else "—"
        rows.append(f"| {r['id']} | {r['name']} | {r['value']:.3g} {r['unit']} | {spread} | {r['target']} | "
                    f"{'yes' if r['meets'] else '**no**'} | {r['baseline']} | {r['repeats']} |")
    return "\n".join(rows)


# --- one call taken apart: wall, CPU, the collector, faults (benchmark 6's rounds) -----------------------------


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
