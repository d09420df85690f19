"""The planner's small linear algebra over stacks of stops, in few large operations.

`vantage.core.plan_propagation` eliminates each visible stop's pose from its normal equations and takes the
eigenvalues of each stop's 3×3 residual covariance; numpy's `linalg` does both one small matrix at a time (≈ 1 µs
of LAPACK per 6×6 inverse or 3×3 eigenproblem). Here the pose blocks are factored once (Cholesky) and their
triangular solves are written as whole-stack operations over the stops' axis, and the 3×3 symmetric eigenvalues
come in closed form (the trigonometric solution of the characteristic cubic) wherever that form is accurate to
`EIGENVALUE_TOLERANCE`, numpy's `eigvalsh` elsewhere. `single_threaded_product` keeps the plan's larger products
on the calling thread (in row blocks under OpenBLAS's threading cut-off). `inverse_and_condition` decides whether
the intrinsics are determined from a Frobenius bound of the condition number, the eigenvalues only where that bound
is not sure; `registration_projection` is I − A·(AᵀA)⁺·Aᵀ of the rigid motions through the diagonal AᵀA their
natural basis gives (no pseudo-inverse per candidate).

Units as `vantage.core.plan_propagation`: the normal equations JᵀJ are in px⁻² per unit corner variance over the
columns (ω rad, δt mm, intrinsics in px per px and per unit of distortion); a pose block's inverse is the pose's
covariance per unit corner variance (rad², mm² per px²); centres in mm in the tracker (`ref`) frame.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vantage.core.registration import COLLINEAR_RATIO

F64 = NDArray[np.float64]


def eliminate_poses(normal: F64, visible: NDArray[np.bool_], g: F64 | None) -> tuple[F64, F64, F64]:
    """Each visible stop's pose eliminated from `normal` (C, M, 6 + p, 6 + p) (`plan_propagation.survey`'s
    normal equations, px⁻² per unit corner variance; pose block C_m the first 6 × 6, B_m = normal[6:, :6]):
    returns D (C, M, 3, 3) = g·C_m⁻¹·gᵀ (mm² per px² of corner variance), G (C, M, 3, p) = g·C_m⁻¹·B_mᵀ and
    E (C, p, p) = Σ_m B_m·C_m⁻¹·B_mᵀ (the Schur complement's subtrahend), all zero for the stops not
    `visible` (C, M). `g` (C, M, 3, 6): ∂(board centre, mm)/∂(ω rad, δt mm) of each stop; None: D and G
    are empty (3 → 0 rows).

    C_m = L·Lᵀ (Cholesky, every stop at once); Y = L⁻¹·[g; B]ᵀ by forward substitution over the whole
    stack (the stops' axis last, so each step is one contiguous operation); then [D | G] = Y_gᵀ·[Y_g | Y_B]
    and E as one product per candidate over its 6·M rows. The same products as through C_m⁻¹ up to
    rounding. A stack with a pose block that is not numerically positive definite is done through
    `numpy.linalg.inv` instead (as before this module; a singular block raises `LinAlgError` there)."""
    C, M, K, _ = normal.shape
    p, n, stops = K - 6, 0 if g is None else 3, C * M
    Lt = _stacked_cholesky(normal, visible)                          # L[i, j] at row 6·i + j, the stops last
    if Lt is None:
        pose = np.where(visible[:, :, None, None], normal[..., :6, :6], np.eye(6))
        return _eliminate_by_inverse(normal, visible, g, pose)
    mask = visible.reshape(stops, 1, 1).astype(np.float64)
    Wt = np.empty((6, n + p, stops))                                 # [g; B]ᵀ with the stops' axis last
    if g is not None:
        Wt[:, :3] = (g.reshape(stops, 3, 6) * mask).transpose(2, 1, 0)
    Wt[:, n:] = (normal[..., 6:, :6].reshape(stops, p, 6) * mask).transpose(2, 1, 0)
    for i in range(6):
        row = Wt[i]
        for j in range(i):
            row -= Lt[6 * i + j] * Wt[j]
        row *= Lt[36 + i]                                            # 1 / L[i, i]
    Y = np.ascontiguousarray(Wt.transpose(2, 0, 1)).reshape(C, M, 6, n + p)
    rows = Y[..., n:].reshape(C, M * 6, p)
    E: F64 = np.swapaxes(rows, -1, -2) @ rows
    DG = np.swapaxes(Y[..., :n], -1, -2) @ Y                         # [D | G] (C, M, 3, 3 + p) in one product
    return DG[..., :n], DG[..., n:], E


def _stacked_cholesky(normal: F64, visible: NDArray[np.bool_]) -> F64 | None:
    """The lower Cholesky factors of every stop's pose block (`normal[..., :6, :6]`, the identity where not
    `visible`) at once, as whole-stack operations with the stops' axis last: (42, C·M), L[i, j] at row 6·i + j
    (zero above the diagonal) and 1/L[i, i] at row 36 + i; None when a block is not numerically positive
    definite (a pivot ≤ 0 or not finite: `eliminate_poses` then takes the inverses)."""
    C, M = visible.shape
    stops = C * M
    A = np.empty((6, 6, stops))                                      # the pose blocks, the stops' axis last
    A.reshape(6, 6, C, M)[...] = normal[..., :6, :6].transpose(2, 3, 0, 1)   # one strided copy
    hidden = ~visible.reshape(stops)
    if hidden.any():
        A[:, :, hidden] = np.eye(6)[:, :, None]
    Lt = np.zeros((42, stops))
    L, inv = Lt[:36].reshape(6, 6, stops), Lt[36:]
    for j in range(6):
        pivot = A[j, j].copy()
        for k in range(j):
            pivot -= L[j, k] * L[j, k]
        if not (pivot > 0.0).all() or not np.isfinite(pivot).all():
            return None
        np.sqrt(pivot, out=L[j, j])
        np.divide(1.0, L[j, j], out=inv[j])
        for i in range(j + 1, 6):
            s = A[i, j].copy()
            for k in range(j):
                s -= L[i, k] * L[j, k]
            np.multiply(s, inv[j], out=L[i, j])
    return Lt


def _eliminate_by_inverse(normal: F64, visible: NDArray[np.bool_], g: F64 | None, pose: F64
                          ) -> tuple[F64, F64, F64]:
    """`eliminate_poses` through each pose block's inverse (`pose` (C, M, 6, 6), identity where not visible)."""
    C, M, K, _ = normal.shape
    mask = visible.astype(np.float64)[..., None, None]
    Cinv = np.linalg.inv(pose)
    B = normal[..., 6:, :6] * mask
    E: F64 = (B @ Cinv @ np.swapaxes(B, -1, -2)).sum(axis=1)
    if g is None:
        return np.zeros((C, M, 0, 0)), np.zeros((C, M, 0, K - 6)), E
    gC = g @ Cinv
    D: F64 = gC @ np.swapaxes(g, -1, -2) * mask
    G: F64 = gC @ np.swapaxes(B, -1, -2)
    return D, G, E


#: Largest error the closed form may have (an estimate from the cubic's conditioning, relative to the
#: eigenvalue itself; on the planner's blocks the actual error stays under half the estimate) for its value
#: to be taken; elsewhere `numpy.linalg.eigvalsh` gives the eigenvalues.
EIGENVALUE_TOLERANCE = 1e-12


def symmetric_eigenvalues_3x3(A: F64) -> F64:
    """Ascending eigenvalues (..., 3) of symmetric 3×3 matrices A (..., 3, 3), any unit (that of A), from
    the lower triangle as `numpy.linalg.eigvalsh` reads it.

    The trigonometric solution: with q = tr A / 3 and p² = ‖A − qI‖²_F / 6, the eigenvalues are
    q + 2p·cos(φ + 2πk/3), φ = arccos(det((A − qI)/p) / 2) / 3. Its rounding error grows where two
    eigenvalues nearly coincide (arccos near ±1) and, relative to an eigenvalue, where that eigenvalue is
    small against |q| + 2p (cancellation); wherever the estimate 2·ε·(|q| + 2p)·(1 + 1/√(1 − r²))
    exceeds `EIGENVALUE_TOLERANCE` times an eigenvalue's magnitude (and for diagonal or zero matrices),
    the matrix goes to `numpy.linalg.eigvalsh` instead."""
    a00, a11, a22 = A[..., 0, 0], A[..., 1, 1], A[..., 2, 2]
    a10, a20, a21 = A[..., 1, 0], A[..., 2, 0], A[..., 2, 1]
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    off = a10 * a10 + a20 * a20 + a21 * a21
    p2 = (b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.sqrt(p2)
        det = b00 * (b11 * b22 - a21 * a21) - a10 * (a10 * b22 - a21 * a20) + a20 * (a10 * a21 - b11 * a20)
        r = np.clip(det / (2.0 * p2 * p), -1.0, 1.0)
        phi = np.arccos(r) / 3.0
        third = 2.0 * math.pi / 3.0
        lam = np.stack([q + 2.0 * p * np.cos(phi + third), q + 2.0 * p * np.cos(phi - third),
                        q + 2.0 * p * np.cos(phi)], axis=-1)
        bound = 2.0 * np.finfo(np.float64).eps * (np.abs(q) + 2.0 * p) * (1.0 + 1.0 / np.sqrt(1.0 - r * r))
        good = (off > 0.0) & (bound <= EIGENVALUE_TOLERANCE * np.abs(lam).min(axis=-1))
    lam.sort(axis=-1)
    bad = ~good
    if bad.any():
        lam[bad] = np.linalg.eigvalsh(A[bad])
    out: F64 = lam
    return out


#: OpenBLAS runs a matrix product of m·n·k above this on its worker threads, which then spin waiting for the
#: next one (≈ a core of CPU in all for the plan's small products, at no gain in time); `single_threaded_product`
#: keeps each product under it.
_THREADED_PRODUCT = 65536 * 4


def single_threaded_product(a: F64, b: F64) -> F64:
    """a (m, k) @ b (k, n) (any unit) as products of row blocks of a, each of m·n·k under `_THREADED_PRODUCT`
    (every block's rows are the same arithmetic as in one product)."""
    m, k = a.shape
    n = b.shape[1]
    rows = max(1, (_THREADED_PRODUCT - 1) // max(1, k * n))
    if m <= rows:
        return a @ b
    out = np.empty((m, n))
    for lo in range(0, m, rows):
        np.matmul(a[lo:lo + rows], b, out=out[lo:lo + rows])
    return out


def rotate(R: F64, c: F64) -> F64:
    """R·c (..., 3) of rotations (or any 3 × 3 matrices) R (..., 3, 3) and one vector c (3,), as the columns of R
    scaled and summed over the whole stack (numpy's `R @ c` is one BLAS call per matrix); a zero component of c
    is left out (it adds nothing)."""
    out: F64 = R[..., 0] * c[0]
    for k in (1, 2):
        if c[k]:
            out += R[..., k] * c[k]
    return out


def skew(v: F64) -> F64:
    """(..., 3, 3) cross-product matrices [v]× of (..., 3) vectors."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


#: Largest condition number of the intrinsics' (scaled) Schur complement for them to count as determined.
_MAX_COND = 1e14


def inverse_and_condition(Sn: F64) -> tuple[F64, F64]:
    """(Sn⁻¹ (C, p, p), cond (C,)) of symmetric matrices Sn (C, p, p) (unitless: the intrinsics' Schur complement
    scaled to a unit diagonal): cond ≤ `_MAX_COND` where they are determined, the identity's inverse and ∞ where
    they are not (cond over `_MAX_COND`, or not finite). cond is the bound ‖Sn‖_F·‖Sn⁻¹‖_F of the 2-norm condition
    number (|λ|max / |λ|min) where that bound is under `_MAX_COND` — the decision is then certain without the
    eigenvalues —, and |λ|max / |λ|min from `numpy.linalg.eigvalsh` for the others, so the verdict is the
    eigenvalues' own."""
    p = Sn.shape[-1]
    cond = np.full(len(Sn), np.inf)
    singular = False
    try:
        inv = np.linalg.inv(Sn)
        with np.errstate(invalid="ignore", over="ignore"):
            bound = np.sqrt(np.einsum("cij,cij->c", Sn, Sn) * np.einsum("cij,cij->c", inv, inv))
        sure = bound < _MAX_COND                                       # NaN: not sure
        cond[sure] = bound[sure]
    except np.linalg.LinAlgError:                                      # an exactly singular one: all by eigenvalues
        inv, sure, singular = np.broadcast_to(np.eye(p), Sn.shape).copy(), np.zeros(len(Sn), dtype=bool), True
    rest = np.flatnonzero(~sure)
    if len(rest):
        lam = np.abs(np.linalg.eigvalsh(Sn[rest]))  # Sn is symmetric: its singular values are |eigenvalues|
        with np.errstate(divide="ignore", invalid="ignore"):  # 0/0: a zero block, cond NaN → not good
            exact = lam.max(axis=-1) / lam.min(axis=-1)
        good = np.isfinite(exact) & (exact < _MAX_COND)
        cond[rest[good]] = exact[good]
        if singular and good.any():
            inv[rest[good]] = np.linalg.inv(Sn[rest[good]])
        inv[rest[~good]] = np.eye(p)
    out: F64 = np.asarray(inv, dtype=np.float64)
    return out, cond


def registration_projection(centres: F64, mask: F64) -> F64:
    """P (C, 3M, 3M): the projection that removes from errors of the visible centres `centres` (C, M, 3) mm
    the span of a small rigid motion of them (the best-fit rigid transform absorbs it); `mask` (C, M) 1 for
    the visible stops. A residual's covariance is P·Σ·Pᵀ. Stops the import's registration calls collinear
    (s2/s1 of the centred centres below `registration.COLLINEAR_RATIO`) are registered by its line fit, which
    leaves the rotation about their line unfitted: P then removes the translation and the two rotations
    about axes across the line only (to first order the line fit's own residual), not the roll, which
    a rigid fit of the noisy centres would spend on their noise.

    P = I − A·(AᵀA)⁺·Aᵀ, A the (3M, 6) span: rotations −[q]×·a_k about the axes a_k of the centred centres q
    (the eigenvectors of Σ q·qᵀ) and the three translations. In that basis AᵀA is diagonal — the rotations'
    columns are orthogonal to one another (the a_k diagonalise Σ (|q|²I − q·qᵀ)) and to the translations'
    (Σ q = 0) —, so its pseudo-inverse (cut-off 1e-10 of its largest entry, as `numpy.linalg.pinv`'s) is the
    reciprocal of its diagonal: P = I − Σ_k r_k·r_kᵀ/‖r_k‖² − (the visible stops' mean, per axis)."""
    return projection_from_factors(*registration_factors(centres, mask), mask)


def projection_from_factors(scaled: F64, inv_n: F64, mask: F64) -> F64:
    """`registration_projection`'s P (C, 3M, 3M) from its factors (`registration_factors`); `mask` (C, M)."""
    C, M = mask.shape
    P: F64 = np.eye(3 * M) - scaled @ np.swapaxes(scaled, -1, -2)
    mean = (mask[:, :, None] * mask[:, None, :]) * inv_n[:, None, None]    # (C, M, M): the translations' part
    blocks = P.reshape(C, M, 3, M, 3)
    for k in range(3):
        blocks[:, :, k, :, k] -= mean
    return P


def registration_factors(centres: F64, mask: F64) -> tuple[F64, F64]:
    """`registration_projection`'s P = I − scaled·scaledᵀ − (the visible stops' mean, per axis, weighted `inv_n`) as
    its factors: `scaled` (C, 3M, 3) the rotations' columns r_k/‖r_k‖ (zero where cut off), `inv_n` (C,) 1/n_vis
    (0 where cut off); arguments as `registration_projection`."""
    C, M = mask.shape
    n_vis = mask.sum(axis=1, keepdims=True)
    q = centres - (centres * mask[..., None]).sum(axis=1, keepdims=True) / np.maximum(n_vis, 1)[..., None]
    q = q * mask[..., None]
    w, V = np.linalg.eigh(np.swapaxes(q, -1, -2) @ q)                 # ascending; V[..., 2]: the main direction
    sv = np.sqrt(np.clip(w, 0.0, None))
    roll = np.where(sv[:, 1] < COLLINEAR_RATIO * sv[:, 2], 0.0, 1.0)  # 0: the line fit leaves the roll free
    axes = V * np.stack([np.ones(C), np.ones(C), roll], axis=-1)[:, None, :]
    rot = (-skew(q) @ axes[:, None]).reshape(C, 3 * M, 3)              # the rotations' columns (zero rows: not visible)
    d = np.einsum("cik,cik->ck", rot, rot)                             # AᵀA's diagonal: rotations, then n_vis
    n = n_vis[:, 0]
    cutoff = 1e-10 * np.maximum(d.max(axis=1), n)
    with np.errstate(divide="ignore"):
        inv_d = np.where(d > cutoff[:, None], 1.0 / d, 0.0)
        inv_n = np.where(n > cutoff, 1.0 / n, 0.0)
    scaled: F64 = rot * np.sqrt(inv_d)[:, None, :]
    return scaled, inv_n


def project_rows(scaled: F64, inv_n: F64, mask: F64, X: F64) -> F64:
    """P·X (C, 3M, n), any unit (X's), for the registration's projection P given by its factors
    (`registration_factors`) without forming P: X − scaled·(scaledᵀ·X) − each visible stop's rows less the visible
    stops' mean rows per axis (weighted `inv_n`); `mask` (C, M). Equal to `registration_projection(…) @ X` to
    rounding, at ≈ a fifth of the products (rank 3 and a mean instead of a dense 3M × 3M product)."""
    C, M = mask.shape
    out: F64 = X - scaled @ (np.swapaxes(scaled, -1, -2) @ X)
    sums = np.einsum("cm,cmkj->ckj", mask, X.reshape(C, M, 3, -1))      # (C, 3, n): per axis, over visible stops
    out.reshape(C, M, 3, -1)[...] -= (mask * inv_n[:, None])[:, :, None, None] * sums[:, None]
    return out
