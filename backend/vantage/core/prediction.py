"""The paper's location predictor (eq. 4): ΔY_n = ΔY_r + f · d, and where it crosses zero.

Units in the core: `d_mm` is the travel from the reference location (mm, along the rail or as a
measured distance), ΔY in mm (the per-location displacement of `vantage.core.board`, sum or mean —
whichever the caller uses, consistently), and `f` in mm of ΔY per mm of travel. The paper prints d in
cm and f per cm (its −0.717); `f_per_cm` / `f_per_mm` and `MM_PER_CM` convert for display only.

Three ways to get f:

* `two_point`: f = (ΔY_n − ΔY_r) / d from the reference and one chosen location (the paper's way;
  Table V), kept at full precision.
* `given_f`: f taken as given (Table VI uses the printed f = −0.88 per cm).
* `fit_line`: ordinary least squares ΔY = a + f·d over all locations, with the standard errors of a
  and f, R², a t-distribution prediction interval for a new location, and the zero crossing d0 with
  both a delta-method standard error and the Fieller (inverse-prediction) confidence interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.errors import DegenerateGeometryError, InvalidInputError

MM_PER_CM = 10.0

Method = Literal["two_point", "given_f", "lstsq"]


def f_per_cm(f_mm_per_mm: float) -> float:
    """f in mm of ΔY per cm of travel (the paper's unit) from f in mm per mm."""
    return f_mm_per_mm * MM_PER_CM


def f_per_mm(f_mm_per_cm: float) -> float:
    """f in mm of ΔY per mm of travel from f in mm per cm (the paper's unit)."""
    return f_mm_per_cm / MM_PER_CM


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"{name} must be a finite number, got {value}")
    return v


def _vector(name: str, values: ArrayLike) -> NDArray[np.float64]:
    a = np.asarray(values, dtype=np.float64).ravel()
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name} contains NaN or inf: {a.tolist()}")
    return a


def two_point_f(delta_y_ref_mm: float, delta_y_other_mm: float, d_mm: float) -> float:
    """f (mm/mm) = (ΔY_other − ΔY_ref) / d from two locations `d_mm` apart (the paper's way)."""
    d = _finite("d_mm", d_mm)
    if d == 0.0:
        raise InvalidInputError("the two locations for f must be at different d; got d = 0 mm")
    return (_finite("delta_y_other_mm", delta_y_other_mm) - _finite("delta_y_ref_mm", delta_y_ref_mm)) / d


def predict_delta_y(delta_y_ref_mm: float, f_mm_per_mm: float, d_mm: ArrayLike) -> NDArray[np.float64]:
    """Predicted ΔY (mm), shape of `d_mm`: ΔY_r + f · d (eq. 4); d in mm from the reference."""
    d = np.asarray(d_mm, dtype=np.float64)
    if not np.all(np.isfinite(d)):
        raise InvalidInputError("d_mm contains NaN or inf")
    return _finite("delta_y_ref_mm", delta_y_ref_mm) + _finite("f", f_mm_per_mm) * d


def zero_crossing_d(delta_y_ref_mm: float, f_mm_per_mm: float) -> float:
    """d0 (mm from the reference) where ΔY_r + f·d = 0: the predicted optimum, −ΔY_r / f.

    Raises `DegenerateGeometryError` when f = 0 (a flat line never crosses zero, or is zero everywhere).
    """
    f = _finite("f", f_mm_per_mm)
    if f == 0.0:
        raise DegenerateGeometryError("f = 0: ΔY does not change with d, so there is no zero crossing")
    return -_finite("delta_y_ref_mm", delta_y_ref_mm) / f


