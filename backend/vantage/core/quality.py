"""Quality verdict of a calibration: each figure with its threshold, worst views first, warnings.

Figures (thresholds are the defaults of `assess`):
- RMS reprojection error, px: good below 0.5 px.
- Confidence of f and c: 3σ relative to the value (3σ(fx)/fx …), good below 5 %.
- Coverage (advice): the image cut into a 10 × 10 grid, the fraction of cells holding at least one
  corner of any view (as OpenCV's interactive calibration app bins them); recommended from 0.75. The
  counts come back for a heatmap, rows = image v, columns = image u.
- Views (advice): 10–20 recommended (Zhang's paper); fewer is advice while the σ checks pass, and bad
  when one of them fails (then too few views is the likely cause); more is fine.
- Distortion model (a notice): when the model was chosen by the data and k3 dropped (σ_k3 > |k3|), the
  check `dist_model` names k3 and σ_k3 (value σ_k3, threshold |k3|).
- Per view: RMS sorted worst first; a warning when a view's board is seen within `edge_on_deg` of
  edge-on (its pose is ill-conditioned even when OpenCV converges) or its RMS is over 3× the median.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vantage.core.calibration import CalibrationResult

#: "advice": below a recommendation, informational only — the calibration has not failed.
Status = Literal["good", "bad", "fixed", "advice"]
Kind = Literal["limit", "advice"]


@dataclass(frozen=True)
class Check:
    """One figure of the verdict: `value` against `threshold` (same unit), `status`, a sentence stating both,
    whether it is a limit or advice (`kind`), and what to do when it is not good (`action`)."""

    name: str
    value: float
    threshold: float
    status: Status
    message: str
    kind: Kind = "limit"
    action: str = ""


@dataclass
class Verdict:
    """All checks; `ok` when none is bad (advice never makes a verdict fail). `coverage_counts` (grid, grid)
    corners per cell (rows = v)."""

    checks: list[Check]
    coverage_counts: NDArray[np.int64]
    worst_views: list[tuple[str, float]]
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.status != "bad" for c in self.checks)

    def check(self, name: str) -> Check:
        return next(c for c in self.checks if c.name == name)

    def as_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "checks": {c.name: {"value": c.value, "threshold": c.threshold, "status": c.status,
                                "message": c.message, "kind": c.kind, "action": c.action} for c in self.checks},
            "coverage_counts": self.coverage_counts.tolist(),
            "worst_views": [{"name": n, "rms_px": r} for n, r in self.worst_views],
            "warnings": list(self.warnings),
        }


def _larger_sigma(analytic: float, resampled: float | None) -> tuple[float, str]:
    """The σ a check uses and its name: the resampled one where it is larger than the analytic one."""
    if resampled is not None and resampled > analytic:
        return float(resampled), "resampled σ, larger than the analytic"
    return float(analytic), "analytic σ" + (", larger than the resampled" if resampled is not None else "")


def coverage_counts(points_px: NDArray[np.float64], image_size: tuple[int, int], grid: int = 10) -> NDArray[np.int64]:
    """(grid, grid) counts of `points_px` (n, 2) px per cell of the image cut into grid × grid cells."""
    w, h = image_size
    p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    inside = (p[:, 0] >= -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < h - 0.5)
    p = p[inside]
    iu = np.clip(((p[:, 0] + 0.5) * grid / w).astype(int), 0, grid - 1)
    iv = np.clip(((p[:, 1] + 0.5) * grid / h).astype(int), 0, grid - 1)
    counts = np.zeros((grid, grid), dtype=np.int64)
    np.add.at(counts, (iv, iu), 1)
    return counts


def judge(rms_px: float, params: dict[str, float], std: dict[str, float | None],
          counts: NDArray[np.int64] | None, n_views: int, *, rms_good_px: float = 0.5,
          conf_max_rel: float = 0.05, coverage_min: float = 0.75, views_min: int = 10,
          views_max: int = 20, std_resampled: Mapping[str, float | None] | None = None) -> list[Check]:
    """The checks of a calibration from its figures: overall RMS (px), the values (px) and 1σ (px, None =
    held fixed) of fx, fy, cx, cy, the coverage counts (None: unknown, no check) and the number of views.
    With `std_resampled` (px) the σ checks use the larger of it and the analytic σ and say which.

    RMS and the 3σ confidences are limits (`kind` "limit", status "bad" past them). Coverage and the number
    of views are advice: they say how a calibration could be made more robust, and below the
    recommendation their status is "advice", not "bad" — except too few views while a confidence check
    fails, which is then the likely cause ("bad"). Every message states the measured value and the limit;
    `action` what to do when the check is not good.
    """
    checks = [_rms_check(rms_px, rms_good_px)]
    for key in ("fx", "fy", "cx", "cy"):
        checks.append(_conf_check(key, params[key], std.get(key), conf_max_rel, (std_resampled or {}).get(key)))
    conf = [c for c in checks if c.name.startswith("conf_") and c.status != "fixed"]
    if counts is not None:
        frac = float(np.count_nonzero(counts)) / counts.size
        ok = frac >= coverage_min
        checks.append(Check(
            "coverage", frac, coverage_min, "good" if ok else "advice",
            f"corners fall in {np.count_nonzero(counts)} of {counts.size} image cells ({100 * frac:.0f} %; "
            f"recommended ≥ {100 * coverage_min:.0f} %)",
            kind="advice",
            action="" if ok else ("the distortion in the empty cells (white in the heatmap) is extrapolated, not "
                                  "measured: add views with the board in those parts of the image")))
    worst = max(conf, key=lambda c: c.value, default=None)
    few = n_views < views_min
    sigma_bad = worst is not None and worst.status == "bad"
    if not few:
        status: Status = "good"
        message = f"{n_views} views ({views_min}–{views_max} recommended)"
        action = ""
    else:
        status = "bad" if sigma_bad else "advice"
        message = f"{n_views} views, fewer than the {views_min} recommended ({views_min}–{views_max})"
        if worst is not None:
            message += (f"; the largest 3σ of f and c is {100 * worst.value:.2f} % ({worst.name[5:]}, limit "
                        f"{100 * conf_max_rel:.0f} %)")
        if sigma_bad:
            action = "the intrinsics are not determined well enough: add views with the board at new orientations"
        else:
            action = ("the σ are within their limits, so the intrinsics are determined; more views would add "
                      "margin against a bad view")
    checks.append(Check("n_views", float(n_views), float(views_min), status, message, kind="advice",
                        action=action))
    return checks


def _rms_check(rms_px: float, limit_px: float) -> Check:
    ok = rms_px < limit_px
    return Check("rms_px", rms_px, limit_px, "good" if ok else "bad",
                 f"RMS reprojection error {rms_px:.3f} px ({'below' if ok else 'not below'} the {limit_px} px limit)",
                 action="" if ok else ("exclude the worst views (the bars on the left, worst first) if they are "
                                       "blurred or mis-detected, or try another distortion model"))


def _conf_check(key: str, value: float, sigma: float | None, limit_rel: float,
                resampled: float | None = None) -> Check:
    if sigma is None:
        return Check(f"conf_{key}", 0.0, limit_rel, "fixed", f"{key} held fixed (no σ)")
    sigma, which = _larger_sigma(sigma, resampled)
    rel = 3.0 * sigma / abs(value)
    ok = rel < limit_rel
    return Check(f"conf_{key}", rel, limit_rel, "good" if ok else "bad",
                 f"{key} = {value:.2f} ± {3 * sigma:.2f} px (3σ, {which}), {100 * rel:.2f} % of the value "
                 f"(limit {100 * limit_rel:.0f} %)",
                 action="" if ok else ("add views with the board tilted in different directions and reaching the "
                                       "image edges"))


def assess(result: CalibrationResult, *, rms_good_px: float = 0.5, conf_max_rel: float = 0.05,
           coverage_min: float = 0.75, views_min: int = 10, views_max: int = 20, grid: int = 10,
           edge_on_deg: float = 75.0, std_resampled: Mapping[str, float | None] | None = None) -> Verdict:
    """The verdict on `result` with the thresholds given (units as named: px, fraction, count, degrees).

    `std_resampled` (px, e.g. the jackknife σ of `vantage.core.resampling`): the σ checks then use the
    larger of it and the analytic σ, and their messages say which one that was.
    """
    pts = np.concatenate([v.image_points_px for v in result.views])
    counts = coverage_counts(pts, result.image_size, grid)
    n = len(result.views)
    params = {k: float(getattr(result, k)) for k in ("fx", "fy", "cx", "cy")}
    checks = judge(result.rms_px, params, dict(result.std), counts, n, rms_good_px=rms_good_px,
                   conf_max_rel=conf_max_rel, coverage_min=coverage_min, views_min=views_min, views_max=views_max,
                   std_resampled=std_resampled)
    worst = sorted(((v.name, v.rms_px) for v in result.views), key=lambda t: -t[1])
    warnings = []
    if (many := views_warning(n, views_max)) is not None:
        warnings.append(many)
    median = float(np.median([r for _, r in worst]))
    for v in result.views:
        tilt = np.degrees(v.tilt_rad)
        if tilt > edge_on_deg:
            warnings.append(f"view {v.name!r}: board seen {tilt:.1f}° from face-on (limit {edge_on_deg:.0f}°); "
                            "its pose is ill-conditioned: exclude it or take it again more face-on")
        if n >= 3 and v.rms_px > 3 * median and v.rms_px > rms_good_px:
            warnings.append(f"view {v.name!r}: RMS {v.rms_px:.3f} px is over 3× the median {median:.3f} px "
                            f"(and over the {rms_good_px} px limit); consider excluding it")
    warnings += degenerate_model_warnings(result)
    if result.k3_dropped is not None:
        checks.append(model_choice_check(*result.k3_dropped))
    return Verdict(checks=checks, coverage_counts=counts, worst_views=worst, warnings=warnings)


#: Name of the notice of a model chosen by the data (`model_choice_check`).
MODEL_CHOICE = "dist_model"


def stored_notices(stored_checks: Sequence[Mapping[str, Any]]) -> list[Check]:
    """The checks of a stored verdict (`Verdict.as_dict`'s entries, or a list of them) that `judge` cannot
    recompute from the stored figures: the model choice (its k3 and σ_k3 are of a solve not stored)."""
    return [Check(**{k: c[k] for k in ("name", "value", "threshold", "status", "message", "kind", "action")})
            for c in stored_checks if c.get("name") == MODEL_CHOICE]


def model_choice_check(k3: float, sigma_k3: float) -> Check:
    """The notice of a distortion model chosen by the data: k3 (unitless) and its 1σ in the k1k2p1p2k3
    solve, σ larger than |k3|, so the calibration is the k1k2p1p2 solve (`calibration.calibrate`).
    Advice with status "good": the model was chosen, nothing is wrong."""
    finite = bool(np.isfinite(sigma_k3))
    figures = (f"k3 = {k3:.3g} ± {sigma_k3:.2g} (1σ), σ larger than the limit |k3| = {abs(k3):.3g}" if finite
               else f"k3 = {k3:.3g} without a finite σ")
    return Check(MODEL_CHOICE, float(sigma_k3) if finite else abs(k3), abs(k3), "good",
                 f"distortion model k1k2p1p2, chosen by the data: in the k1k2p1p2k3 solve {figures}, so these "
                 "views do not determine k3; it was dropped and the camera solved without it "
                 "(name the model, analysis.dist_model or --model, to keep it)", kind="advice")


_VIEWS_WARNING = re.compile(r"^\d+ views: more than the \d+ recommended")


def views_warning(n_views: int, views_max: int = 20) -> str | None:
    """The warning for a solve over more than `views_max` views (None when it has no more)."""
    return f"{n_views} views: more than the {views_max} recommended (fine, slower)" if n_views > views_max else None


def solve_warnings(warnings: Sequence[str], n_views: int, views_max: int = 20) -> list[str]:
    """`warnings` for a solve over `n_views` views: a stored view-count warning (written for whichever solve
    was assessed) replaced by the one for this count, and each warning once, in its first place."""
    out: list[str] = []
    for w in warnings:
        if _VIEWS_WARNING.match(w):
            continue
        if w not in out:
            out.append(w)
    many = views_warning(n_views, views_max)
    return ([many] if many else []) + out


#: A distortion coefficient whose σ exceeds this multiple of its magnitude is not determined by the data
#: (OpenCV's interactive calibration app uses the same σ/|k| ≤ 1) ...
DEGENERATE_SIGMA_RATIO = 1.0
#: ... when its σ also moves the image corner by more than this, px (a coefficient that is truly ≈ 0, as
#: p1, p2 often are, always has σ > |k| and matters to nobody).
DEGENERATE_MIN_EFFECT_PX = 0.5
#: The next simpler model to suggest.
_SIMPLER = {"rational": "k1k2p1p2k3", "k1k2p1p2k3": "k1k2p1p2", "k1k2p1p2": "k1k2"}
_DIST_KEYS = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
#: Power of r² each coefficient multiplies (k4…k6 divide, with the same powers as k1…k3); 0 = tangential.
_R2_POWER = {"k1": 1, "k2": 2, "k3": 3, "k4": 1, "k5": 2, "k6": 3, "p1": 0, "p2": 0}


def _corner_effect_px(result: CalibrationResult, name: str, delta: float) -> float:
    """Approximate shift, px, of the farthest image corner when coefficient `name` changes by `delta`."""
    w, h = result.image_size
    f = max(abs(result.fx), 1e-9)
    r = max(np.hypot((u - result.cx) / f, (v - result.cy) / f) for u in (0, w - 1) for v in (0, h - 1))
    power = _R2_POWER[name]
    scale = 3 * r**2 if power == 0 else r ** (2 * power) * r
    return float(abs(delta) * scale * f)


def degenerate_coefficients(result: CalibrationResult, ratio: float = DEGENERATE_SIGMA_RATIO,
                            min_effect_px: float = DEGENERATE_MIN_EFFECT_PX) -> list[tuple[str, float, float]]:
    """(name, value, σ) of the free distortion coefficients (unitless) with σ > `ratio`·|value| whose σ
    moves the farthest image corner by more than `min_effect_px` px."""
    out = []
    for name, value in zip(_DIST_KEYS, np.asarray(result.dist, dtype=np.float64).ravel(), strict=False):
        sigma = result.std.get(name)
        if sigma is None or not np.isfinite(sigma) or sigma <= ratio * abs(float(value)):
            continue
        if _corner_effect_px(result, name, sigma) > min_effect_px:
            out.append((name, float(value), float(sigma)))
    return out


def degenerate_model_warnings(result: CalibrationResult, ratio: float = DEGENERATE_SIGMA_RATIO) -> list[str]:
    """A warning when distortion coefficients are undetermined (σ/|k| > `ratio`), suggesting a simpler model."""
    bad = degenerate_coefficients(result, ratio)
    if not bad:
        return []
    listed = ", ".join(f"{n} = {v:.4g} ± {s:.2g}" for n, v, s in bad)
    simpler = _SIMPLER.get(result.dist_model)
    return [f"distortion model {result.dist_model}: {len(bad)} coefficient(s) have σ larger than their value "
            f"({listed}; σ/|k| > {ratio:g}), so these views do not determine them and the coefficients may "
            "cancel each other" + (f"; try the simpler model {simpler}" if simpler else "")]
