"""Image filters for a static board and the study that chooses one: temporal mean or median of N frames,
a spatial filter (Gaussian, bilateral, OpenCV's non-local means) on one frame, or a temporal mean followed
by one spatial filter.

Frames are (H, W) uint8 images in OpenCV's pixel convention; a filter turns N consecutive frames of one
stop into one float32 image of the same shape, the image a camera running that filter would deliver.

* ``mean`` N — the per-pixel mean (`vantage.core.averaging.mean_frames`): noise σ/√N, and to first order
  the board at the mean of the frames' vibration shifts.
* ``median`` N — the per-pixel median. For a monotone edge profile shifted by w_0…w_{N−1} the pixel-wise
  median is the profile shifted by median(w): one outlier frame (a vibration spike) moves it far less than
  it moves the mean. Gaussian pixel noise falls as √(π/2)·σ/√N, slower than the mean's.
* ``gaussian`` σ — `cv2.GaussianBlur` with σ px. Linear, symmetric: on a symmetric corner it adds no bias,
  on small or oblique squares it can (measured as `corner_shift_px`).
* ``bilateral`` — `cv2.bilateralFilter` (d px, σ_colour DN, σ_space px) on the float32 image.
* ``nlmeans`` — `cv2.fastNlMeansDenoising` (h DN, template and search windows px) on the rounded uint8
  image (OpenCV's implementation takes 8-bit input only).
* ``mean+gaussian`` / ``mean+bilateral`` / ``mean+nlmeans`` — the mean of N, then that spatial filter.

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
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.averaging import (
    LEVELS,
    Detector,
    board_pose,
    detect_images,
    group_burst,
    mean_frames,
    scatter_ss,
    seen,
    to_uint8,
)
from vantage.core.board import Board
from vantage.core.registration import Method, Registration, kabsch, register
from vantage.errors import DegenerateGeometryError, InvalidInputError

TEMPORAL = ("mean", "median")
SPATIAL = ("gaussian", "bilateral", "nlmeans")
KINDS = ("mean", "median", *SPATIAL, *(f"mean+{s}" for s in SPATIAL))

#: Parameters of each spatial filter: name → (default, low, high, integer?, odd?). Ranges are inclusive
#: except a low of 0, which is exclusive (a σ of 0 is no filter).
SPATIAL_PARAMS: dict[str, dict[str, tuple[float, float, float, bool, bool]]] = {
    "gaussian": {"sigma_px": (1.0, 0.0, 10.0, False, False)},
    "bilateral": {"d_px": (5, 1, 25, True, False), "sigma_color_dn": (10.0, 0.0, 255.0, False, False),
                  "sigma_space_px": (3.0, 0.0, 50.0, False, False)},
    "nlmeans": {"h_dn": (3.0, 0.0, 50.0, False, False), "template_px": (5, 3, 21, True, True),
                "search_px": (11, 3, 51, True, True)},
}
MAX_FRAMES = 1024
#: The frame size every cost is scaled to (px), the paper's camera.
COST_FRAME_PX = 1280 * 960
#: The version of the cost model (`cost_ops_per_px` and `REFERENCE_NS_PER_OP`); stored with every study.
COST_MODEL = "filter-cost/1"
#: ns per counted operation of each filter stage, measured once on the reference machine (a shared 2-core
#: x86-64 VM, load ≈ 8; best of 5 on 1280×960 uint8 frames, the stage's default parameters): shipped data, not
#: a live timing, so the cost a decision uses is the same on every machine and every run. `decode` is ns per
#: pixel of decoding one PNG of a board image. A new measurement is a new `COST_MODEL` version.
REFERENCE_NS_PER_OP: dict[str, float] = {
    "mean": 0.15, "median": 0.31, "gaussian": 0.27, "bilateral": 0.17, "nlmeans": 0.62, "decode": 12.0,
}


@dataclass(frozen=True)
class FilterSpec:
    """One candidate filter. `n_frames` ≥ 1 frames in; `spatial_params` as in `SPATIAL_PARAMS`."""

    temporal: str | None  # "mean" | "median" | None (a spatial filter on single frames)
    n_frames: int
    spatial: str | None = None  # "gaussian" | "bilateral" | "nlmeans" | None
    spatial_params: tuple[tuple[str, float], ...] = ()

    @property
    def kind(self) -> str:
        if self.temporal and self.spatial:
            return f"{self.temporal}+{self.spatial}"
        return self.temporal or self.spatial or "mean"

    @property
    def params(self) -> dict[str, float]:
        out: dict[str, float] = {}
        if self.temporal:
            out["n"] = self.n_frames
        out.update(dict(self.spatial_params))
        return out

    @property
    def name(self) -> str:
        """A short label, e.g. ``mean×8``, ``median×8``, ``gaussian σ=1 px``, ``mean×8 + nlmeans h=3``."""
        parts = []
        if self.temporal:
            parts.append(f"{self.temporal}×{self.n_frames}")
        if self.spatial:
            p = dict(self.spatial_params)
            detail = {"gaussian": f"σ={p.get('sigma_px', 0):g} px", "bilateral": f"d={p.get('d_px', 0):g}",
                      "nlmeans": f"h={p.get('h_dn', 0):g}"}[self.spatial]
            parts.append(f"{self.spatial} {detail}")
        return " + ".join(parts)

    @property
    def is_plain_mean(self) -> bool:
        return self.temporal == "mean" and self.spatial is None

    def apply(self, frames: Sequence[NDArray[np.generic]]) -> NDArray[np.float32]:
        """The filtered float32 image of `frames` (exactly `n_frames` of them, one shape and dtype)."""
        if len(frames) != self.n_frames:
            raise InvalidInputError(f"filter {self.name} takes {self.n_frames} frames, got {len(frames)}")
        if self.temporal == "median" and self.n_frames > 1:
            img = median_frames(frames)
        else:
            img = mean_frames(frames)
        p = dict(self.spatial_params)
        if self.spatial == "gaussian":
            img = cv2.GaussianBlur(img, (0, 0), sigmaX=float(p["sigma_px"]),
                                   borderType=cv2.BORDER_REFLECT).astype(np.float32, copy=False)
        elif self.spatial == "bilateral":
            img = cv2.bilateralFilter(img, int(p["d_px"]), float(p["sigma_color_dn"]),
                                      float(p["sigma_space_px"])).astype(np.float32, copy=False)
        elif self.spatial == "nlmeans":
            u8 = cv2.fastNlMeansDenoising(to_uint8(img), None, float(p["h_dn"]), int(p["template_px"]),
                                          int(p["search_px"]))
            img = u8.astype(np.float32)
        return img


def _merge(lo: int, hi: int, r: int) -> Iterator[tuple[int, int]]:
    step = r * 2
    if step < hi - lo:
        yield from _merge(lo, hi, step)
        yield from _merge(lo + r, hi, step)
        yield from ((i, i + r) for i in range(lo + r, hi - r, step))
    else:
        yield (lo, lo + r)


def _sort_pairs(lo: int, hi: int) -> Iterator[tuple[int, int]]:
    """Batcher's odd-even merge sort network over indices lo…hi (inclusive, a power-of-two span)."""
    if hi - lo >= 1:
        mid = lo + (hi - lo) // 2
        yield from _sort_pairs(lo, mid)
        yield from _sort_pairs(mid + 1, hi)
        yield from _merge(lo, hi, 1)


