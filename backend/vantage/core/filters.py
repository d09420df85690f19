"""The study that chooses an image filter for a static board (`filter_study`), over the candidates of
`vantage.core.filter_specs` (`FilterSpec`: temporal mean or median of N frames, spatial filters, a mean then a
spatial filter; its names are re-exported here) and their fixed cost model.

The study (`filter_study`) runs every candidate on disjoint groups of N consecutive frames of every stop's
burst (a spatial-only candidate has N = 1), detects the corners and solves each group's board pose with
the location's camera model, and reports per candidate:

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

Choice: the candidate with the least criterion is the *leader*. Every candidate whose paired bootstrap
interval of (its criterion − the leader's) contains 0 is "within the noise" of the leader; the
recommendation is the cheapest (by the cost model) of the leader and those (never a winner by noise), and
`decisive` says whether the leader beats the runner-up by more than the noise.
"""

from __future__ import annotations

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
    board_pose,
    detect_images,
    group_burst,
    mean_frames,
    scatter_ss,
    seen,
    to_uint8,
)
from vantage.core.board import Board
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
from vantage.core.registration import Method, Registration, kabsch, register
from vantage.errors import DegenerateGeometryError, InvalidInputError

__all__ = [
    "COST_FRAME_PX", "COST_MODEL", "DEFAULT_FILTERS", "KINDS", "MAX_FRAMES", "REFERENCE_NS_PER_OP", "SPATIAL",
    "SPATIAL_PARAMS", "TEMPORAL", "FilterResult", "FilterSpec", "FilterStudy", "averaging_of", "choose",
    "cost_ops_per_px", "cost_reference_ms", "decode_reference_ms", "filter_study", "frames_text", "median_frames",
    "parse_filters", "spec_from_dict", "to_dicts",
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


@dataclass
class _Acc:
    groups: int = 0
    groups_per_stop: dict[str, int] = field(default_factory=dict)
    detected: int = 0
    corner_ss: float = 0.0
    corner_dof: int = 0
    reproj_ss: float = 0.0
    reproj_count: int = 0
    pose_ss: dict[str, float] = field(default_factory=dict)  # stop → Σ‖c − c̄‖² of its group centres
    pose_dof: dict[str, int] = field(default_factory=dict)
    centres: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)  # stop → group centres, mm
    mean_corners: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    short: list[str] = field(default_factory=list)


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
    """Overall error (mean ‖e‖, mm) of the closed-form (Kabsch) fit of `centres` onto `ref`, (n, 3) mm."""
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
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    dist = np.asarray(dist, dtype=np.float64).ravel()
    obj = board.object_points()
    c_board = board.centre_board()
    acc = {c: _Acc() for c in candidates}
    costs = {c: cost_ops_per_px(c) for c in candidates}
    measured: dict[FilterSpec, float] = {}
    measured_decode: float | None = None

    for stop, frames in bursts.items():
        frames = list(frames)
        if measure_cost and measured_decode is None:
            measured_decode, measured = _measure_costs(frames, candidates)
        whole = mean_frames(frames)
        ref_corners = detect(to_uint8(whole), whole)
        tasks = []
        for c in candidates:
            if len(frames) < c.n_frames:
                acc[c].short.append(stop)
                continue
            groups = group_burst(frames, c.n_frames)[:max_groups]
            tasks += [(c, g, group) for g, group in enumerate(groups)]

        found = detect_images([functools.partial(t[0].apply, t[2]) for t in tasks], detect, board, stop, workers,
                              "vantage-filter")
        per: dict[FilterSpec, list[tuple[int, NDArray[np.float64] | None]]] = {}
        for (c, g, _), corners in zip(tasks, found, strict=True):
            per.setdefault(c, []).append((g, corners))
        for c, views in per.items():
            a = acc[c]
            a.groups += len(views)
            a.groups_per_stop[stop] = len(views)
            ck, pk = [], []
            for _g, corners in views:
                if corners is None:
                    continue
                rvec, tvec, sq = board_pose(corners, obj, K, dist)
                centre = cv2.Rodrigues(rvec)[0] @ c_board + tvec
                a.detected += 1
                a.reproj_ss += sq
                a.reproj_count += int(seen(corners).sum())
                ck.append(corners)
                pk.append(centre)
                a.centres.setdefault(stop, []).append(centre)
            if ck:
                a.mean_corners[stop] = np.mean(ck, axis=0)
            if len(ck) >= 2:
                ss, dof = scatter_ss(ck)
                a.corner_ss += ss
                a.corner_dof += dof
                parr = np.array(pk)
                a.pose_ss[stop] = float(np.sum((parr - parr.mean(axis=0)) ** 2))
                a.pose_dof[stop] = len(pk) - 1
            if ref_corners is not None and stop in a.mean_corners:
                a.mean_corners[stop] = a.mean_corners[stop] - np.asarray(ref_corners, dtype=np.float64)
            else:
                a.mean_corners.pop(stop, None)
        del frames, tasks, found, per, whole

    stops = list(bursts)
    with_ref = p_reference_mm is not None
    refs: Mapping[str, ArrayLike] = p_reference_mm or {}
    if with_ref:
        criterion = (f"least overall detection error (mean ‖e‖ over the filtered images, mm, after registration "
                     f"to the {reference})")
    else:
        criterion = "least pose scatter (RMS spread of the board centre over a stop's filtered images, mm)"

    def points(c: FilterSpec, sample: Sequence[str]) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str]]:
        """Every group centre of the sampled stops (cam, mm) with its stop's reference point (mm)."""
        a, cs, ps, ids = acc[c], [], [], []
        for k, s in enumerate(sample):
            if s in a.centres and s in refs:
                ref = np.asarray(refs[s], dtype=np.float64)
                for g, centre in enumerate(a.centres[s]):
                    cs.append(centre)
                    ps.append(ref)
                    ids.append(f"{s}#{k}.{g}")
        return np.array(cs).reshape(-1, 3), np.array(ps).reshape(-1, 3), ids

    def crit(c: FilterSpec, sample: Sequence[str]) -> float | None:
        a = acc[c]
        if with_ref:
            if len({s for s in sample if s in a.centres and s in refs}) < 3:
                return None
            cs, ps, _ = points(c, sample)
            return _overall(cs, ps)
        ss = sum(a.pose_ss.get(s, 0.0) for s in sample)
        dof = sum(a.pose_dof.get(s, 0) for s in sample)
        return math.sqrt(ss / dof) if dof else None

    point = {c: crit(c, stops) for c in candidates}
    rng = np.random.default_rng(seed)
    draws = [list(rng.choice(stops, size=len(stops), replace=True)) for _ in range(resamples)] if len(stops) > 1 else []
    boot = {c: np.array([np.nan if (v := crit(c, d)) is None else v for d in draws]) for c in candidates}

    scored = [c for c in candidates if point[c] is not None]
    leader = min(scored, key=lambda c: (point[c], costs[c])) if scored else None
    alpha = (1.0 - confidence) / 2.0
    within: dict[FilterSpec, bool] = {}
    for c in scored:
        if c == leader or not draws:
            within[c] = c == leader
            continue
        assert leader is not None  # scored is not empty
        diff = boot[c] - boot[leader]
        diff = diff[np.isfinite(diff)]
        within[c] = bool(diff.size >= 10 and np.quantile(diff, alpha) <= 0.0)
    close = [c for c in scored if within.get(c)]
    best, decisive, basis = choose(leader, close, point, criterion, confidence, bool(draws))

    results = []
    for c in candidates:
        a = acc[c]
        notes = []
        if a.short:
            notes.append(f"left out at stops with fewer than {c.n_frames} frames: {a.short}")
        if a.groups and a.detected < a.groups:
            notes.append(f"the board was found in {a.detected} of {a.groups} filtered images")
        reg = None
        if with_ref:
            have = [s for s in stops if s in a.centres and s in refs]
            if len(have) >= 3:
                cs, ps, ids = points(c, stops)
                try:
                    reg = register(cs, ps, stops=[i.split("#")[0] + "/" + i.split(".")[-1] for i in ids],
                                   method=method, allow_degenerate=allow_degenerate)
                except (DegenerateGeometryError, InvalidInputError) as exc:
                    notes.append(f"no registration: {exc}")
            else:
                notes.append(f"only {len(have)} stops detected with this filter; registration needs 3")
        pose_dof = sum(a.pose_dof.values())
        shifts = [d[seen(d)] for d in a.mean_corners.values()]  # the ids every group and the whole mean show
        shifts = [d for d in shifts if len(d)]
        b = boot[c][np.isfinite(boot[c])]
        results.append(FilterResult(
            spec=c, groups=a.groups, detected=a.detected,
            corner_scatter_px=math.sqrt(a.corner_ss / a.corner_dof) if a.corner_dof else None,
            pose_scatter_mm=math.sqrt(sum(a.pose_ss.values()) / pose_dof) if pose_dof else None,
            reproj_rms_px=math.sqrt(a.reproj_ss / a.reproj_count) if a.reproj_count else None,
            corner_shift_px=(float(np.sqrt(np.mean(np.sum(np.concatenate(shifts) ** 2, axis=1))))
                             if shifts else None),
            registration=reg,
            criterion_value=reg.overall_mm if (with_ref and reg is not None) else point[c],
            criterion_sigma=float(np.std(b, ddof=1)) if b.size >= 10 else None,
            cost_ms=cost_reference_ms(c), cost_ratio=cost_reference_ms(c) / decode_reference_ms(),
            within_noise_of_leader=within.get(c, False), note="; ".join(notes) or None,
            cost_ops_per_px=costs[c], measured_ms=measured.get(c), groups_per_stop=dict(a.groups_per_stop),
            scatter_dof=pose_dof,
        ))
    return FilterStudy(tuple(results), criterion, reference if with_ref else None, leader, best, decisive, basis,
                       decode_reference_ms(), len(draws), confidence, COST_MODEL, measured_decode)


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


def frames_text(spec: FilterSpec) -> str:
    """How many frames one image of `spec` takes, in words: "8 frames per image" / "1 frame per image"."""
    return f"{spec.n_frames} frame{'s' if spec.n_frames != 1 else ''} per image"


def choose(leader: FilterSpec | None, close: Sequence[FilterSpec], point: Mapping[FilterSpec, float | None],
           criterion: str, confidence: float, resampled: bool) -> tuple[FilterSpec | None, bool, str]:
    """(recommended filter, decisive, the sentence that says why) from the `leader` (least criterion) and the
    candidates `close` to it (within the noise, the leader among them), `point` their criterion (mm).

    The recommendation is the cheapest of `close` by the cost model (`cost_ops_per_px`; ties to the smaller
    criterion, then the name): a pure function of its arguments, so the same study always gives the same
    choice. Decisive: the leader alone is within its own noise."""
    if leader is None or not close:
        return None, False, "no candidate could be scored (too few detected stops)"
    best = min(close, key=lambda c: (cost_ops_per_px(c), point[c] if point[c] is not None else math.inf, c.name))
    decisive = len(close) == 1
    lead = f"{leader.name} ({frames_text(leader)}) has the {criterion.split(' (')[0]} ({point[leader]:.4f} mm)"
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
