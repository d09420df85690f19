"""The study that chooses an image filter for a static board (`filter_study`), over the candidates of
`vantage.core.filter_specs` (`FilterSpec`: temporal mean or median of N frames, spatial filters, a mean then a
spatial filter; its names are re-exported here) and their fixed cost model.

The study (`filter_study`) runs every candidate on disjoint groups of N consecutive frames of every stop's
burst (a spatial-only candidate has N = 1), detects the corners and solves each group's board pose with
the location's camera model (that pass: `vantage.core.filter_groups`), and reports per candidate:

* with reference points (a laser tracker, or the robot's own prediction of the board centre): one
  registration of every filtered image's board centre to its stop's reference point — Ex, Ey, Ez, overall
  (mean ‖e‖ over the images, mm): each image is one the camera running that filter would deliver;
* the calibration-information figures of `vantage.core.averaging`: corner scatter (px), pose scatter (mm)
  over the groups of a stop, reprojection RMS (px) of the group poses;
* `corner_shift_px`: RMS distance of the candidate's mean corner position per stop from the corners
  detected on the mean of the *whole* burst (the least noisy, linear — hence unbiased to first order —
  image of the stop). It holds the filter's bias plus the noise of the candidate's own mean;
* its uncertainty: a paired bootstrap over stops (fixed seed) of the criterion — the overall error when
  there is a reference, else the pose scatter — so that candidates are compared on the same resampled
  stops;
* the cost, from a fixed cost model (`cost_ops_per_px`, version `COST_MODEL`): arithmetic operations per
  output pixel of the filter, and from it the ms per 1280×960 frame on the reference machine
  (`REFERENCE_NS_PER_OP`, a table measured once and shipped with the code) and the ratio to decoding one
  PNG frame there. It is a pure function of the filter, so the same data always give the same choice; the
  time measured on the machine that runs the study (`measure_cost=True`) is carried only as information
  (`measured_ms`) and enters no decision.

The same images for every candidate: the criterion of every candidate is taken over the *common set*
(`common_stops`), the stops where every compared candidate found the board in all the images it made there,
so no candidate is scored on an easier subset; how many stops that is is part of the criterion's text. A
candidate that finds the board less often says so as a separate fact (its note: "found in 12 of 24 filtered
images"); if the common set would be too small to score (fewer than 3 referenced stops), the candidate that
found the fewest stops is left out of the comparison, with its reason, until it is not. The criterion is the
one the table prints: the registration's own fit (the line fit for collinear stops, as `register`).

Choice: the candidate with the least printed criterion is the *leader*. "Within the noise" of the leader: going
down the candidates by criterion, each is within until the first the data show worse than the leader — its
95 % (`confidence`) paired bootstrap interval of (its criterion − the leader's), over the same resampled
stops, lies above 0 — and from that one on none is. The reference is the paired difference from the leader,
not a row's own ±σ (most of which the pairing cancels); and a candidate with a larger criterion than one
shown worse is never within the noise, even when its own difference is noisier (fewer shared frames): the
marks follow the printed criterion. Every result carries what decided its mark: `vs_leader_mm` (its printed
criterion − the leader's, mm) and `vs_leader_interval_mm` (that paired interval, `paired_intervals`); the marks
are a function of those intervals alone (`marks`), which the report applies again to the stored ones. The
recommendation is the cheapest (by the cost model) of the leader and
those (never a winner by noise), and `decisive` says whether the leader beats every other scored candidate by
more than the noise.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.averaging import (
    AveragingStudy,
    Detector,
    LevelResult,
    seen,
)
from vantage.core.board import Board
from vantage.core.filter_choice import (
    choose,
    common_stops,
    first_shown_worse,
    frames_text,
    marks,
    paired_intervals,
    signed,
    stops_note,
    vs_leader_text,
    within_noise,
)
from vantage.core.filter_groups import Camera, CandidateSums, add_stop
from vantage.core.filter_specs import (
    COST_FRAME_PX,
    COST_MODEL,
    DEFAULT_FILTERS,
    KINDS,
    MAX_FRAMES,
    REFERENCE_NS_PER_OP,
    SPATIAL,
    SPATIAL_PARAMS,
    TEMPORAL,
    FilterSpec,
    cost_ops_per_px,
    cost_reference_ms,
    decode_reference_ms,
    median_frames,
    parse_filters,
    spec_from_dict,
    to_dicts,
)
from vantage.core.registration import (
    COLLINEAR_RATIO,
    Method,
    Registration,
    centred_singular_values,
    kabsch,
    line_fit,
    register,
)
from vantage.errors import DegenerateGeometryError, InvalidInputError

__all__ = [
    "COST_FRAME_PX", "COST_MODEL", "DEFAULT_FILTERS", "KINDS", "MAX_FRAMES", "REFERENCE_NS_PER_OP", "SPATIAL",
    "SPATIAL_PARAMS", "TEMPORAL", "FilterResult", "FilterSpec", "FilterStudy", "averaging_of", "choose",
    "common_stops", "cost_ops_per_px", "cost_reference_ms", "decode_reference_ms", "filter_study",
    "first_shown_worse", "frames_text", "marks", "median_frames", "paired_intervals", "parse_filters", "signed",
    "spec_from_dict", "stops_note", "to_dicts", "vs_leader_text", "within_noise",
]

# --- the study -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FilterResult:
    """Study figures of one candidate (module docstring for the definitions; mm, px, ms)."""

    spec: FilterSpec
    groups: int
    detected: int
    corner_scatter_px: float | None
    pose_scatter_mm: float | None
    reproj_rms_px: float | None
    corner_shift_px: float | None
    registration: Registration | None
    criterion_value: float | None
    criterion_sigma: float | None  # bootstrap standard deviation of `criterion_value`
    cost_ms: float  # the cost model's ms per 1280×960 frame on the reference machine (`cost_reference_ms`)
    cost_ratio: float  # cost_ms / the reference decode of one PNG frame
    within_noise_of_leader: bool = False
    note: str | None = None
    cost_ops_per_px: float = 0.0  # the cost model (`cost_ops_per_px`): what the choice compares
    measured_ms: float | None = None  # timed on this machine (information only; None unless measure_cost)
    groups_per_stop: dict[str, int] = field(default_factory=dict)  # stop → its filtered images
    scatter_dof: int = 0  # degrees of freedom of `pose_scatter_mm` (Σ over stops of detected images − 1)
    vs_leader_mm: float | None = None  # criterion − the leader's, mm (0 for the leader; None: not scored)
    # the `confidence` paired-bootstrap interval of that difference (mm) that decides "within the noise"; None for
    # the leader, a candidate not scored, or one with fewer than 10 draws where both could be formed
    vs_leader_interval_mm: tuple[float, float] | None = None
    vs_leader_draws: int = 0  # the draws (of `resamples`) where both this candidate and the leader could be formed


@dataclass(frozen=True)
class FilterStudy:
    results: tuple[FilterResult, ...]
    criterion: str
    reference: str | None  # "tracker" | "robot" | None: what the detection error was measured against
    leader: FilterSpec | None  # least criterion
    best: FilterSpec | None  # the recommendation: cheapest within the leader's noise
    decisive: bool  # the leader beats every other candidate by more than the noise
    basis: str
    decode_ms: float  # the reference decode of one 1280×960 PNG frame (`decode_reference_ms`)
    resamples: int
    confidence: float
    cost_model: str = COST_MODEL
    measured_decode_ms: float | None = None  # timed on this machine (information only)
    common_stops: tuple[str, ...] = ()  # the stops every compared candidate is scored on (`common_stops`)
    stops: tuple[str, ...] = ()  # every stop with a burst, in the order studied (the common set is a subset)


def _timed_ms(fn: Callable[[], Any], repeats: int = 3) -> float:
    """Median ms of `repeats` calls; a call slower than 0.1 s is timed once (its noise is small beside it)."""
    times: list[float] = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if times[0] > 0.1:
            break
    return 1000.0 * float(np.median(times))


def _overall(centres: NDArray[np.float64], ref: NDArray[np.float64]) -> float:
    """Overall error (mean ‖e‖, mm) of the closed-form fit of `centres` onto `ref`, (n, 3) mm, as `register`
    fits them: Kabsch, or for (nearly) collinear centres (s2/s1 < `COLLINEAR_RATIO`) the line fit, so the
    criterion the study ranks by is the one its table prints."""
    sv = centred_singular_values(centres)
    if sv[0] <= 0.0 or sv[1] / sv[0] < COLLINEAR_RATIO:
        R, t = line_fit(centres, ref)
    else:
        R, t = kabsch(centres, ref)
    return float(np.mean(np.linalg.norm(centres @ R.T + t - ref, axis=1)))


def filter_study(
    bursts: Mapping[str, Sequence[NDArray[np.uint8]]],
    detect: Detector,
    K: ArrayLike,
    dist: ArrayLike,
    board: Board,
    candidates: Sequence[FilterSpec] = DEFAULT_FILTERS,
    *,
    p_reference_mm: Mapping[str, ArrayLike] | None = None,
    reference: str = "tracker",
    method: Method = "svd",
    allow_degenerate: bool = True,
    workers: int = 1,
    resamples: int = 500,
    confidence: float = 0.95,
    seed: int = 0,
    measure_cost: bool = False,
    max_groups: int = 4,
) -> FilterStudy:
    """Compare `candidates` on per-stop bursts (stop id → (H, W) uint8 frames of a static board).

    `detect(u8, f32)` returns (board.n_corners, 2) px in object-point order or None; `K` (3, 3) px and
    `dist` (OpenCV order) are the location's camera model. `p_reference_mm` (stop → (3,) mm in the
    reference's frame: tracker readings, or the board centre the robot places) switches the criterion to
    the overall detection error after registration (`method`); `reference` names it in the report.
    Each candidate uses the first `max_groups` disjoint groups of every stop (N = 1 spatial filters on
    single frames would otherwise cost a detection per frame).
    Paired bootstrap: `resamples` draws of the stops with replacement (seeded by `seed`); 0 disables the
    uncertainty (every candidate then counts as distinct). Costs come from the cost model (`cost_ops_per_px`);
    `measure_cost` also times the filters on this machine, for information only (`measured_ms`): no
    decision uses it. The figures do not depend on `workers`.
    """
    if not bursts:
        raise InvalidInputError("the filter study needs at least one stop burst")
    if not candidates:
        raise InvalidInputError("the filter study needs at least one candidate filter")
    camera = Camera.of(np.asarray(K, dtype=np.float64).reshape(3, 3), np.asarray(dist, dtype=np.float64).ravel(),
                       board)
    sums = {c: CandidateSums() for c in candidates}
    measured: dict[FilterSpec, float] = {}
    measured_decode: float | None = None
    # Each stop's burst is taken from `bursts` once (a lazy mapping decodes it on access) and dropped before the
    # next is taken, so one burst is in memory at a time: no loop variable keeps the last one alive.
    for stop in bursts:
        frames = list(bursts[stop])
        if measure_cost and measured_decode is None:
            measured_decode, measured = _measure_costs(frames, candidates)
        add_stop(sums, candidates, stop, frames, detect, camera, board, workers, max_groups)
        del frames

    stops = list(bursts)
    common, left_out = common_stops(sums, candidates, stops, p_reference_mm)
    crit = _Criterion(sums, p_reference_mm, common, len(stops))
    point = {c: None if c in left_out else crit.value(c, stops) for c in candidates}
    rng = np.random.default_rng(seed)
    draws = ([list(rng.choice(common, size=len(common), replace=True)) for _ in range(resamples)]
             if len(common) > 1 else [])
    boot = {c: np.array([np.nan if c in left_out or (v := crit.value(c, d)) is None else v for d in draws])
            for c in candidates}
    costs = {c: cost_ops_per_px(c) for c in candidates}
    drafts = [_result(c, crit, stops, point[c], boot[c], costs[c], measured.get(c), method, allow_degenerate,
                      left_out.get(c)) for c in candidates]
    printed = {r.spec: r.criterion_value for r in drafts if r.criterion_value is not None}  # the table's figure
    scored = [c for c in candidates if c in printed]
    leader = min(scored, key=lambda c: (printed[c], costs[c])) if scored else None
    order = sorted(scored, key=lambda c: (printed[c], costs[c]))  # the leader's order: criterion, then cost
    paired = paired_intervals(scored, leader, boot, bool(draws), confidence)
    intervals = {c: iv for c, (iv, _n) in paired.items()}
    within = marks(order, leader, intervals)
    close = [c for c in order if within.get(c)]
    best, decisive, basis = choose(leader, close, dict(printed), crit.criterion(reference), confidence, bool(draws),
                                   intervals)
    results = [dataclasses.replace(
        r, within_noise_of_leader=within.get(r.spec, False),
        vs_leader_mm=None if leader is None or r.spec not in printed else printed[r.spec] - printed[leader],
        vs_leader_interval_mm=intervals.get(r.spec), vs_leader_draws=paired.get(r.spec, (None, 0))[1])
        for r in drafts]
    return FilterStudy(tuple(results), crit.criterion(reference), reference if crit.with_ref else None, leader, best,
                       decisive, basis, decode_reference_ms(), len(draws), confidence, COST_MODEL, measured_decode,
                       tuple(common), tuple(stops))


class _Criterion:
    """The study's criterion of a candidate over a sample of stops (repeats allowed: a bootstrap draw): with
    reference points, the overall detection error (mm) of one registration of every group centre (camera
    frame, mm) to its stop's reference point (mm); without, the pooled pose scatter (mm)."""

    def __init__(self, sums: Mapping[FilterSpec, CandidateSums], p_reference_mm: Mapping[str, ArrayLike] | None,
                 common: Sequence[str], n_stops: int) -> None:
        self.sums = sums
        self.with_ref = p_reference_mm is not None
        self.refs: Mapping[str, ArrayLike] = p_reference_mm or {}
        self.common = frozenset(common)  # every candidate is scored on these stops only (`common_stops`)
        self.n_stops = n_stops

    def criterion(self, reference: str) -> str:
        """The criterion in words, naming the `reference` ("tracker", "robot") and the common set's size."""
        where = f"the {len(self.common)} of {self.n_stops} stops where every compared candidate found the board"
        if self.with_ref:
            return (f"least overall detection error (mean ‖e‖ over the filtered images of {where}, mm, after "
                    f"registration to the {reference})")
        return f"least pose scatter (RMS spread of the board centre over a stop's filtered images, {where}, mm)"

    def stops_with_ref(self, c: FilterSpec, sample: Sequence[str]) -> list[str]:
        """The stops of `sample` in the common set where `c` found the board and that have a reference point."""
        a = self.sums[c]
        return [s for s in sample if s in self.common and s in a.centres and s in self.refs]

    def points(self, c: FilterSpec, sample: Sequence[str]
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
        """Every group centre of the sampled stops (cam, mm) with its stop's reference point (mm) and an id
        "stop#k.g" (k: the place in `sample`, g: the group)."""
        a, cs, ps, ids = self.sums[c], [], [], []
        for k, s in enumerate(sample):
            if s in self.common and s in a.centres and s in self.refs:
                ref = np.asarray(self.refs[s], dtype=np.float64)
                for g, centre in enumerate(a.centres[s]):
                    cs.append(centre)
                    ps.append(ref)
                    ids.append(f"{s}#{k}.{g}")
        return np.array(cs).reshape(-1, 3), np.array(ps).reshape(-1, 3), ids

    def value(self, c: FilterSpec, sample: Sequence[str]) -> float | None:
        """The criterion (mm) of `c` over `sample`; None with fewer than 3 referenced stops or no scatter."""
        a = self.sums[c]
        if self.with_ref:
            if len(set(self.stops_with_ref(c, sample))) < 3:
                return None
            cs, ps, _ = self.points(c, sample)
            return _overall(cs, ps)
        ss = sum(a.pose_ss.get(s, 0.0) for s in sample if s in self.common)
        dof = sum(a.pose_dof.get(s, 0) for s in sample if s in self.common)
        return math.sqrt(ss / dof) if dof else None


def _registration(c: FilterSpec, crit: _Criterion, stops: Sequence[str], method: Method, allow_degenerate: bool,
                  notes: list[str]) -> Registration | None:
    """The registration of every filtered image of `c` to its stop's reference (mm), None (and why, appended to
    `notes`) with fewer than 3 referenced stops or degenerate geometry."""
    have = crit.stops_with_ref(c, stops)
    if len(have) < 3:
        notes.append(f"only {len(have)} stops detected with this filter among the common set; registration needs 3")
        return None
    cs, ps, ids = crit.points(c, stops)
    try:
        return register(cs, ps, stops=[i.split("#")[0] + "/" + i.split(".")[-1] for i in ids], method=method,
                        allow_degenerate=allow_degenerate)
    except (DegenerateGeometryError, InvalidInputError) as exc:
        notes.append(f"no registration: {exc}")
        return None


def _result(c: FilterSpec, crit: _Criterion, stops: Sequence[str], point: float | None, boot: NDArray[Any],
            cost: float, measured_ms: float | None, method: Method, allow_degenerate: bool,
            left_out: str | None = None) -> FilterResult:
    """The figures of candidate `c` (module docstring) from its sums, its criterion over the common set
    (`point`, mm; None when `left_out` says why it is not compared) and its bootstrap draws (`boot`, mm; NaN:
    not computable in that draw). Its scatters and reprojection RMS are over all its own images; the marks
    against the leader are set by `filter_study` once every candidate's printed criterion is known."""
    a = crit.sums[c]
    notes = []
    if a.short:
        notes.append(f"left out at stops with fewer than {c.n_frames} frames: {a.short}")
    if a.groups and a.detected < a.groups:
        notes.append(f"the board was found in {a.detected} of {a.groups} filtered images")
    if left_out:
        notes.append(left_out)
    reg = (_registration(c, crit, stops, method, allow_degenerate, notes) if crit.with_ref and not left_out
           else None)
    pose_dof = sum(a.pose_dof.values())
    shifts = [d[seen(d)] for d in a.mean_corners.values()]  # the ids every group and the whole mean show
    shifts = [d for d in shifts if len(d)]
    b = boot[np.isfinite(boot)]
    return FilterResult(
        spec=c, groups=a.groups, detected=a.detected,
        corner_scatter_px=math.sqrt(a.corner_ss / a.corner_dof) if a.corner_dof else None,
        pose_scatter_mm=math.sqrt(sum(a.pose_ss.values()) / pose_dof) if pose_dof else None,
        reproj_rms_px=math.sqrt(a.reproj_ss / a.reproj_count) if a.reproj_count else None,
        corner_shift_px=(float(np.sqrt(np.mean(np.sum(np.concatenate(shifts) ** 2, axis=1)))) if shifts else None),
        registration=reg,
        criterion_value=None if left_out else (reg.overall_mm if (crit.with_ref and reg is not None) else point),
        criterion_sigma=float(np.std(b, ddof=1)) if b.size >= 10 else None,
        cost_ms=cost_reference_ms(c), cost_ratio=cost_reference_ms(c) / decode_reference_ms(),
        note="; ".join(notes) or None,
        cost_ops_per_px=cost, measured_ms=measured_ms, groups_per_stop=dict(a.groups_per_stop),
        scatter_dof=pose_dof,
    )


def averaging_of(study: FilterStudy) -> AveragingStudy:
    """The paper's frame-averaging table as a view of `study`: its plain mean×N rows (N ascending), the same
    images, figures (mm, px) and criterion as every other candidate, no detection of its own. Best N: the
    study's recommendation when it is a plain mean (never a winner by noise, `choose`), else None."""
    family = sorted((r for r in study.results if r.spec.is_plain_mean), key=lambda r: r.spec.n_frames)
    levels = tuple(LevelResult(
        n_frames=r.spec.n_frames, groups_per_stop=dict(r.groups_per_stop), detected=r.detected,
        corner_scatter_px=r.corner_scatter_px, pose_scatter_mm=r.pose_scatter_mm, reproj_rms_px=r.reproj_rms_px,
        registration=r.registration, note=r.note, scatter_dof=r.scatter_dof) for r in family)
    best = study.best.n_frames if study.best is not None and study.best.is_plain_mean else None
    return AveragingStudy(levels, best, study.criterion)


def _measure_costs(frames: Sequence[NDArray[np.generic]],
                   candidates: Sequence[FilterSpec]) -> tuple[float, dict[FilterSpec, float]]:
    """(decode ms, candidate → ms per filtered image) timed on this machine, both scaled to a 1280×960 frame:
    information beside the cost model, never an input to a decision."""
    first = np.asarray(frames[0])
    scale = COST_FRAME_PX / float(first.shape[0] * first.shape[1])
    ok, png = cv2.imencode(".png", first)
    buf = np.frombuffer(png.tobytes(), dtype=np.uint8) if ok else None
    decode = _timed_ms(lambda: cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)) * scale if buf is not None else 0.0
    costs: dict[FilterSpec, float] = {}
    for c in candidates:
        if len(frames) >= c.n_frames:
            group = frames[:c.n_frames]
            costs[c] = _timed_ms(functools.partial(c.apply, group)) * scale
    return decode, costs
