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


def finite_vector(name: str, values: ArrayLike) -> NDArray[np.float64]:
    """`values` flattened to a float array; `InvalidInputError` naming `name` if any is NaN or inf."""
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
    d = finite_vector("d_mm", d_mm)
    y = finite_vector("delta_y_mm", delta_y_mm)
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
