"""The geometric ΔY model along a rail, beside the paper's straight line.

With the default pairing Δy = −2W·R[1,0] (README "Conventions"), and for a camera on a straight rail
re-aimed at the work area R[1,0] ≈ sin(pitch)·sin(yaw), the yaw being the angle between the rail's
normal through the aim point and the line of sight: tan(yaw) = (d − d0)/L with L the distance from the
rail to the aim point and d0 the foot of that normal. So

    ΔY(d) = A · (d − d0) / √((d − d0)² + L²)            (mm; d, d0, L in mm along the rail)

— linear near d0 (slope A/L), saturating at ±A further out: why the paper's line is good only near
its zero. Three parameters (A, d0, L > 0), fitted by least squares to the measured ΔY (mean over
views) of four or more locations; `choose` compares it with the line by the residual standard error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.errors import DegenerateGeometryError, InvalidInputError

FORMULA = "ΔY = A·(d − d0)/√((d − d0)² + L²)"
#: What an undetermined fit reports (no σ: its parameters are not fixed by the data).
UNDETERMINED = ("undetermined — the data are explained by the line: ΔY is straight over the measured locations, "
                "so A and L cannot be told apart (only A/L is fixed) and the model adds nothing to the line")
#: Reciprocal condition number of the column-scaled Jacobian below which the fit counts as undetermined:
#: √ε of float64, the precision to which a least-squares optimum (and so its covariance) is fixed.
RCOND_LIMIT = math.sqrt(float(np.finfo(np.float64).eps))


class UndeterminedFitError(DegenerateGeometryError):
    """The Jacobian at the optimum is singular to working precision: the data do not fix the parameters."""


def _determined(jac: NDArray[np.float64]) -> bool:
    """Whether the (n, 3) Jacobian has full rank to working precision: its columns scaled to unit norm (so the
    units of A, d0, L do not matter), the smallest singular value over the largest must exceed `RCOND_LIMIT`."""
    norms = np.linalg.norm(jac, axis=0)
    if not np.all(np.isfinite(jac)) or np.any(norms == 0):
        return False
    sv = np.linalg.svd(jac / norms, compute_uv=False)
    return bool(sv[-1] > RCOND_LIMIT * sv[0])


@dataclass(frozen=True)
class GeometricFit:
    """The fitted model: `A_mm`, `d0_mm` (absolute d along the rail, mm), `L_mm` (> 0), with 1σ of each
    (from the Gauss–Newton covariance scaled by the residual variance), `s_mm` the residual standard
    error √(RSS/(n − 3)), `n` the number of locations."""

    A_mm: float
    d0_mm: float
    L_mm: float
    A_se_mm: float
    d0_se_mm: float
    L_se_mm: float
    s_mm: float
    n: int

    def predict(self, d_mm: ArrayLike) -> NDArray[np.float64]:
        """ΔY (mm) at d (mm, absolute along the rail)."""
        return model_delta_y(np.asarray(d_mm, dtype=np.float64), self.A_mm, self.d0_mm, self.L_mm)


def model_delta_y(d_mm: NDArray[np.float64], A_mm: float, d0_mm: float, L_mm: float) -> NDArray[np.float64]:
    """The model's ΔY (mm) at `d_mm` (mm) for parameters A (mm), d0 (mm), L (mm)."""
    u = d_mm - d0_mm
    return A_mm * u / np.sqrt(u * u + L_mm * L_mm)


def fit_geometric(d_mm: ArrayLike, delta_y_mm: ArrayLike) -> GeometricFit:
    """Least-squares fit of the model to (d, ΔY) of n ≥ 4 locations (mm); raises `InvalidInputError` for
    fewer, `DegenerateGeometryError` when ΔY does not vary enough along d to determine three parameters,
    and `UndeterminedFitError` (its message `UNDETERMINED`, no figure in it) when the Jacobian at the
    optimum is singular to working precision — the straight line explains the data and the model's L is
    not fixed, so no σ is given (a σ of such a fit depends only on where the optimiser stopped)."""
    d = np.asarray(d_mm, dtype=np.float64).ravel()
    y = np.asarray(delta_y_mm, dtype=np.float64).ravel()
    if len(d) != len(y) or len(d) < 4:
        raise InvalidInputError(f"the geometric ΔY model has 3 parameters and needs 4 or more locations, got {len(d)}")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(y))):
        raise InvalidInputError("d or ΔY contain NaN or inf")
    span = float(np.ptp(d))
    if span <= 0:
        raise DegenerateGeometryError("all locations are at the same d; the model needs travel along the rail")
    from scipy.optimize import least_squares  # here: only this fit needs it

    slope, intercept = np.polyfit(d, y, 1)
    d0_line = -intercept / slope if slope != 0 else float(d.mean())
    best = None

    def _residuals(q: NDArray[np.float64]) -> NDArray[np.float64]:
        return model_delta_y(d, q[0], q[1], abs(q[2])) - y

    for L0 in (0.5 * span, span, 2 * span, 4 * span):  # a few starts: the fit is not convex in L
        start = np.array([slope * L0 if slope != 0 else float(np.ptp(y)), np.clip(d0_line, d.min() - 2 * span,
                                                                                   d.max() + 2 * span), L0])
        res = least_squares(_residuals, start, method="lm", max_nfev=2000)
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    A, d0, L = best.x[0], best.x[1], abs(best.x[2])
    dof = len(d) - 3
    rss = float(np.sum(best.fun**2))
    s2 = rss / dof
    jac = np.asarray(best.jac, dtype=np.float64)
    if not _determined(jac):
        raise UndeterminedFitError(UNDETERMINED)
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError as exc:
        raise DegenerateGeometryError("the measured ΔY does not determine the geometric model's 3 parameters") from exc
    if not np.all(np.isfinite(se)):
        raise DegenerateGeometryError("the measured ΔY does not determine the geometric model's 3 parameters")
    return GeometricFit(float(A), float(d0), float(L), float(se[0]), float(se[1]), float(se[2]),
                        math.sqrt(s2), len(d))


def line_s_mm(d_mm: ArrayLike, delta_y_mm: ArrayLike) -> float:
    """Residual standard error √(RSS/(n − 2)) of the least-squares line through (d, ΔY), mm (n ≥ 3)."""
    d = np.asarray(d_mm, dtype=np.float64).ravel()
    y = np.asarray(delta_y_mm, dtype=np.float64).ravel()
    if len(d) < 3:
        raise InvalidInputError(f"a line's residual error needs 3 or more locations, got {len(d)}")
    coef = np.polyfit(d, y, 1)
    return math.sqrt(float(np.sum((np.polyval(coef, d) - y) ** 2)) / (len(d) - 2))


def choose(line_s: float, geometric_s: float) -> str:
    """"geometric" or "line": the model with the smaller residual standard error (each with its own
    degrees of freedom, so the extra parameter has to earn its place)."""
    return "geometric" if geometric_s < line_s else "line"
