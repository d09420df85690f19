"""Where the ΔY line crosses zero with the locations' σ(ΔY): the weighted line, two-point crossings, the bracket.

Units as `vantage.core.prediction`: d in mm of travel from the reference, ΔY and its σ in mm, slopes in
mm of ΔY per mm. Intervals are two-sided at a `confidence` (normal quantiles, or Fieller's interval for
the crossing of a line whose slope and intercept are correlated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.prediction import finite_vector, zero_crossing_d
from vantage.errors import DegenerateGeometryError, InvalidInputError


def normal_quantile(confidence: float) -> float:
    """Two-sided standard-normal quantile for `confidence` (0.95 → 1.96)."""
    if not 0.0 < confidence < 1.0:
        raise InvalidInputError(f"confidence must be in (0, 1), got {confidence}")
    from scipy import stats  # here, not at the top: scipy.stats costs every importer ≈ 75 MB and 0.5 s

    return float(stats.norm.ppf(0.5 + confidence / 2.0))


def fieller_interval(a: float, f: float, cov: ArrayLike, q: float) -> tuple[float, float] | None:
    """Fieller interval (mm) of the zero crossing x0 = −a/f of ΔY = a + f·x from (a, f) and their 2×2
    covariance `cov` (mm², mm²/mm, mm²/mm²): every x with (a + f·x)² ≤ q²·(var a + 2x·cov + x²·var f).

    `q` is the quantile (1.96, or a t quantile). None when the set is unbounded (f not significant at
    that level: f² ≤ q²·var f), i.e. the data do not bound the crossing.
    """
    c = np.asarray(cov, dtype=np.float64).reshape(2, 2)
    A = f * f - q * q * c[1, 1]
    if A <= 0.0:
        return None
    B = 2.0 * (a * f - q * q * c[0, 1])
    C = a * a - q * q * c[0, 0]
    disc = B * B - 4.0 * A * C
    root = math.sqrt(max(disc, 0.0))
    lo, hi = sorted(((-B - root) / (2.0 * A), (-B + root) / (2.0 * A)))
    return (lo, hi)


@dataclass(frozen=True)
class WeightedLineFit:
    """Weighted least squares ΔY = intercept + f·d with weights 1/σ(ΔY)² (d mm from the reference, ΔY mm).

    `cov` (intercept, f) is (XᵀWX)⁻¹ times `scale` = max(1, χ²/dof): when the points scatter about the
    line more than their σ allow (ΔY is not exactly linear, or σ is optimistic), the covariance grows by
    the Birge ratio and the quantile is Student's t with n − 2 dof; otherwise σ are taken as known and
    the quantile is normal.
    """

    intercept_mm: float
    f_mm_per_mm: float
    cov: NDArray[np.float64]
    chi2: float
    dof: int
    scale: float
    n: int
    confidence: float
    quantile: float

    @property
    def f_se_mm_per_mm(self) -> float:
        return float(math.sqrt(self.cov[1, 1]))

    @property
    def d0_mm(self) -> float:
        """Zero crossing of the weighted line, mm from the reference."""
        return zero_crossing_d(self.intercept_mm, self.f_mm_per_mm)

    def d0_interval_mm(self) -> tuple[float, float] | None:
        """Fieller `confidence` interval of d0 (mm), None when unbounded."""
        return fieller_interval(self.intercept_mm, self.f_mm_per_mm, self.cov, self.quantile)


def fit_line_weighted(d_mm: ArrayLike, delta_y_mm: ArrayLike, sigma_mm: ArrayLike,
                      confidence: float = 0.95) -> WeightedLineFit:
    """Weighted least squares over n ≥ 3 locations; `sigma_mm` (n,) the 1σ of each ΔY (mm, > 0).

    Raises `InvalidInputError` (fewer than 3 points, mismatched lengths, NaN, σ ≤ 0) and
    `DegenerateGeometryError` when all d are equal.
    """
    d, y, s = finite_vector("d_mm", d_mm), finite_vector("delta_y_mm", delta_y_mm), finite_vector("sigma_mm", sigma_mm)
    if not (d.size == y.size == s.size):
        raise InvalidInputError(f"{d.size} distances, {y.size} ΔY values and {s.size} σ; expected one each")
    if d.size < 3:
        raise InvalidInputError(f"a weighted line with an uncertainty needs at least 3 locations, got {d.size}")
    if np.any(s <= 0):
        raise InvalidInputError(f"σ(ΔY) must be > 0 mm, got {s.tolist()}")
    if float(np.ptp(d)) <= 1e-9 * max(1.0, float(np.max(np.abs(d)))):
        raise DegenerateGeometryError(f"all {d.size} locations are at the same d ({d[0]} mm): no slope", (0.0,))
    w = 1.0 / s**2
    X = np.column_stack([np.ones_like(d), d])
    normal = X.T @ (X * w[:, None])
    beta = np.linalg.solve(normal, X.T @ (w * y))
    resid = y - X @ beta
    chi2 = float(np.sum(w * resid**2))
    dof = d.size - 2
    scale = max(1.0, chi2 / dof)
    cov = np.asarray(np.linalg.inv(normal) * scale, dtype=np.float64)
    if scale > 1.0:
        from scipy import stats  # here, not at the top: scipy.stats costs every importer ≈ 75 MB and 0.5 s

        q = float(stats.t.ppf(0.5 + confidence / 2.0, dof))
    else:
        q = normal_quantile(confidence)
    return WeightedLineFit(intercept_mm=float(beta[0]), f_mm_per_mm=float(beta[1]), cov=cov, chi2=chi2, dof=dof,
                           scale=scale, n=int(d.size), confidence=confidence, quantile=q)


@dataclass(frozen=True)
class Crossing:
    """Where the straight line through two locations (a, b) crosses ΔY = 0, with its interval.

    `d0_mm` and the interval are in the caller's d frame (mm). `noise_interval_mm` is the Fieller interval
    from σ(ΔY) of a and b alone; `model_mm` is the curvature term — the largest |root − d0| of the
    parabolas through a, b and the nearest third location on either side of the pair (`third`: the one
    that gave it) — added to both ends: `interval_mm`. Without a third location the curvature is
    unknown: for a pair that brackets a sign change the zero still lies between them (ΔY is continuous),
    so `interval_mm` is the noise interval joined with the pair's span (`span_mm`); for an extrapolation
    it is None. Either interval is None when σ does not bound the crossing (or no σ is known).
    """

    labels: tuple[str, str]
    d0_mm: float
    noise_interval_mm: tuple[float, float] | None
    model_mm: float | None
    confidence: float
    third: str | None = None
    span_mm: tuple[float, float] | None = None

    @property
    def interval_mm(self) -> tuple[float, float] | None:
        if self.noise_interval_mm is None:
            return None
        lo, hi = self.noise_interval_mm
        if self.model_mm is not None:
            return (lo - self.model_mm, hi + self.model_mm)
        if self.span_mm is not None:
            return (min(lo, self.span_mm[0]), max(hi, self.span_mm[1]))
        return None


def crossing(a: tuple[float, float, float | None], b: tuple[float, float, float | None],
             confidence: float = 0.95) -> tuple[float, tuple[float, float] | None]:
    """Zero crossing (mm) of the line through a = (d_a mm, ΔY_a mm, σ_a mm) and b, and its Fieller interval.

    With w = (x − d_a)/(d_b − d_a) the line is (1 − w)·ΔY_a + w·ΔY_b with variance (1 − w)²σ_a² + w²σ_b²;
    the interval is every x where |line| ≤ q·σ(line). σ None gives no interval. Raises
    `DegenerateGeometryError` when ΔY_a = ΔY_b (parallel to zero) and `InvalidInputError` when d_a = d_b.
    """
    (da, ya, sa), (db, yb, sb) = a, b
    if da == db:
        raise InvalidInputError(f"the two locations for a crossing must be at different d; both at {da} mm")
    u = yb - ya
    if u == 0.0:
        raise DegenerateGeometryError("ΔY is the same at both locations: the line through them never crosses zero")
    w0 = -ya / u
    d0 = da + w0 * (db - da)
    if sa is None or sb is None:
        return d0, None
    q = normal_quantile(confidence)
    A = u * u - q * q * (sa * sa + sb * sb)
    if A <= 0.0:
        return d0, None
    B = 2.0 * ya * u + 2.0 * q * q * sa * sa
    C = ya * ya - q * q * sa * sa
    root = math.sqrt(max(B * B - 4.0 * A * C, 0.0))
    w1, w2 = (-B - root) / (2.0 * A), (-B + root) / (2.0 * A)
    lo, hi = sorted((da + w1 * (db - da), da + w2 * (db - da)))
    return d0, (lo, hi)


def _parabola_root(points: list[tuple[float, float]], near: float) -> float | None:
    """The real root nearest `near` of the parabola through three (d mm, ΔY mm) points, or None."""
    d = np.array([p[0] for p in points])
    y = np.array([p[1] for p in points])
    if len(set(d.tolist())) < 3:
        return None
    c2, c1, c0 = np.polyfit(d - near, y, 2)
    if abs(c2) < 1e-15:
        return None if c1 == 0 else near - c0 / c1
    disc = c1 * c1 - 4 * c2 * c0
    if disc < 0:
        return None
    roots = [(-c1 - math.sqrt(disc)) / (2 * c2), (-c1 + math.sqrt(disc)) / (2 * c2)]
    return float(near + min(roots, key=abs))


def _with_model_term(labels: tuple[str, str], a: LocationSigma, b: LocationSigma, others: list[LocationSigma],
                     confidence: float) -> Crossing:
    d0, noise = crossing((a.d_mm, a.delta_y_mm, a.sigma_mm), (b.d_mm, b.delta_y_mm, b.sigma_mm), confidence)
    model: float | None = None
    third = None
    lo, hi = min(a.d_mm, b.d_mm), max(a.d_mm, b.d_mm)
    # The nearest location on each side of the pair (or the nearest at all when all lie on one side).
    left = [o for o in others if o.d_mm < lo]
    right = [o for o in others if o.d_mm > hi]
    thirds = ([max(left, key=lambda o: o.d_mm)] if left else []) + ([min(right, key=lambda o: o.d_mm)] if right else [])
    if not thirds and others:
        thirds = [min(others, key=lambda o: min(abs(o.d_mm - a.d_mm), abs(o.d_mm - b.d_mm)))]
    for t in thirds:
        r = _parabola_root([(a.d_mm, a.delta_y_mm), (b.d_mm, b.delta_y_mm), (t.d_mm, t.delta_y_mm)], d0)
        if r is not None and (model is None or abs(r - d0) > model):
            model, third = abs(r - d0), t.label
    brackets = a.delta_y_mm == 0.0 or b.delta_y_mm == 0.0 or a.delta_y_mm * b.delta_y_mm < 0
    return Crossing(labels, d0, noise, model, confidence, third, (lo, hi) if brackets else None)


@dataclass(frozen=True)
class LocationSigma:
    """One location for the σ-aware predictors: d (mm, any origin), ΔY (mm) and σ(ΔY) (mm, None unknown)."""

    label: str
    d_mm: float
    delta_y_mm: float
    sigma_mm: float | None


def bracket_crossing(locations: list[LocationSigma], confidence: float = 0.95) -> Crossing | None:
    """The crossing between the two neighbours (ordered by d) where ΔY changes sign, None without one.

    ΔY is close to linear only near its zero (a sine of the yaw further out, README "Conventions"), so the
    bracketing pair predicts it better than a line through every location; the curvature term uses the
    location nearest the pair. With several sign changes the first along the rail is taken.
    """
    ordered = sorted(locations, key=lambda loc: loc.d_mm)
    for i, (a, b) in enumerate(zip(ordered, ordered[1:], strict=False)):
        if a.delta_y_mm == 0.0 or a.delta_y_mm * b.delta_y_mm < 0:
            others = ordered[:i] + ordered[i + 2:]
            return _with_model_term((a.label, b.label), a, b, others, confidence)
    return None


def two_point_crossing(locations: list[LocationSigma], reference: str, with_label: str,
                       confidence: float = 0.95) -> Crossing:
    """The paper's two-point predictor (reference and `with_label`) as a crossing with its interval; it may
    extrapolate beyond the pair. The curvature term uses the location nearest the pair."""
    by = {loc.label: loc for loc in locations}
    if reference not in by or with_label not in by:
        raise InvalidInputError(f"locations {reference!r} and {with_label!r} must both be among {sorted(by)}")
    if reference == with_label:
        raise InvalidInputError(f"the second location must differ from the reference {reference!r}")
    a, b = by[reference], by[with_label]
    others = [loc for loc in locations if loc.label not in (reference, with_label)]
    return _with_model_term((reference, with_label), a, b, others, confidence)
