"""The refinement of a hand-eye calibration: both transforms over the reprojection of every corner.

Frames and units as in `vantage.core.handeye`: the robot reports base_from_flange F_i per stop (mm);
the unknowns are B = base_from_cam and X = flange_from_board; the corners P (board frame, mm) of stop i
project through cam_from_board_i = B⁻¹·F_i·X and the camera's intrinsics (K px, OpenCV distortion, held
fixed). `RefinementProblem.residuals` are predicted minus observed corners (px); `refine` minimises them
with scipy's ``least_squares`` (trust-region reflective, soft-L1 loss of scale `F_SCALE_PX` px), with the
analytic Jacobian `RefinementProblem.jacobian`; `refine_all` (what the hand-eye runs) by robust Gauss–Newton
to the same stationary point, scipy's only where that does not converge; `loo_one_step` re-solves without each
stop by one Gauss–Newton step, `loo_exact` to convergence, and `resolve_subsets` any subsets of the stops (the split
halves), all of them at once (`vantage.core.handeye_replicates`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.handeye_replicates import F_SCALE_PX as F_SCALE_PX  # re-exported: part of this module's API
from vantage.core.handeye_replicates import downdated_starts, gauss_newton
from vantage.core.projection import add_skew, add_skew_rows, unskewed

Mat4 = NDArray[np.float64]


def rigid(R: ArrayLike, t: ArrayLike) -> Mat4:
    """4×4 transform from a 3×3 rotation and a (3,) translation, mm."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T: ArrayLike) -> Mat4:
    """Inverse of a rigid 4×4 transform (or a stack (n, 4, 4))."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


@dataclass
class RefinementProblem:
    """The refinement's data: base_from_flange F (n, 4, 4), object points P (N, 3) mm, observed corners
    (n, N, 2) px, K, dist; a start (B0, X0). Parameters x (12,): ω_B, δt_B, ω_X, δt_X with
    B = [R_B0·Rod(ω_B) | t_B0 + δt_B], X likewise."""

    F: NDArray[np.float64]
    P: NDArray[np.float64]
    observed: NDArray[np.float64]
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    B0: Mat4
    X0: Mat4
    #: (n, N) the corners each stop sees: a partial view (ChArUco, or cut by the image border) has NaN rows in
    #: `observed` for the others, which count neither in the residuals nor in the Jacobian (set from `observed`)
    seen: NDArray[np.bool_] = field(init=False)

    def __post_init__(self) -> None:
        obs = np.asarray(self.observed, dtype=np.float64)
        self.seen = np.asarray(np.isfinite(obs).all(axis=-1), dtype=np.bool_)
        self.observed = np.where(self.seen[..., None], obs, 0.0)

    def _mask(self, rows: NDArray[np.bool_] | None) -> NDArray[np.float64]:
        """(m,) 1 for the u, v rows of a seen corner, 0 for an unseen one (the residuals' order)."""
        seen = self.seen if rows is None else self.seen[rows]
        return np.repeat(seen.ravel(), 2).astype(np.float64)

    def transforms(self, x: NDArray[np.float64]) -> tuple[Mat4, Mat4]:
        B = rigid(self.B0[:3, :3] @ cv2.Rodrigues(x[0:3])[0], self.B0[:3, 3] + x[3:6])
        X = rigid(self.X0[:3, :3] @ cv2.Rodrigues(x[6:9])[0], self.X0[:3, 3] + x[9:12])
        return B, X

    def jacobian_numeric(self, x: NDArray[np.float64], rows: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """(m, 12) forward differences of `residuals` (the check of `jacobian`)."""
        F = self.F if rows is None else self.F[rows]
        steps = np.array([1e-6] * 3 + [1e-4] * 3 + [1e-6] * 3 + [1e-4] * 3)  # rad, mm
        poses = []
        for j in range(12):
            xj = x.copy()
            xj[j] += steps[j]
            B, X = self.transforms(xj)
            poses.append(invert(B) @ F @ X)
        B, X = self.transforms(x)
        base = project_corners(invert(B) @ F @ X, self.P, self.K, self.dist)
        moved = project_corners(np.concatenate(poses), self.P, self.K, self.dist).reshape(12, *base.shape)
        J: NDArray[np.float64] = ((moved - base) / steps[:, None, None, None]).reshape(12, -1).T
        return J * self._mask(rows)[:, None]

    def jacobian(self, x: NDArray[np.float64], rows: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """(m, 12) analytic Jacobian of `residuals`: OpenCV's ∂(u, v)/∂p of every camera-frame corner p,
        times ∂p/∂x. With R_B = R_B0·Rod(ω_B), p = R_Bᵀ(q − t_B), q = F·(R_X·P + t_X):
        ∂p/∂ω_B = [p]×, ∂p/∂t_B = −R_Bᵀ, ∂p/∂ω_X = −R_Bᵀ·R_F·R_X·[P]×, ∂p/∂t_X = R_Bᵀ·R_F (to first
        order in ω, which stays small: the refinement starts at the closed-form answer)."""
        F = self.F if rows is None else self.F[rows]
        B, X = self.transforms(x)
        RB, tB, RX, tX = B[:3, :3], B[:3, 3], X[:3, :3], X[:3, 3]
        n, N = len(F), len(self.P)
        q_flange = self.P @ RX.T + tX  # (N, 3)
        q = (q_flange @ F[:, :3, :3].reshape(-1, 3).T).reshape(N, n, 3).transpose(1, 0, 2) + F[:, None, :3, 3]
        p = (q - tB) @ RB  # R_Bᵀ v = v @ R_B, (n, N, 3)
        _, jac = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), unskewed(self.K), self.dist)
        duv = jac[:, 3:6].reshape(n, N * 2, 3)  # ∂(u, v)/∂tvec = ∂(u, v)/∂p, rows u, v per corner
        if self.K[0, 1]:  # OpenCV leaves γ out: ∂u/∂p += γ·∂y''/∂p, as `residuals` (project_points) has it
            duv = add_skew_rows(np.array(duv, dtype=np.float64).reshape(n, N, 2, 3), self.K).reshape(n, N * 2, 3)
        RbtRf = RB.T @ F[:, :3, :3]  # (n, 3, 3)
        # a·[v]× = a × v for a row a: the skew-matrix blocks are cross products.
        J = np.concatenate([
            np.cross(duv.reshape(n, N, 2, 3), p[:, :, None, :]),
            (duv.reshape(-1, 3) @ -RB.T).reshape(n, N, 2, 3),
            -np.cross((duv @ (RbtRf @ RX)).reshape(n, N, 2, 3), self.P[None, :, None, :]),
            (duv @ RbtRf).reshape(n, N, 2, 3),
        ], axis=-1)  # (n, N, 2, 12)
        out: NDArray[np.float64] = J.reshape(-1, 12)
        return out if self.seen.all() else out * self._mask(rows)[:, None]

    def residuals(self, x: NDArray[np.float64], rows: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        B, X = self.transforms(x)
        F = self.F if rows is None else self.F[rows]
        obs = self.observed if rows is None else self.observed[rows]
        r = (project_corners(invert(B) @ F @ X, self.P, self.K, self.dist) - obs).ravel()
        return r if self.seen.all() else r * self._mask(rows)


def project_points(p_cam_mm: ArrayLike, K: ArrayLike, dist: ArrayLike) -> NDArray[np.float64]:
    """(..., 2) px of camera-frame points (..., 3) mm through K and OpenCV distortion (k1 k2 p1 p2 [k3 [k4 k5
    k6]]): the model of cv2.projectPoints with K[0, 1] = γ honoured (`vantage.core.projection`), vectorised in
    numpy (longer models go to OpenCV, its γ put back by `add_skew`)."""
    p = np.asarray(p_cam_mm, dtype=np.float64)
    Km = np.asarray(K, dtype=np.float64)
    d = np.asarray(dist, dtype=np.float64).ravel()
    if d.size not in (0, 4, 5, 8):
        uv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), unskewed(Km), d)
        out = uv.reshape(*p.shape[:-1], 2).astype(np.float64, copy=False)
        return add_skew(out, Km) if Km[0, 1] else out
    k = np.zeros(8)
    k[:d.size] = d
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    x = p[..., 0] / p[..., 2]
    y = p[..., 1] / p[..., 2]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xy2 = 2 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2
    return np.stack([Km[0, 0] * xd + Km[0, 1] * yd + Km[0, 2], Km[1, 1] * yd + Km[1, 2]], axis=-1)


