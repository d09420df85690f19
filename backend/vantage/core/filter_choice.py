"""The filter study's decisions (`vantage.core.filters.filter_study`): the common set of stops every candidate
is scored on (`common_stops`), which candidates are within the noise of the leader (`within_noise`), and the
recommendation with the sentence that says why (`choose`). The rules are stated in `vantage.core.filters`'
module docstring. Criteria in mm; bootstrap draws are arrays of a candidate's criterion (mm) over the same
resampled stops, NaN where it cannot be formed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.filter_groups import CandidateSums
from vantage.core.filter_specs import COST_MODEL, FilterSpec, cost_ops_per_px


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


def within_noise(scored: Sequence[FilterSpec], leader: FilterSpec | None, boot: Mapping[FilterSpec, NDArray[Any]],
                  resampled: bool, confidence: float, ahead: Mapping[FilterSpec, tuple[Any, ...]] | None = None
                  ) -> dict[FilterSpec, bool]:
    """Candidate → whether it is within the noise of the leader (module docstring). Down the order of `ahead`
    (criterion, then cost; default: the order of `scored`), each candidate is within until the first whose paired
    bootstrap interval at `confidence` of (its criterion − the leader's, mm) lies above 0 (lower end > 0, or
    fewer than 10 finite draws): that one and every candidate after it are not — a candidate worse than one the
    data show worse is never within the noise. The leader is within its own noise, and without draws only it."""
    alpha = (1.0 - confidence) / 2.0
    order = sorted(scored, key=lambda c: ahead[c]) if ahead is not None else list(scored)
    within: dict[FilterSpec, bool] = {}
    shown_worse = False
    for c in order:
        if c == leader or not resampled:
            within[c] = c == leader
            continue
        assert leader is not None  # scored is not empty
        diff = boot[c] - boot[leader]
        diff = diff[np.isfinite(diff)]
        shown_worse = shown_worse or not (diff.size >= 10 and np.quantile(diff, alpha) <= 0.0)
        within[c] = not shown_worse
    return within


def frames_text(spec: FilterSpec) -> str:
    """How many frames one image of `spec` takes, in words: "8 frames per image" / "1 frame per image"."""
    return f"{spec.n_frames} frame{'s' if spec.n_frames != 1 else ''} per image"


def choose(leader: FilterSpec | None, close: Sequence[FilterSpec], point: Mapping[FilterSpec, float | None],
           criterion: str, confidence: float, resampled: bool) -> tuple[FilterSpec | None, bool, str]:
    """(recommended filter, decisive, the sentence that says why) from the `leader` (least criterion) and the
    candidates `close` to it (within the noise, the leader among them), `point` their criterion (mm).

    The recommendation is the cheapest of `close` by the cost model (`cost_ops_per_px`; ties to the smaller
    criterion, then the name): a pure function of its arguments, so the same study always gives the same
    choice. Decisive: the leader alone is within its own noise, and at least one other candidate was scored
    (a leader compared with nothing is not decisive)."""
    if leader is None or not close:
        return None, False, "no candidate could be scored (too few detected stops)"
    best = min(close, key=lambda c: (cost_ops_per_px(c), point[c] if point[c] is not None else math.inf, c.name))
    scored = [c for c, v in point.items() if v is not None]
    decisive = len(close) == 1 and len(scored) > 1
    lead = f"{leader.name} ({frames_text(leader)}) has the {criterion.split(' (')[0]} ({point[leader]:.4f} mm)"
    if len(scored) == 1:
        return best, False, (f"{leader.name} ({frames_text(leader)}) is the only candidate that could be scored "
                             f"({point[leader]:.4f} mm): nothing was compared with it")
    if not resampled:
        return best, decisive, f"{lead}; one stop only, so no uncertainty: treat the choice as unconfirmed"
    if decisive:
        return best, decisive, (f"{lead} and beats every other candidate by more than the noise "
                                f"({confidence:.0%} paired bootstrap)")
    others = ", ".join(c.name for c in close if c != leader)
    if best == leader:
        return best, decisive, (f"{lead}, but {others} are within the noise of it ({confidence:.0%} paired "
                                f"bootstrap); {leader.name} is also the cheapest of them")
    return best, decisive, (f"{lead}, but {others} are within the noise of it ({confidence:.0%} paired bootstrap): "
                            f"recommending the cheapest of those, {best.name} ({frames_text(best)}; "
                            f"{cost_ops_per_px(best):.0f} operations per pixel, cost model {COST_MODEL})")
