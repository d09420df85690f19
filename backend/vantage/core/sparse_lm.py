"""A Levenberg–Marquardt for least squares with a sparse Jacobian: finite differences grouped by the sparsity
pattern (one residual evaluation per group of columns that share no row) and steps from the n × n normal
equations, with a soft-L1 robust loss by iterative reweighting.

Units are the caller's: `fun` returns residuals (px in Vantage's adjustments), `x` the parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csc_matrix, csr_matrix

F64 = NDArray[np.float64]


def colour_groups(S: csc_matrix) -> list[NDArray[np.int64]]:
    """Columns of sparsity pattern `S` (m, n) in groups that share no row (greedy), so one residual evaluation
    gives a finite difference of every column of a group."""
    rows_of = [S.indices[S.indptr[j]:S.indptr[j + 1]] for j in range(S.shape[1])]
    groups: list[list[int]] = []
    used: list[NDArray[np.bool_]] = []
    for j, rows in enumerate(rows_of):
        for g, mask in zip(groups, used, strict=True):
            if not mask[rows].any():
                g.append(j)
                mask[rows] = True
                break
        else:
            mask = np.zeros(S.shape[0], dtype=bool)
            mask[rows] = True
            groups.append([j])
            used.append(mask)
    return [np.array(g, dtype=np.int64) for g in groups]


def grouped_differences(fun: Callable[[F64], F64], x: F64, S: csc_matrix,
                         groups: list[NDArray[np.int64]]) -> csr_matrix:
    """Forward-difference Jacobian of `fun` at `x` with pattern `S` (csc) and column `groups`: one evaluation
    per group, step √ε·max(1, |x_j|)."""
    f0 = fun(x)
    h = np.sqrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x))
    data = np.zeros(S.nnz)
    for g in groups:
        xp = x.copy()
        xp[g] += h[g]
        df = fun(xp) - f0
        for j in g:
            lo, hi = S.indptr[j], S.indptr[j + 1]
            data[lo:hi] = df[S.indices[lo:hi]] / h[j]
    return csc_matrix((data, S.indices, S.indptr), shape=S.shape).tocsr()


@dataclass
class Solution:
    """The minimiser `x`, its residuals `fun` and Jacobian `jac` (sparse), whether it converged, iterations."""

    x: F64
    fun: F64
    jac: csr_matrix
    converged: bool
    iterations: int
    message: str


def levenberg_marquardt(fun: Callable[[F64], F64], jac: Callable[[F64], csr_matrix], x0: F64, f_scale: float,
                        max_iterations: int = 100, tol: float = 1e-10) -> Solution:
    """Minimise Σ f²·ρ((r/f)²)/2 with the soft-L1 ρ(z) = 2(√(1+z) − 1) by Levenberg–Marquardt on the normal
    equations of the sparse Jacobian (iteratively reweighted: weight ρ'(z) = 1/√(1+z) per residual), Marquardt's
    diagonal damping. Stops when the relative cost decrease and the step (relative to x) are both below `tol`.

    Why not scipy's trust-region solver: with dense exact steps it takes a full SVD of the (m, n) Jacobian every
    iteration (0.3 s at 30 000 × 51), and with its sparse LSMR steps it converged linearly here (100 iterations
    without converging); the normal equations are n × n, at most a few hundred, and converge in ~10 steps."""

    def cost(r: F64) -> float:
        return float(np.sum(f_scale**2 * (np.sqrt(1 + (r / f_scale) ** 2) - 1)))

    x, r = x0.copy(), fun(x0)
    c, lam, message = cost(r), 1e-3, "the iteration limit was reached"
    J = jac(x)
    for it in range(1, max_iterations + 1):
        w = 1 / np.sqrt(1 + (r / f_scale) ** 2)
        A = np.asarray((J.T @ csr_matrix(J.multiply(w[:, None]))).toarray())
        g = J.T @ (w * r)
        diag = np.maximum(np.diag(A), 1e-12)
        while True:
            dx = np.linalg.solve(A + lam * np.diag(diag), -g)
            r_new = fun(x + dx)
            c_new = cost(r_new) if np.all(np.isfinite(r_new)) else np.inf
            if c_new <= c:
                break
            lam *= 4.0
            if lam > 1e12:
                return Solution(x, r, J, c_new - c < tol * c, it, "no step lowers the cost")
        x, r = x + dx, r_new
        small_step = np.linalg.norm(dx) <= tol * (np.linalg.norm(x) + tol)
        small_decrease = c - c_new <= tol * c or c_new <= 1e-24
        c, lam = c_new, max(lam / 3.0, 1e-9)
        J = jac(x)
        if small_step or small_decrease:
            return Solution(x, r, J, True, it, "converged")
    return Solution(x, r, J, False, max_iterations, message)