def project_corners(cam_from_board: NDArray[np.float64], object_points_mm: ArrayLike, K: ArrayLike,
                    dist: ArrayLike) -> NDArray[np.float64]:
    """(n, N, 2) px: the board's (N, 3) object points (mm) through each (n, 4, 4) cam_from_board pose."""
    P = np.asarray(object_points_mm, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(cam_from_board, dtype=np.float64)
    # X_cam = R·X_board + t for every pose in one (N, 3) @ (3, 3n) product (a batched 3 × 3 matmul is slower).
    pts = (P @ T[:, :3, :3].reshape(-1, 3).T).reshape(len(P), len(T), 3).transpose(1, 0, 2)
    return project_points(pts + T[:, None, :3, 3], K, dist)


def refine(problem: RefinementProblem, x0: NDArray[np.float64] | None = None,
           rows: NDArray[np.bool_] | None = None) -> Any:
    from scipy.optimize import least_squares  # here: scipy.optimize costs every importer ≈ 50 MB

    return least_squares(problem.residuals, np.zeros(12) if x0 is None else x0, jac=problem.jacobian, args=(rows,),
                         loss="soft_l1", f_scale=F_SCALE_PX, method="trf", tr_solver="exact",
                         xtol=1e-9, ftol=1e-9, gtol=1e-9, max_nfev=100)


#: Gauss–Newton steps of the full refinement (`refine_all`) before scipy's `refine` takes over.
REFINE_MAX_STEPS = 12


@dataclass
class Refined:
    """`refine_all`'s answer, read as scipy's result is: the parameters `x` (12,) rad and mm, the Jacobian `jac`
    (m, 12) px per rad or mm scaled as scipy scales it for the robust loss, `success`, `message`."""

    x: NDArray[np.float64]
    jac: NDArray[np.float64]
    success: bool = True
    message: str = "converged: the Gauss–Newton step is below LOO_STEP_TOL"


def refine_all(problem: RefinementProblem) -> Any:
    """The refinement over every stop from the problem's start (x = 0): robust Gauss–Newton on the soft-L1 cost
    (`handeye_replicates.gauss_newton`, one replicate keeping every stop, until the step is below `LOO_STEP_TOL`)
    — the stationary point `refine` approaches: scipy stops once its trust region has shrunk below `xtol`, on
    30 stops ≈ 1e-8 rad or mm short of it — with scipy's `jac`: the analytic Jacobian scaled by
    √(ρ′ + 2ρ″·(r/f)²) = (1 + (r/f)²)^−¾. Where it does not converge (a start far off, a singular step), scipy's
    `refine`, as before. Units as `RefinementProblem`."""
    n = len(problem.F)
    xs, converged = gauss_newton(problem, np.zeros((1, 12)), np.ones((1, n), dtype=bool), REFINE_MAX_STEPS,
                                 LOO_STEP_TOL)
    x = xs[0]
    if not (converged[0] and np.all(np.isfinite(x))):
        return refine(problem)
    r = problem.residuals(x)
    return Refined(x, problem.jacobian(x) * ((1.0 + (r / F_SCALE_PX) ** 2) ** -0.75)[:, None])


def loo_one_step(problem: RefinementProblem, x: NDArray[np.float64], J: NDArray[np.float64], r: NDArray[np.float64],
                  n: int, per_stop: int) -> list[NDArray[np.float64]]:
    """Parameters without each stop: one Gauss–Newton step from x with that stop's rows removed."""
    # einsum, not BLAS: OpenBLAS's threads on these thin products cost more than they save on a busy machine
    H = np.einsum("ij,ik->jk", J, J)
    g = np.einsum("ij,i->j", J, r)
    out = []
    for i in range(n):
        sl = slice(i * per_stop, (i + 1) * per_stop)
        Ji, ri = J[sl], r[sl]
        Hi = H - Ji.T @ Ji
        gi = g - Ji.T @ ri
        out.append(x - np.linalg.lstsq(Hi, gi, rcond=None)[0])
    return out


#: Gauss–Newton steps of an exact leave-one-out re-solve before it falls back to `refine`; and the step (rad,
#: mm: the parameters' own units) below which it has converged.
LOO_MAX_STEPS = 8
LOO_STEP_TOL = 1e-7


def loo_exact(problem: RefinementProblem, x: NDArray[np.float64], J: NDArray[np.float64], r: NDArray[np.float64],
              n: int, per_stop: int) -> list[NDArray[np.float64]]:
    """Parameters without each stop, re-solved to convergence: from the one-step estimate (one Newton step from
    the full solution `x` on the other stops' cost: `handeye_replicates.downdated_starts`; where that is singular,
    `loo_one_step` on the full solution's Jacobian `J` and weighted residuals `r`), robust Gauss–Newton on the
    kept stops — the gradient Jᵀ·ρ′·r of the soft-L1 cost and its Gauss–Newton Hessian recomputed each step
    (`handeye_replicates.normal_equations`: the step's fixed point is the stationary point `refine` finds) —
    until the step is below `LOO_STEP_TOL`; a stop that does not converge in `LOO_MAX_STEPS` is re-solved by
    `refine`. All n re-solves step together (`handeye_replicates.gauss_newton`)."""
    keep = ~np.eye(n, dtype=bool)
    starts = downdated_starts(problem, x)
    singular = ~np.isfinite(starts).all(axis=1)
    if singular.any():
        starts[singular] = np.array(loo_one_step(problem, x, J, r, n, per_stop))[singular]
    return resolve_subsets(problem, starts, keep, x)


def resolve_subsets(problem: RefinementProblem, starts: NDArray[np.float64], keep: NDArray[np.bool_],
                    x: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """Parameters (12,) of each subset of the stops (`keep` (m, n)) re-solved from its start (`starts` (m, 12)) by
    robust Gauss–Newton (`loo_exact`); one not converged in `LOO_MAX_STEPS` steps is finished by `refine`, and one
    that ends non-finite is re-solved by `refine` from the full solution `x`."""
    xs, converged = gauss_newton(problem, starts, keep, LOO_MAX_STEPS, LOO_STEP_TOL)
    out = []
    for x_i, ok, rows in zip(xs, converged, keep, strict=True):
        if not ok:
            x_i = refine(problem, x_i, rows).x
        if not np.all(np.isfinite(x_i)):
            x_i = refine(problem, x, rows).x
        out.append(x_i)
    return out


@dataclass
class RefinementFailure:
    """A refinement that raised: the closed-form start stands."""

    message: str
    success: bool = False
    x: NDArray[np.float64] = field(default_factory=lambda: np.full(12, np.nan))
    jac: NDArray[np.float64] = field(default_factory=lambda: np.full((1, 12), np.nan))


def robust_weights(r: NDArray[np.float64]) -> NDArray[np.float64]:
    """√ρ'(z) of soft_l1 at each residual (z = (r/f)²): the factor scipy applies to residuals and Jacobian rows."""
    z = (r / F_SCALE_PX) ** 2
    return (1.0 + z) ** -0.25
