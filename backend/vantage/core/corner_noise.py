"""A corner-noise model σ(view): the pooled σ of a session's residuals times a shape of the view's geometry.

Frames and units (README "Conventions"): σ is the standard deviation of one detected corner coordinate,
px, per image axis (the image's pixel frame, origin at the first pixel's centre); a view's geometry is
its cam_from_board (R, t) in the OpenCV camera frame, mm, and the board frame of OpenCV object points.

The planner can know, before any camera is mounted, two properties of every view it predicts:

* `square_px`, the board's square side at the board centre in px, before foreshortening:
  fx · square_mm / ‖R·c + t‖ (c the board centre, board frame mm). The detector's error on a corner
  grows as the square shrinks (fewer pixels of each edge to fit).
* `obliquity_deg`, the angle between the board's normal (R's third column) and the line of sight to
  the board centre, degrees; the edges of a steep view are foreshortened and its corners less sharp.

The model is σ(view) = σ_pooled · g(view) with g = (square_px / s₀)^(−a) · sec(θ)^b, where s₀ is the
session's median square_px, and a, b are fitted robustly (soft-L1 least squares on the log of each view's
residual RMS, corrected for the view's 6 pose parameters) from the session's own views. g is then scaled
so that the mean of g² over the fitted views, weighted by their corners, is 1: the pooled σ of the
residuals is kept, only its share between views changes. With fewer than `MIN_VIEWS` views, or views that
do not spread in square size and obliquity, the shape is flat (a = b = 0: the pooled σ for every view).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vantage.errors import InvalidInputError

F64 = NDArray[np.float64]

#: Fewest views with residuals for a fitted shape; below, the pooled σ serves every view.
MIN_VIEWS = 8
#: Largest exponent |a|, |b| accepted from a fit (beyond, a few views dominate it): clipped to this.
MAX_EXPONENT = 3.0


@dataclass(frozen=True)
class NoiseShape:
    """g(view) = scale · (square_px / square_ref_px)^(−a_square) · sec(obliquity)^b_oblique (module docstring).

    `square_ref_px`: px; `scale`: dimensionless (so that the fitted views' corner-weighted mean g² is 1);
    `views`: how many views the fit used (0: the flat fallback); `r2`: the fraction of the variance of the
    views' log RMS the shape explains (None for the flat shape)."""

    a_square: float = 0.0
    b_oblique: float = 0.0
    square_ref_px: float = 1.0
    scale: float = 1.0
    views: int = 0
    r2: float | None = None

    @property
    def flat(self) -> bool:
        """g ≡ 1: the pooled σ for every view."""
        return self.a_square == 0.0 and self.b_oblique == 0.0 and self.scale == 1.0

    def factor(self, square_px: F64, obliquity_deg: F64) -> F64:
        """g (dimensionless) of views of `square_px` (px) and `obliquity_deg` (degrees), any equal shapes."""
        s = np.asarray(square_px, dtype=np.float64)
        cos = np.cos(np.radians(np.clip(np.asarray(obliquity_deg, dtype=np.float64), 0.0, 89.0)))
        out: F64 = self.scale * (np.maximum(s, 1e-6) / self.square_ref_px) ** (-self.a_square) / cos ** self.b_oblique
        return out

    def to_dict(self) -> dict[str, float | int | None]:
        return {"a_square": self.a_square, "b_oblique": self.b_oblique, "square_ref_px": self.square_ref_px,
                "scale": self.scale, "views": self.views, "r2": self.r2}


def view_geometry(R: F64, t: F64, fx_px: float, square_mm: float, centre_board: F64) -> tuple[F64, F64]:
    """(square_px, obliquity_deg) of views cam_from_board `R` (…, 3, 3), `t` (…, 3) mm (OpenCV camera frame):
    the square side at the board centre `centre_board` (3,) board frame mm, px, for a lens of `fx_px` and
    squares of `square_mm`; the angle between the board normal and the line of sight, degrees."""
    c = np.einsum("...ij,j->...i", R, np.asarray(centre_board, dtype=np.float64)) + t
    dist = np.linalg.norm(c, axis=-1)
    square = fx_px * square_mm / np.maximum(dist, 1e-9)
    cos = np.abs(np.einsum("...i,...i->...", R[..., :, 2], c)) / np.maximum(dist, 1e-9)
    return square, np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))