@dataclass(frozen=True)
class LineFit:
    """Least-squares line ΔY = intercept + f·d over n locations (d in mm from the reference, ΔY mm).

    `f_se_mm_per_mm`, `intercept_se_mm`: standard errors (s·√((XᵀX)⁻¹)); `cov` is their 2×2 covariance
    (intercept, f) in mm², mm²/mm, mm²/mm². `s_mm` is the residual standard deviation (dof = n − 2).
    """

    intercept_mm: float
    f_mm_per_mm: float
    intercept_se_mm: float
    f_se_mm_per_mm: float
    cov: NDArray[np.float64]
    s_mm: float
    dof: int
    r2: float
    n: int
    d_mean_mm: float
    sxx_mm2: float
    confidence: float

    @property
    def t_crit(self) -> float:
        """Two-sided Student-t quantile for `confidence` at dof = n − 2."""
        from scipy import stats  # here, not at the top: scipy.stats costs every importer ≈ 75 MB and 0.5 s

        return float(stats.t.ppf(0.5 + self.confidence / 2.0, self.dof))

    def predict(self, d_mm: ArrayLike) -> NDArray[np.float64]:
        """Fitted ΔY (mm) at `d_mm` (mm), same shape."""
        return self.intercept_mm + self.f_mm_per_mm * np.asarray(d_mm, dtype=np.float64)

    def prediction_halfwidth(self, d_mm: ArrayLike) -> NDArray[np.float64]:
        """Half-width (mm) of the `confidence` prediction interval of a new location's ΔY at `d_mm`:
        t · s · √(1 + 1/n + (d − d̄)² / Sxx)."""
        d = np.asarray(d_mm, dtype=np.float64)
        return self.t_crit * self.s_mm * np.sqrt(1.0 + 1.0 / self.n + (d - self.d_mean_mm) ** 2 / self.sxx_mm2)

    @property
    def d0_mm(self) -> float:
        """Zero crossing of the fitted line, mm from the reference: −intercept / f."""
        return zero_crossing_d(self.intercept_mm, self.f_mm_per_mm)

    @property
    def d0_se_mm(self) -> float:
        """Delta-method standard error (mm) of d0 = −a/f: √(var a + d0²·var f + 2·d0·cov(a, f)) / |f|."""
        d0 = self.d0_mm
        var = self.cov[0, 0] + d0 * d0 * self.cov[1, 1] + 2.0 * d0 * self.cov[0, 1]
        return float(math.sqrt(max(var, 0.0)) / abs(self.f_mm_per_mm))

    def d0_interval_mm(self) -> tuple[float, float] | None:
        """Fieller `confidence` interval (mm) of the zero crossing, or None when it is unbounded.

        The set of d0 with |a + f·d0| ≤ t·s·√(1/n + (d0 − d̄)²/Sxx) (inverse prediction of the mean line;
        Draper & Smith §3.2). It is a finite interval only when f is significant at this level,
        g = t²·se(f)²/f² < 1; otherwise the data do not bound the optimum and None is returned.
        """
        t = self.t_crit
        f, a = self.f_mm_per_mm, self.intercept_mm
        if f == 0.0:  # a flat line never crosses zero (or is zero everywhere): nothing to bound
            return None
        g = (t * self.f_se_mm_per_mm / f) ** 2
        if g >= 1.0:
            return None
        # Solve (a + f x)² = t² s² (1/n + (x − x̄)²/Sxx) for x: a quadratic A x² + B x + C = 0.
        k = (t * self.s_mm) ** 2
        xm, sxx = self.d_mean_mm, self.sxx_mm2
        A = f * f - k / sxx
        B = 2.0 * a * f + 2.0 * k * xm / sxx
        C = a * a - k * (1.0 / self.n + xm * xm / sxx)
        disc = B * B - 4.0 * A * C
        root = math.sqrt(max(disc, 0.0))
        lo, hi = sorted(((-B - root) / (2.0 * A), (-B + root) / (2.0 * A)))
        return (lo, hi)


