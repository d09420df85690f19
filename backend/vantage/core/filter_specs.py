"""The candidate image filters for a static board and their fixed cost model: temporal mean or median of N
frames, a spatial filter (Gaussian, bilateral, OpenCV's non-local means) on one frame, or a temporal mean
followed by one spatial filter. The study that chooses one is `vantage.core.filters`, which re-exports all of
this module's public names.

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


The cost model (`cost_ops_per_px`, version `COST_MODEL`): arithmetic operations per output pixel of a filter,
and from it the ms per 1280×960 frame on the reference machine (`REFERENCE_NS_PER_OP`, a table measured once
and shipped with the code) and the ratio to decoding one PNG frame there: a pure function of the filter.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.averaging import LEVELS, mean_frames, to_uint8
from vantage.errors import InvalidInputError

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
    out = a[n // 2 - 1].astype(np.float32)  # the two middle values summed and halved in place: one float32 image
    out += a[n // 2]
    out *= np.float32(0.5)
    return out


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