def view_rms_px(residuals_px: F64) -> tuple[float, int]:
    """(σ estimate px per axis, corners) of one view's reprojection residuals (N, 2) px, NaN rows unseen:
    √(Σ r² / (2N − 6)), the view's 6 pose parameters taken off its degrees of freedom."""
    r = np.asarray(residuals_px, dtype=np.float64).reshape(-1, 2)
    seen = np.isfinite(r).all(axis=1)
    n = int(seen.sum())
    if 2 * n <= 6:
        raise InvalidInputError(f"a view with {n} seen corners leaves no degrees of freedom for its residual σ")
    return math.sqrt(float(np.sum(r[seen] ** 2)) / (2 * n - 6)), n


def fit_shape(square_px: Sequence[float], obliquity_deg: Sequence[float], rms_px: Sequence[float],
              corners: Sequence[int]) -> NoiseShape:
    """The `NoiseShape` of views with these geometries (px, degrees; `view_geometry`), residual σ (px per
    axis; `view_rms_px`) and seen corners: soft-L1 least squares of log rms = c − a·log(s/s₀) + b·log sec θ.
    Flat (a = b = 0) below `MIN_VIEWS` views or when the views do not spread in both properties."""
    from scipy.optimize import least_squares  # here: only a fit needs it

    s = np.asarray(square_px, dtype=np.float64)
    th = np.asarray(obliquity_deg, dtype=np.float64)
    rms = np.asarray(rms_px, dtype=np.float64)
    n = np.asarray(corners, dtype=np.float64)
    if not (len(s) == len(th) == len(rms) == len(n)):
        raise InvalidInputError(f"fit_shape: {len(s)} square sizes, {len(th)} obliquities, {len(rms)} σ and "
                                f"{len(n)} corner counts: one of each per view")
    good = np.isfinite(s) & np.isfinite(th) & np.isfinite(rms) & (s > 0) & (rms > 0) & (n > 0)
    s, th, rms, n = s[good], th[good], rms[good], n[good]
    if len(s) < MIN_VIEWS:
        return NoiseShape()
    s0 = float(np.median(s))
    X = np.column_stack([np.ones(len(s)), -np.log(s / s0), -np.log(np.cos(np.radians(np.clip(th, 0.0, 89.0))))])
    if np.std(X[:, 1]) < 0.02 or np.std(X[:, 2]) < 0.005:  # < 2 % in size, a few degrees in obliquity
        return NoiseShape()
    y = np.log(rms)
    start = np.linalg.lstsq(X, y, rcond=None)[0]
    f_scale = max(float(np.median(np.abs(y - X @ start))) * 1.4826, 1e-3)

    def misfit(p: F64) -> F64:
        out: F64 = X @ p - y
        return out

    fit = least_squares(misfit, start, loss="soft_l1", f_scale=f_scale)
    a, b = (float(np.clip(v, -MAX_EXPONENT, MAX_EXPONENT)) for v in fit.x[1:])
    resid = y - X @ np.array([fit.x[0], a, b])
    r2 = 1.0 - float(np.var(resid)) / float(np.var(y)) if np.var(y) > 0 else 0.0
    shape = NoiseShape(a_square=a, b_oblique=b, square_ref_px=s0, views=len(s), r2=r2)
    g = shape.factor(s, th)
    scale = float(1.0 / math.sqrt(np.sum(n * g**2) / n.sum()))
    return NoiseShape(a_square=a, b_oblique=b, square_ref_px=s0, scale=scale, views=len(s), r2=r2)