@functools.lru_cache(maxsize=64)
def _network(n: int) -> tuple[tuple[int, int], ...]:
    """Compare-exchange pairs that sort n values: Batcher's network for the next power of two, padded with
    +∞ (so pairs reaching past n are no-ops and are dropped)."""
    p = 1 << max(0, (n - 1).bit_length())
    return tuple((i, j) for i, j in _sort_pairs(0, p - 1) if j < n)


def median_frames(frames: Sequence[NDArray[np.generic]]) -> NDArray[np.float32]:
    """Per-pixel median (float32, same shape) of N ≥ 1 frames of one shape and dtype; for even N the mean
    of the two middle values. A sorting network of element-wise min/max (Batcher, O(N log² N) passes):
    ≈ 30 ms for 8 frames of 1280×960 uint8 here, where `np.median` over the stack takes ≈ 130 ms."""
    if len(frames) == 0:
        raise InvalidInputError("the median needs at least one frame, got none")
    a = [np.asarray(f) for f in frames]
    if any(f.shape != a[0].shape or f.dtype != a[0].dtype for f in a):
        raise InvalidInputError("frames of a median must share one shape and dtype")
    n = len(a)
    for i, j in _network(n):
        lo = np.minimum(a[i], a[j])
        a[j] = np.maximum(a[i], a[j])
        a[i] = lo
    if n % 2:
        return a[n // 2].astype(np.float32)
    return (a[n // 2 - 1].astype(np.float32) + a[n // 2].astype(np.float32)) * np.float32(0.5)


def spec_from_dict(raw: Mapping[str, Any], where: str = "filter") -> FilterSpec:
    """A `FilterSpec` from ``{"kind": "mean+gaussian", "n": 8, "sigma_px": 0.8}``; errors name `where.field`.

    `n` (frames, 1…1024) is required for kinds with a temporal part and refused for spatial-only kinds;
    spatial parameters not given take the defaults of `SPATIAL_PARAMS`.
    """
    if not isinstance(raw, Mapping):
        raise InvalidInputError(f"{where}: expected an object like {{\"kind\": \"mean\", \"n\": 8}}, "
                                f"got {type(raw).__name__}")
    kind = raw.get("kind")
    if kind not in KINDS:
        raise InvalidInputError(f"{where}.kind: unknown filter {str(kind)[:60]!r}; expected one of "
                                f"{', '.join(KINDS)}")
    temporal, _, spatial = kind.partition("+") if "+" in kind else (
        (kind, "", "") if kind in TEMPORAL else ("", "", kind))
    allowed = ({"kind"} | ({"n"} if temporal else set()) | set(SPATIAL_PARAMS.get(spatial, {})))
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise InvalidInputError(f"{where}.{unknown[0]}: unknown field for kind {kind!r}; allowed: "
                                f"{', '.join(sorted(allowed - {'kind'})) or 'none'}")
    n = 1
    if temporal:
        if "n" not in raw:
            raise InvalidInputError(f"{where}.n: missing; kind {kind!r} needs the number of frames")
        n = int(_number(raw["n"], f"{where}.n", 1, MAX_FRAMES, integer=True, odd=False, open_low=False))
    params = []
    for name, (default, lo, hi, integer, odd) in SPATIAL_PARAMS.get(spatial, {}).items():
        value = raw.get(name, default)
        params.append((name, _number(value, f"{where}.{name}", lo, hi, integer=integer, odd=odd,
                                     open_low=lo == 0)))
    return FilterSpec(temporal or None, int(n), spatial or None, tuple(params))


def _number(value: Any, where: str, lo: float, hi: float, *, integer: bool, odd: bool, open_low: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvalidInputError(f"{where}: expected a finite number, got {str(value)[:40]!r}")
    if integer and value != int(value):
        raise InvalidInputError(f"{where}: expected a whole number, got {value}")
    if (value <= lo if open_low else value < lo) or value > hi:
        low = f"> {lo:g}" if open_low else f">= {lo:g}"
        raise InvalidInputError(f"{where}: {value} is out of range; expected {low} and <= {hi:g}")
    if odd and int(value) % 2 == 0:
        raise InvalidInputError(f"{where}: expected an odd number of pixels, got {int(value)}")
    return int(value) if integer else float(value)


def parse_filters(raw: Sequence[Mapping[str, Any]], where: str = "analysis.filters") -> tuple[FilterSpec, ...]:
    """Candidates of `session.json` `analysis.filters` (1…20 distinct filters); errors name the field."""
    if isinstance(raw, (str, bytes)) or not isinstance(raw, Sequence):
        raise InvalidInputError(f"{where}: expected a list of filters, got {type(raw).__name__}")
    if not 1 <= len(raw) <= 20:
        raise InvalidInputError(f"{where}: expected 1 to 20 filters, got {len(raw)}")
    specs = tuple(spec_from_dict(r, f"{where}[{i}]") for i, r in enumerate(raw))
    seen: dict[FilterSpec, int] = {}
    for i, s in enumerate(specs):
        if s in seen:
            raise InvalidInputError(f"{where}[{i}]: the same filter as {where}[{seen[s]}] ({s.name})")
        seen[s] = i
    return specs


#: The default candidates: the frame-averaging family mean×N for N in `vantage.core.averaging.LEVELS` (the
#: averaging study is this family: same images, same criterion), the median of 8, a Gaussian and a
#: bilateral filter on single frames, and the mean of 8 with a light Gaussian. Bursts shorter than a
#: candidate's N leave it out with a note. Non-local means is opt-in (declare it in `analysis.filters`):
#: it costs 0.6–1.9 s per 1280×960 frame here (20–50 decodes), more than a camera's frame period, and
#: alone it took most of a default study's time.
DEFAULT_FILTERS: tuple[FilterSpec, ...] = parse_filters([
    *({"kind": "mean", "n": n} for n in LEVELS), {"kind": "median", "n": 8},
    {"kind": "gaussian", "sigma_px": 1.0}, {"kind": "bilateral"},
    {"kind": "mean+gaussian", "n": 8, "sigma_px": 0.8},
])


def to_dicts(specs: Sequence[FilterSpec]) -> list[dict[str, Any]]:
    """The `analysis.filters` JSON of `specs` (inverse of `parse_filters`)."""
    return [{"kind": s.kind, **s.params} for s in specs]


# --- the cost model --------------------------------------------------------------------------------------------


def _gaussian_ksize(sigma_px: float) -> int:
    """The kernel width (px) `cv2.GaussianBlur` picks for σ px on a float32 image: round(8σ + 1), made odd."""
    return int(round(sigma_px * 8 + 1)) | 1


def _stage_ops(spec: FilterSpec) -> dict[str, float]:
    """Operations per output pixel of each stage of `spec` (stage name as in `REFERENCE_NS_PER_OP`).

    mean of N: N accumulates and one scale; median of N (N > 1): one min and one max per compare-exchange of
    the sorting network (`_network`), one conversion and, for even N, the two-value mean; Gaussian σ: a
    separable kernel of k taps per axis, one multiply and one add per tap; bilateral: per neighbour in its
    disc of diameter d, a difference, a weight look-up, and a multiply-add for the sum and one for the
    weights; non-local means: per offset of the search window, an incremental patch-distance update (4), a
    weight look-up and two multiply-adds.
    """
    n = spec.n_frames
    ops: dict[str, float] = {}
    if spec.temporal == "median" and n > 1:
        ops["median"] = 2.0 * len(_network(n)) + 1.0 + (2.0 if n % 2 == 0 else 0.0)
    else:
        ops["mean"] = float(n + 1)
    p = dict(spec.spatial_params)
    if spec.spatial == "gaussian":
        ops["gaussian"] = 4.0 * _gaussian_ksize(float(p["sigma_px"]))
    elif spec.spatial == "bilateral":
        r = int(p["d_px"]) // 2
        disc = sum(1 for i in range(-r, r + 1) for j in range(-r, r + 1) if i * i + j * j <= r * r)
        ops["bilateral"] = 6.0 * disc
    elif spec.spatial == "nlmeans":
        ops["nlmeans"] = 8.0 * int(p["search_px"]) ** 2 + 2.0
    return ops


def cost_ops_per_px(spec: FilterSpec) -> float:
    """Arithmetic operations per output pixel of `spec` (the cost model `COST_MODEL`; see `_stage_ops`)."""
    return float(sum(_stage_ops(spec).values()))


def cost_reference_ms(spec: FilterSpec) -> float:
    """ms to filter one 1280×960 frame on the reference machine by the cost model (`REFERENCE_NS_PER_OP`)."""
    return sum(ops * REFERENCE_NS_PER_OP[stage] for stage, ops in _stage_ops(spec).items()) * COST_FRAME_PX * 1e-6


def decode_reference_ms() -> float:
    """ms to decode one 1280×960 PNG frame on the reference machine (`REFERENCE_NS_PER_OP["decode"]`)."""
    return REFERENCE_NS_PER_OP["decode"] * COST_FRAME_PX * 1e-6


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
            cost_ops_per_px=costs[c], measured_ms=measured.get(c),
        ))
    return FilterStudy(tuple(results), criterion, reference if with_ref else None, leader, best, decisive, basis,
                       decode_reference_ms(), len(draws), confidence, COST_MODEL, measured_decode)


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
