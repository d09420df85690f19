"""The filter study's decisions (`vantage.core.filters.filter_study`): the common set of stops every candidate
is scored on (`common_stops`), each candidate's paired interval of (its criterion − the leader's)
(`paired_intervals`), which candidates are within the noise of the leader, read from those intervals alone
(`marks`, `within_noise`), and the recommendation with the sentence that says why, quoting them (`choose`).
The rules are stated in `vantage.core.filters`' module docstring. Criteria in mm; bootstrap draws are arrays
of a candidate's criterion (mm) over the same resampled stops, NaN where it cannot be formed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.filter_groups import CandidateSums
from vantage.core.filter_specs import COST_MODEL, FilterSpec, cost_ops_per_px
from vantage.core.filter_text import Interval, signed, stops_note, vs_leader_text

__all__ = ["Interval", "choose", "common_stops", "first_shown_worse", "found_stops", "frames_text", "marks",
           "paired_intervals", "signed", "stops_note", "vs_leader_text", "within_noise"]


def found_stops(a: CandidateSums, stops: Sequence[str]) -> list[str]:
    """The stops of `stops` where the candidate of sums `a` made filtered images and found the board in every
    one of them (a stop where it found the board in some only is not one it found: scoring it there would
    score it on its easier images)."""
    return [s for s in stops if a.groups_per_stop.get(s, 0) > 0 and len(a.centres.get(s, ())) == a.groups_per_stop[s]]


def common_stops(sums: Mapping[FilterSpec, CandidateSums], candidates: Sequence[FilterSpec], stops: Sequence[str],
                 p_reference_mm: Mapping[str, ArrayLike] | None) -> tuple[list[str], dict[FilterSpec, str]]:
    """(the common set: the stops, in `stops` order, where every compared candidate found the board in all its
    images; candidate → why it is not compared). Every candidate that made images is compared, so all are
    scored on the same images; while the common set is too small to score (fewer than 3 stops with a
    reference point, or none without reference points), the candidate that found the fewest stops (then the
    fewest images, then the later in `candidates`) is left out of the comparison, with the reason."""
    found = {c: found_stops(sums[c], stops) for c in candidates}
    compared = [c for c in candidates if sums[c].groups > 0]
    left_out: dict[FilterSpec, str] = {}
    need = 3 if p_reference_mm is not None else 1
    while True:
        common = [s for s in stops if all(s in found[c] for c in compared)]
        usable = [s for s in common if p_reference_mm is None or s in p_reference_mm]
        if len(usable) >= need or len(compared) <= 1:
            return common, left_out
        worst = min(compared, key=lambda c: (len(found[c]), sums[c].detected, -candidates.index(c)))
        compared.remove(worst)
        left_out[worst] = (f"not compared: it found the board in all its images at {len(found[worst])} of "
                           f"{len(stops)} stops, too few in common with the other candidates to score them all")


def paired_intervals(scored: Sequence[FilterSpec], leader: FilterSpec | None,
                     boot: Mapping[FilterSpec, NDArray[Any]], resampled: bool, confidence: float
                     ) -> dict[FilterSpec, tuple[Interval, int]]:
    """Candidate → (its `confidence` paired-bootstrap percentile interval of (its criterion − the leader's), mm;
    the number of draws where both could be formed) for every scored candidate but the leader. The interval is
    None with fewer than 10 such draws (or without draws): the data then cannot show it within the noise."""
    alpha = (1.0 - confidence) / 2.0
    out: dict[FilterSpec, tuple[Interval, int]] = {}
    for c in scored:
        if c == leader or leader is None:
            continue
        if not resampled:
            out[c] = (None, 0)
            continue
        diff = boot[c] - boot[leader]
        diff = diff[np.isfinite(diff)]
        out[c] = ((float(np.quantile(diff, alpha)), float(np.quantile(diff, 1.0 - alpha))) if diff.size >= 10
                  else None, int(diff.size))
    return out


def marks(order: Sequence[FilterSpec], leader: FilterSpec | None, intervals: Mapping[FilterSpec, Interval]
          ) -> dict[FilterSpec, bool]:
    """Candidate → within the noise of the leader, from the paired intervals (`paired_intervals`, mm) alone:
    down `order` (criterion, then cost), each candidate is within until the first whose interval lies above 0
    (lower end > 0, or no interval): that one and every candidate after it are not. The leader is within its
    own noise. The same rule reads the intervals back from a stored study, so a mark and the interval printed
    beside it cannot disagree."""
    within: dict[FilterSpec, bool] = {}
    shown_worse = False
    for c in order:
        if c == leader:
            within[c] = True
            continue
        iv = intervals.get(c)
        shown_worse = shown_worse or iv is None or iv[0] > 0.0
        within[c] = not shown_worse
    return within


def first_shown_worse(order: Sequence[FilterSpec], leader: FilterSpec | None,
                      intervals: Mapping[FilterSpec, Interval]) -> FilterSpec | None:
    """The first candidate down `order` (criterion, then cost) whose paired interval (mm) lies above 0 or is not
    formed — where `marks` stops — or None when every candidate is within the noise."""
    return next((c for c in order if c != leader and ((iv := intervals.get(c)) is None or iv[0] > 0.0)), None)


def within_noise(scored: Sequence[FilterSpec], leader: FilterSpec | None, boot: Mapping[FilterSpec, NDArray[Any]],
                  resampled: bool, confidence: float, ahead: Mapping[FilterSpec, tuple[Any, ...]] | None = None
                  ) -> dict[FilterSpec, bool]:
    """Candidate → whether it is within the noise of the leader (module docstring): `marks` over the paired
    intervals of `paired_intervals`, down the order of `ahead` (criterion, then cost; default: the order of
    `scored`). Without draws only the leader is within."""
    order = sorted(scored, key=lambda c: ahead[c]) if ahead is not None else list(scored)
    paired = paired_intervals(scored, leader, boot, resampled, confidence)
    return marks(order, leader, {c: iv for c, (iv, _n) in paired.items()})


def frames_text(spec: FilterSpec) -> str:
    """How many frames one image of `spec` takes, in words: "8 frames per image" / "1 frame per image"."""
    return f"{spec.n_frames} frame{'s' if spec.n_frames != 1 else ''} per image"


def choose(leader: FilterSpec | None, close: Sequence[FilterSpec], point: Mapping[FilterSpec, float | None],
           criterion: str, confidence: float, resampled: bool,
           intervals: Mapping[FilterSpec, Interval] | None = None) -> tuple[FilterSpec | None, bool, str]:
    """(recommended filter, decisive, the sentence that says why) from the `leader` (least criterion) and the
    candidates `close` to it (within the noise, the leader among them), `point` their criterion (mm), and
    `intervals` the paired intervals of (criterion − leader's, mm) that decided it (`paired_intervals`; None: a
    study stored before they were kept), which the sentence then quotes as the table prints them.

    The recommendation is the cheapest of `close` by the cost model (`cost_ops_per_px`; ties to the smaller
    criterion, then the name): a pure function of its arguments, so the same study always gives the same
    choice. Decisive: the leader alone is within its own noise, and at least one other candidate was scored
    (a leader compared with nothing is not decisive)."""
    if leader is None or not close:
        return None, False, "no candidate could be scored (too few detected stops)"
    best = min(close, key=lambda c: (cost_ops_per_px(c), point[c] if point[c] is not None else math.inf, c.name))
    value = {c: v for c, v in point.items() if v is not None}  # the scored candidates' criterion, mm
    scored = list(value)
    decisive = len(close) == 1 and len(scored) > 1
    lead = f"{leader.name} ({frames_text(leader)}) has the {criterion.split(' (')[0]} ({value[leader]:.4f} mm)"
    if len(scored) == 1:
        return best, False, (f"{leader.name} ({frames_text(leader)}) is the only candidate that could be scored "
                             f"({value[leader]:.4f} mm): nothing was compared with it")
    if not resampled:
        return best, decisive, f"{lead}; one stop only, so no uncertainty: treat the choice as unconfirmed"

    def vs(c: FilterSpec) -> str:  # a candidate with the figures that placed it, as its "vs leader" cell
        if intervals is None:
            return c.name
        iv = intervals.get(c)
        return (f"{c.name} ({signed(value[c] - value[leader])} mm, "
                + (f"interval {signed(iv[0])} … {signed(iv[1])} mm)" if iv else "no interval)"))

    paired = f"{confidence:.0%} paired-bootstrap interval of the difference from {leader.name}"
    if decisive:
        nearest = min((c for c in scored if c != leader), key=lambda c: (value[c], cost_ops_per_px(c), c.name))
        if intervals is None:
            return best, decisive, f"{lead} and beats every other candidate by more than the noise ({paired} above 0)"
        why = ("above 0" if intervals.get(nearest) is not None
               else "not formed: fewer than 10 draws where both could be scored, counted as not within")
        return best, decisive, (f"{lead} and beats every other candidate by more than the noise (the nearest: "
                                f"{vs(nearest)}; {paired} {why})")
    ahead = sorted((c for c in close if c != leader and c in value), key=lambda c: (value[c], cost_ops_per_px(c),
                                                                                     c.name))
    named = [vs(c) for c in ahead]  # in the table's order of criterion
    others = (", ".join(named[:-1]) + " and " if len(named) > 1 else "") + named[-1]
    are = "are" if len(named) > 1 else "is"
    if best == leader:
        return best, decisive, (f"{lead}, but {others} {are} within the noise of it ({paired} "
                                f"reaching 0); {leader.name} is also the cheapest of them")
    return best, decisive, (f"{lead}, but {others} {are} within the noise of it ({paired} "
                            f"reaching 0): recommending the cheapest of those, {best.name} ({frames_text(best)}; "
                            f"{cost_ops_per_px(best):.0f} operations per pixel, cost model {COST_MODEL})")
