"""Timing helpers: interleaved candidate/baseline runs, medians and spreads, the results table.

The machines are shared 2-core VMs, so no absolute time is a result: each benchmark times its candidate
and its baseline alternately (order swapped every round), forms one ratio per round, and reports the
median ratio with its spread (min…max over the rounds).
"""

from __future__ import annotations

import math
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