def fit_line(d_mm: ArrayLike, delta_y_mm: ArrayLike, confidence: float = 0.95) -> LineFit:
    """Ordinary least squares ΔY = a + f·d over n ≥ 3 locations.

    `d_mm` (n,): travel from the reference, mm; `delta_y_mm` (n,): measured ΔY, mm. Raises
    `InvalidInputError` for fewer than 3 points, mismatched lengths or NaN, and
    `DegenerateGeometryError` when all d are equal (no slope).
    """
    d = _vector("d_mm", d_mm)
    y = _vector("delta_y_mm", delta_y_mm)
    if d.size != y.size:
        raise InvalidInputError(f"{d.size} distances but {y.size} ΔY values")
    if d.size < 3:
        raise InvalidInputError(
            f"a least-squares line with an uncertainty needs at least 3 locations, got {d.size}"
        )
    if not 0.0 < confidence < 1.0:
        raise InvalidInputError(f"confidence must be in (0, 1), got {confidence}")
    n = d.size
    xm = float(d.mean())
    sxx = float(np.sum((d - xm) ** 2))
    if sxx <= 1e-12 * max(1.0, float(np.max(np.abs(d)))) ** 2:
        raise DegenerateGeometryError(f"all {n} locations are at the same d ({xm} mm): no slope", (sxx,))
    f = float(np.sum((d - xm) * (y - y.mean())) / sxx)
    a = float(y.mean() - f * xm)
    resid = y - (a + f * d)
    dof = n - 2
    ssr = float(np.sum(resid**2))
    s2 = ssr / dof
    syy = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - ssr / syy if syy > 0 else 1.0
    var_f = s2 / sxx
    var_a = s2 * (1.0 / n + xm * xm / sxx)
    cov_af = -xm * s2 / sxx
    cov = np.array([[var_a, cov_af], [cov_af, var_f]])
    return LineFit(
        intercept_mm=a, f_mm_per_mm=f, intercept_se_mm=math.sqrt(var_a), f_se_mm_per_mm=math.sqrt(var_f),
        cov=cov, s_mm=math.sqrt(s2), dof=dof, r2=r2, n=n, d_mean_mm=xm, sxx_mm2=sxx, confidence=confidence,
    )


@dataclass(frozen=True)
class LocationDeltaY:
    """One measured location: `label`, travel `d_mm` from the reference (mm) and its ΔY (mm)."""

    label: str
    d_mm: float
    delta_y_mm: float


@dataclass(frozen=True)
class RowPrediction:
    """Predicted vs measured ΔY (mm) at one location; the interval is set for the lstsq method only."""

    label: str
    d_mm: float
    predicted_delta_y_mm: float
    measured_delta_y_mm: float
    pi_low_mm: float | None = None
    pi_high_mm: float | None = None

    @property
    def residual_mm(self) -> float:
        """measured − predicted, mm."""
        return self.measured_delta_y_mm - self.predicted_delta_y_mm


@dataclass(frozen=True)
class Prediction:
    """The predictor applied to a set of locations.

    `delta_y_ref_mm` is ΔY at d = 0 used by eq. 4 (the measured reference for two_point/given_f, the fitted
    intercept for lstsq); `d0_mm` the predicted optimum (mm from the reference); `fit` the lstsq details.
    """

    method: Method
    reference: str
    delta_y_ref_mm: float
    f_mm_per_mm: float
    d0_mm: float
    rows: tuple[RowPrediction, ...]
    with_label: str | None = None
    fit: LineFit | None = None


def _reference(locations: list[LocationDeltaY], reference: str) -> LocationDeltaY:
    labels = [loc.label for loc in locations]
    if len(set(labels)) != len(labels):
        dup = sorted({x for x in labels if labels.count(x) > 1})
        raise InvalidInputError(f"location labels must be unique; repeated: {dup}")
    for loc in locations:
        if not (math.isfinite(loc.d_mm) and math.isfinite(loc.delta_y_mm)):
            raise InvalidInputError(f"location {loc.label!r} has a non-finite d or ΔY")
    for loc in locations:
        if loc.label == reference:
            return loc
    raise InvalidInputError(f"reference location {reference!r} is not among {labels}")