def weigh_normal(shape: NoiseShape | None, normal: F64, R: F64, t: F64, fx_px: float, square_mm: float,
                 centre_board: F64) -> F64:
    """`normal` (C, M, K, K), the per-stop normal equations JᵀJ of corner residuals (px) at unit σ, divided by
    each stop's g² (`NoiseShape.factor` of `view_geometry(R, t, …)`, R (C, M, 3, 3), t (C, M, 3) cam_from_board
    mm): the information of corners whose σ is σ_pooled · g. `normal` itself when `shape` is None or flat."""
    if shape is None or shape.flat:
        return normal
    g = shape.factor(*view_geometry(R, t, fx_px, square_mm, centre_board))
    out: F64 = normal / (g**2)[..., None, None]
    return out


def variance_factors(shape: NoiseShape | None, R: F64, t: F64, fx_px: float, square_mm: float,
                     centre_board: F64) -> F64 | None:
    """g² (C, M) of each stop (`weigh_normal`'s divisor; R (C, M, 3, 3), t (C, M, 3) cam_from_board mm, fx px,
    square mm, board centre (3,) board frame mm); None when `shape` is None or flat (g = 1 everywhere)."""
    if shape is None or shape.flat:
        return None
    g = shape.factor(*view_geometry(R, t, fx_px, square_mm, centre_board))
    out: F64 = g**2
    return out


def unweighted_information(weighed: F64, g2: F64, visible: NDArray[np.bool_]) -> tuple[F64, F64]:
    """(S_u, W), (C, p, p) each, of the intrinsics of an UNWEIGHTED least-squares solve (OpenCV's, the import's)
    of stops whose corners have σ = σ_pooled·g: S_u = Σ_v S_v its information per unit σ² and W = Σ_v g_v²·S_v
    the spread its residuals' noise puts there, S_v a stop's Schur complement A − B·C⁻¹·Bᵀ at unit σ (the pose
    eliminated, as `plan_propagation.intrinsics_information`), from `weigh_normal`'s normal equations
    (C, M, 6 + p, 6 + p, each stop's divided by its g², whose Schur complement is S_v / g²), `g2` (C, M) and
    `visible` (C, M): one inversion of the stops' pose blocks for both sums."""
    pose = np.where(visible[..., None, None], weighed[..., :6, :6], np.eye(6))
    B = weighed[..., 6:, :6]
    per_stop = weighed[..., 6:, 6:] - B @ np.linalg.solve(pose, np.swapaxes(B, -1, -2))
    per_stop = per_stop * (visible * g2)[..., None, None]             # S_v of the visible stops
    return per_stop.sum(axis=1), (per_stop * g2[..., None, None]).sum(axis=1)


def sandwich_covariance(information: F64, spread: F64) -> F64:
    """(C, p, p) covariance of the intrinsics of the unweighted solve per unit pooled σ² (px² per unit² of
    fx fy cx cy px and the distortion): S_u⁻¹·W·S_u⁻¹ of `unweighted_information`'s (S_u, W), each (C, p, p)
    with what the other locations add. The weighted-least-squares (Σ S_v / g_v²)⁻¹ that dividing the normal
    equations by g² gives is the covariance of a solve that weighs each view by 1/g², which the import's does
    not: by Gauss–Markov it is the smaller of the two, so it under-predicted the shared intrinsics' share of
    every location's error wherever σ differs between views. Inverted after scaling S_u to a unit diagonal
    (its columns span px and dimensionless distortion terms); a singular S_u gives its pseudo-inverse (the
    caller flags such candidates by the condition of the Schur complement)."""
    scale = np.sqrt(np.clip(np.einsum("cii->ci", information), 1e-300, None))
    outer = scale[:, :, None] * scale[:, None, :]
    inv = np.linalg.pinv(information / outer, hermitian=True) / outer
    out: F64 = inv @ spread @ inv
    out = 0.5 * (out + np.swapaxes(out, -1, -2))
    return out