def predict_locations(
    locations: list[LocationDeltaY],
    reference: str,
    *,
    with_label: str | None = None,
    f_mm_per_mm: float | None = None,
    lstsq: bool = False,
    confidence: float = 0.95,
) -> Prediction:
    """Apply eq. 4 to every location; exactly one of `with_label`, `f_mm_per_mm`, `lstsq` picks f.

    `locations[i].d_mm` is measured from any origin; it is re-based on the reference (d − d_ref), so
    every returned d is mm from the reference. Raises `InvalidInputError` on an unknown label, a
    duplicate label, or not exactly one way to get f.
    """
    if sum([with_label is not None, f_mm_per_mm is not None, bool(lstsq)]) != 1:
        raise InvalidInputError("choose exactly one way to get f: a second location, a given f, or lstsq")
    ref = _reference(locations, reference)
    d_rel = np.array([loc.d_mm - ref.d_mm for loc in locations])
    measured = np.array([loc.delta_y_mm for loc in locations])
    fit: LineFit | None = None
    if lstsq:
        fit = fit_line(d_rel, measured, confidence)
        method: Method = "lstsq"
        delta_y_ref, f = fit.intercept_mm, fit.f_mm_per_mm
        d0 = fit.d0_mm
        pred = fit.predict(d_rel)
        half = fit.prediction_halfwidth(d_rel)
        rows = tuple(
            RowPrediction(loc.label, float(dd), float(p), loc.delta_y_mm, float(p - h), float(p + h))
            for loc, dd, p, h in zip(locations, d_rel, pred, half, strict=True)
        )
    else:
        delta_y_ref = ref.delta_y_mm
        if with_label is not None:
            if with_label == reference:
                raise InvalidInputError(f"the second location must differ from the reference {reference!r}")
            other = _reference(locations, with_label)
            f = two_point_f(ref.delta_y_mm, other.delta_y_mm, other.d_mm - ref.d_mm)
            method = "two_point"
        else:
            assert f_mm_per_mm is not None  # exactly one way to get f, checked above
            f = _finite("f_mm_per_mm", f_mm_per_mm)
            method = "given_f"
        d0 = zero_crossing_d(delta_y_ref, f)
        pred = predict_delta_y(delta_y_ref, f, d_rel)
        rows = tuple(
            RowPrediction(loc.label, float(dd), float(p), loc.delta_y_mm)
            for loc, dd, p in zip(locations, d_rel, pred, strict=True)
        )
    return Prediction(method=method, reference=reference, delta_y_ref_mm=float(delta_y_ref), f_mm_per_mm=float(f),
                      d0_mm=float(d0), rows=rows, with_label=with_label, fit=fit)


# --- weighted line, two-point crossings with σ(ΔY), and the bracket ------------------------------------------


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
    d, y, s = _vector("d_mm", d_mm), _vector("delta_y_mm", delta_y_mm), _vector("sigma_mm", sigma_mm)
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


@dataclass(frozen=True)
class ZeroBracket:
    """Where ΔY changes sign between two measured neighbours along the rail.

    `between` (label_a, label_b) with d_a < d_b; `d_mm` the zero of the straight line through the two
    (mm, on the same d axis as the inputs: add nothing, subtract the reference's d for d0); `f_mm_per_mm`
    the line's slope (mm of ΔY per mm of travel; None when the two share one d).
    """

    between: tuple[str, str]
    d_mm: float
    f_mm_per_mm: float | None


def zero_bracket(locations: list[LocationDeltaY]) -> ZeroBracket | None:
    """The zero crossing of ΔY by linear interpolation between the two neighbours (ordered by `d_mm`) where
    it changes sign; None when no two neighbours bracket a zero.

    `locations`: each with its d (mm, any common origin) and ΔY (mm, sum or mean — consistently). ΔY is
    close to linear only near its zero (a sine of the yaw further out, README "Conventions"), so the two
    locations that bracket it predict it better than a line through every location. A location whose ΔY
    is exactly 0 is its own crossing; with several sign changes the first along the rail is taken.
    """
    ordered = sorted(locations, key=lambda loc: loc.d_mm)
    for a, b in zip(ordered, ordered[1:], strict=False):
        if a.delta_y_mm == 0:
            d = a.d_mm
        elif a.delta_y_mm * b.delta_y_mm < 0:
            d = a.d_mm + (b.d_mm - a.d_mm) * a.delta_y_mm / (a.delta_y_mm - b.delta_y_mm)
        else:
            continue
        f = (b.delta_y_mm - a.delta_y_mm) / (b.d_mm - a.d_mm) if b.d_mm != a.d_mm else None
        return ZeroBracket((a.label, b.label), float(d), None if f is None else float(f))
    return None
