"""Many re-solves of one hand-eye refinement at once: leave-one-stop-out and split-half, in one numpy pass.

Frames and units as in `vantage.core.handeye_refine`: the robot reports F_j (n, 4, 4) per stop (the dual
problem's base_from_flange_j, mm); the unknowns are B = base_from_cam and X = flange_from_board, parameters
x (12,) = ω_B (rad), δt_B (mm), ω_X (rad), δt_X (mm) about the problem's start (B0, X0); the corners P
(N, 3) mm (board frame) of stop j land in the camera at p = R_cⱼ·P + t_cⱼ with cam_from_board_j =
B⁻¹·F_j·X, and project through K (px) and OpenCV's distortion (held fixed).

A replicate is one subset of the stops (a `keep` row) re-solved from its own start. Every replicate's
robust Gauss–Newton step on the soft-L1 loss (`normal_equations`) is computed in one pass over all
(replicate, stop) pairs: each stop's residuals depend on x only through its camera pose, so its
normal-equation block is the 6 × 6 pose block Aⱼ = J_poseᵀ·W·J_pose (px² per unit of a camera-frame rotation
φ rad and translation τ mm) carried to the 12 parameters by the pose's exact derivative Dⱼ (6 × 12):
H = Σⱼ Dⱼᵀ·Aⱼ·Dⱼ, g = Σⱼ Dⱼᵀ·J_poseᵀ·W′·rⱼ. That is the same H and g as the full (m, 12) Jacobian
`RefinementProblem.jacobian` gives (the tests compare them), for a quarter of its products and without a
Python loop per replicate.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from vantage.core import native
from vantage.core.projection import add_skew, add_skew_rows, unskewed

#: Scale of the robust loss, px: corner residuals well below it count fully, far beyond it as |r|
#: (`handeye_refine.refine` hands it to scipy; `handeye_refine.F_SCALE_PX` is this).
F_SCALE_PX = 1.0


class RefinementProblem(Protocol):
    """What the re-solves read of `handeye_refine.RefinementProblem` (its docstring has the frames and units)."""

    F: NDArray[np.float64]
    P: NDArray[np.float64]
    observed: NDArray[np.float64]
    seen: NDArray[np.bool_]
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    B0: NDArray[np.float64]
    X0: NDArray[np.float64]

#: Points (replicates × stops × corners) evaluated per numpy pass: each of the pass's arrays then stays below
#: 120 kB, in the processor's cache and under the allocator's threshold for fresh (zeroed, page-faulted) memory
#: — measured on 30 stops of 88 corners, 2 × faster than 30 000 points and 4 × than all 30 replicates at once.
CHUNK_POINTS = 15_000


def rotations(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """(m, 3, 3) rotation matrices of (m, 3) rotation vectors (rad): Rodrigues' formula, a series below 1e-4 rad."""
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(t)) / t**2)
    S = skew(w)
    out: NDArray[np.float64] = np.eye(3) + a[:, None, None] * S + b[:, None, None] * (S @ S)
    return out


def skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 3, 3) cross-product matrices [v]× of (..., 3) vectors: [v]×·w = v × w (written entry by entry: six
    nested `np.stack` calls cost more than the arithmetic they hold)."""
    out = np.zeros((*v.shape[:-1], 3, 3))
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1], out[..., 0, 2] = -w, y
    out[..., 1, 0], out[..., 1, 2] = w, -x
    out[..., 2, 0], out[..., 2, 1] = -y, x
    return out


def project_with_jacobian(p: NDArray[np.float64], K: NDArray[np.float64],
                          dist: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """((..., 2) px, (..., 2, 3) px/mm): camera-frame points p (..., 3) mm projected through K (3, 3) px and
    OpenCV's distortion (k1 k2 p1 p2 [k3 [k4 k5 k6]]), and ∂(u, v)/∂p — cv2.projectPoints' model and its
    `dpdt` block with K[0, 1] = γ honoured; longer distortion models go to OpenCV itself, γ put back."""
    u, v, du, dv = _project(p[..., 0], p[..., 1], p[..., 2], K, dist)
    return np.stack([u, v], axis=-1), np.stack([np.stack(du, -1), np.stack(dv, -1)], axis=-2)


Parts = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _project(X: NDArray[np.float64], Y: NDArray[np.float64], Z: NDArray[np.float64], K: NDArray[np.float64],
             dist: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], Parts, Parts]:
    """(u, v px, (∂u/∂X, ∂u/∂Y, ∂u/∂Z), (∂v/∂X, …) px/mm) of camera-frame points given by their coordinates X, Y,
    Z (mm, arrays of one shape: contiguous arrays keep numpy's loops fast) — `project_with_jacobian`."""
    d = np.asarray(dist, dtype=np.float64).ravel()
    if d.size not in (0, 4, 5, 8):
        import cv2

        p = np.stack([X, Y, Z], axis=-1)
        uv_cv, jac_cv = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), unskewed(K), d)
        uv = np.asarray(uv_cv, dtype=np.float64).reshape(*X.shape, 2)
        jac = np.asarray(jac_cv, dtype=np.float64)[:, 3:6].reshape(*X.shape, 2, 3)
        if K[0, 1]:  # OpenCV leaves γ out: put it back (`vantage.core.projection`)
            uv, jac = add_skew(uv, K), add_skew_rows(np.array(jac), K)
        return (uv[..., 0], uv[..., 1], (jac[..., 0, 0], jac[..., 0, 1], jac[..., 0, 2]),
                (jac[..., 1, 0], jac[..., 1, 1], jac[..., 1, 2]))
    k = np.zeros(8)
    k[:d.size] = d
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    iz = 1.0 / Z
    x, y = X * iz, Y * iz
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if k4 == 0.0 and k5 == 0.0 and k6 == 0.0 and bool(np.isfinite(r2).all()):
        # no rational terms (k1 k2 p1 p2 [k3]): the denominator below is exactly 1 for a finite r2 (1 + r2·0),
        # so radial = num and d_radial = its numerator's first term, to the bit: a dozen passes of ≈ 45 skipped
        radial = num
        d_radial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    else:
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        radial = num / den
        d_num = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        d_radial = (d_num * den - num * (k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2))) / den**2
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
    yd = y * radial + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
    cross = 2.0 * xy * d_radial + 2.0 * p1 * x + 2.0 * p2 * y  # ∂xd/∂y = ∂yd/∂x
    dxx = radial + 2.0 * x2 * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
    dyy = radial + 2.0 * y2 * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    # ∂(x, y)/∂p = [[1/z, 0, −x/z], [0, 1/z, −y/z]]
    du_dx, du_dy = (fx * dxx + s * cross) * iz, (fx * cross + s * dyy) * iz
    dv_dx, dv_dy = fy * cross * iz, fy * dyy * iz
    return (fx * xd + s * yd + cx, fy * yd + cy, (du_dx, du_dy, -(du_dx * x + du_dy * y)),
            (dv_dx, dv_dy, -(dv_dx * x + dv_dy * y)))


def camera_coordinates(Rc: NDArray[np.float64], tc: NDArray[np.float64],
                       P: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Each camera-frame coordinate (m, n, N) mm, as its own contiguous array, of the board points P (N, 3) mm
    under the poses Rc (m, n, 3, 3), tc (m, n, 3) mm: X = Rc[0, 0]·P_x + Rc[0, 1]·P_y + Rc[0, 2]·P_z + t_x, each
    product rounded and summed left to right. A planar board (every P_z exactly 0) drops the P_z term: it adds
    an exact zero to a finite sum, so the coordinates are the same to the bit, for two passes fewer of the six."""
    planar = not P[:, 2].any() and bool(np.isfinite(Rc).all())
    out = []
    for i in range(3):
        c = np.multiply(Rc[:, :, i, 0, None], P[:, 0])
        c += Rc[:, :, i, 1, None] * P[:, 1]
        if not planar:
            c += Rc[:, :, i, 2, None] * P[:, 2]
        c += tc[:, :, i, None]
        out.append(c)
    return out[0], out[1], out[2]


def normal_equations(problem: RefinementProblem, xs: NDArray[np.float64], keep: NDArray[np.bool_],
                     per_stop: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(H (m, 12, 12), g (m, 12)) of each replicate's robust Gauss–Newton step at its parameters `xs` (m, 12)
    over the stops its `keep` row (m, n) holds, r being the corner residuals (px), z = 1 + (r/f)² (f =
    `F_SCALE_PX`): g = Jᵀ·ρ′·r with the soft-L1 loss's ρ′ = z^−½ — the robust cost's gradient,
    zero at the stationary point `handeye_refine.refine` finds — and H = Jᵀ·(ρ′ + 2ρ″·(r/f)²)·J = Jᵀ·z^−³ᐟ²·J,
    the cost's Gauss–Newton Hessian as scipy's least_squares forms it (its curvature term makes the steps
    converge in two where ρ′ alone, the reweighted least squares, takes three). Unseen corners weigh nothing.
    Units: H px² per (rad or mm)², g px² per rad or mm, in the parameters' order. `per_stop`: each stop's share
    apart, (m, n, 12, 12) and (m, n, 12)."""
    H, g, _ = _normal_equations(problem, xs, keep, per_stop)
    return H, g


def _normal_equations(problem: RefinementProblem, xs: NDArray[np.float64], keep: NDArray[np.bool_],
                      per_stop: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """`normal_equations` and each replicate's robust cost (m,) px² at `xs`: Σ 2f²·(√z − 1) over the counted
    corners, twice the `cost` of scipy's soft-L1 least squares."""
    m, n = len(xs), len(problem.F)
    RB = problem.B0[:3, :3] @ rotations(xs[:, 0:3])
    tB = problem.B0[:3, 3] + xs[:, 3:6]
    RX = problem.X0[:3, :3] @ rotations(xs[:, 6:9])
    tX = problem.X0[:3, 3] + xs[:, 9:12]
    RF, tF = problem.F[:, :3, :3], problem.F[:, :3, 3]
    RBt = np.swapaxes(RB, 1, 2)
    RbtRf = RBt[:, None] @ RF[None]  # (m, n, 3, 3)
    Rc = RbtRf @ RX[:, None]  # cam_from_board of every (replicate, stop)
    q = np.einsum("nij,aj->ani", RF, tX) + tF[None] - tB[:, None]  # (m, n, 3) base frame, mm
    tc = np.einsum("aij,anj->ani", RBt, q)
    observed, seen = problem.observed[None], problem.seen[None] & keep[:, :, None]
    kept = keep.sum(axis=1)
    if not per_stop and m and kept[0] < n and bool((kept == kept[0]).all()):
        # every replicate leaves the same number of stops out (leave-one-out, even halves): only its kept stops
        # are evaluated. A stop left out weighs 0, so its blocks of H and g are exact zeros; the sums over the
        # stops below add the kept blocks in the same order without them, to the same bits (the cost's rounding
        # may differ in its last bits: it only tells whether a step raised it by more than COST_RISE_RTOL).
        n = int(kept[0])
        rows = np.arange(m)[:, None]
        idx = np.nonzero(keep)[1].reshape(m, n)
        RbtRf, Rc, tc = RbtRf[rows, idx], Rc[rows, idx], tc[rows, idx]
        observed, seen = problem.observed[idx], problem.seen[idx]
    N = len(problem.P)
    counted = seen[:, :, None, :]
    built = native.handeye_rows(Rc, tc, problem.P, problem.K, problem.dist, observed, seen, F_SCALE_PX)
    J, Jw, wr, root = built if built is not None else _handeye_rows(Rc, tc, problem.P, problem.K, problem.dist,
                                                                   observed, counted)
    cost = (2.0 * F_SCALE_PX**2 * np.where(counted, root - 1.0, 0.0)).sum(axis=(1, 2, 3))
    A = Jw @ np.swapaxes(J, -1, -2)  # (m, n, 6, 6)
    b = (J @ wr.reshape(m, n, 2 * N, 1))[..., 0]  # (m, n, 6)
    # the pose's derivative: φ = −ω_B + R_c·ω_X, τ = −R_Bᵀ·δt_B + [t_c]×·R_c·ω_X + R_Bᵀ·R_F·δt_X
    D = np.zeros((m, n, 6, 12))
    D[:, :, 0:3, 0:3] = -np.eye(3)
    D[:, :, 0:3, 6:9] = Rc
    D[:, :, 3:6, 3:6] = -RBt[:, None]
    D[:, :, 3:6, 6:9] = skew(tc) @ Rc
    D[:, :, 3:6, 9:12] = RbtRf
    Dt = np.swapaxes(D, -1, -2)
    H = Dt @ A @ D
    g = (Dt @ b[..., None])[..., 0]
    return (H, g, cost) if per_stop else (H.sum(axis=1), g.sum(axis=1), cost)


def _handeye_rows(Rc: NDArray[np.float64], tc: NDArray[np.float64], P: NDArray[np.float64], K: NDArray[np.float64],
                  dist: NDArray[np.float64], observed: NDArray[np.float64], counted: NDArray[np.bool_]) -> tuple[
                      NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The numpy reference of `native.handeye_rows` (which `_normal_equations` takes where it is built), under
    cam_from_board Rc (m, n, 3, 3), tc (m, n, 3) mm of the board points P (N, 3) mm, detected at `observed`
    (m or 1, n, N, 2) px, `counted` (m, n, 1, N): (J (m, n, 6, 2N) the rows ∂(u, v)/∂(φ rad, τ mm) of a camera-frame
    turn and shift, J·(w/z), w·r (m, n, 2, N) px and √z (m, n, 2, N)), r the residuals px, z = 1 + (r/f)², w = ρ′."""
    m, n, N = Rc.shape[0], Rc.shape[1], len(P)
    X, Y, Z = camera_coordinates(Rc, tc, P)
    u, v, du, dv = _project(X, Y, Z, K, dist)
    # rows u and v of every corner side by side along the last axis: (m, n, 2, N) → (m, n, 2N) in one layout
    r = np.empty((m, n, 2, N))
    np.subtract(u, observed[..., 0], out=r[:, :, 0])
    np.subtract(v, observed[..., 1], out=r[:, :, 1])
    z = 1.0 + (r / F_SCALE_PX) ** 2
    root = np.sqrt(z)
    w = counted / root  # ρ′, 0 for a corner not counted
    J5 = np.empty((m, n, 6, 2, N))
    scratch = np.empty_like(X)
    for row, a in enumerate((du, dv)):  # a row a of ∂(u, v)/∂p against a camera-frame turn φ: a·(−[p]×) = p × a
        for col, (s1, b1, s2, b2) in enumerate(((Y, a[2], Z, a[1]), (Z, a[0], X, a[2]), (X, a[1], Y, a[0]))):
            out = J5[:, :, col, row]  # s1·b1 − s2·b2, each product rounded, then the difference: as one expression
            np.multiply(s1, b1, out=out)
            np.multiply(s2, b2, out=scratch)
            np.subtract(out, scratch, out=out)
        for k in range(3):  # … and against a translation τ: a
            J5[:, :, 3 + k, row] = a[k]
    J = J5.reshape(m, n, 6, 2 * N)
    return J, J * (w / z).reshape(m, n, 1, 2 * N), w * r, root


def downdated_starts(problem: RefinementProblem, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, 12) the parameters (rad, mm) without each stop to first order: one Newton step from the full solution
    `x` on the other stops' cost, from the full solution's own per-stop blocks (H − Hᵢ)·δ = −(g − gᵢ); NaN rows
    where H − Hᵢ is singular (a stop the solution cannot do without)."""
    n = len(problem.F)
    Hj, gj = normal_equations(problem, x[None], np.ones((1, n), dtype=bool), per_stop=True)
    with np.errstate(all="ignore"):
        steps = _steps(Hj[0].sum(axis=0) - Hj[0], gj[0].sum(axis=0) - gj[0])
    out: NDArray[np.float64] = x + steps
    return out


#: A step is undone when the robust cost after it exceeds the cost before it by more than this fraction of it:
#: the rounding of the cost's sum (a few 1e-16 of it per corner) is no rise.
COST_RISE_RTOL = 1e-10


def gauss_newton(problem: RefinementProblem, starts: NDArray[np.float64], keep: NDArray[np.bool_], max_steps: int,
                 tol: float) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(parameters (m, 12) rad and mm, converged (m,)): each replicate's robust Gauss–Newton from its start
    (`starts` (m, 12)) over its `keep` row (m, n) of stops, until its step's largest entry is below `tol` (rad,
    mm) or `max_steps` steps. Flagged not converged, for `refine` to finish (`handeye_refine.resolve_subsets`):
    a replicate whose step is not finite (a singular H, e.g. stops whose rotations share one axis; a corner
    behind the camera), stopped where it was; one whose step raised the robust cost (a near-singular H's huge
    step: more than `COST_RISE_RTOL` of it), stopped where it was before that step; one that runs out of steps,
    at its last parameters. The step below `tol` that converges is not checked against the cost: it moves no
    parameter by more than `tol`."""
    xs = np.array(starts, dtype=np.float64, copy=True)
    before = xs.copy()  # each replicate's parameters before its last step
    cost_before = np.full(len(xs), np.inf)  # … and the robust cost there, px²
    done: NDArray[np.bool_] = np.zeros(len(xs), dtype=bool)
    converged: NDArray[np.bool_] = np.zeros(len(xs), dtype=bool)
    per = max(1, CHUNK_POINTS // max(1, problem.observed.shape[0] * problem.observed.shape[1]))
    for _ in range(max_steps):
        active = np.flatnonzero(~done)
        if active.size == 0:
            break
        for lo in range(0, active.size, per):
            idx = active[lo:lo + per]
            with np.errstate(all="ignore"):
                H, g, cost = _normal_equations(problem, xs[idx], keep[idx])
            rose = ~(cost <= cost_before[idx] * (1.0 + COST_RISE_RTOL))  # NaN cost: rose
            xs[idx[rose]] = before[idx[rose]]
            steps = _steps(H, g)
            finite = np.asarray(np.isfinite(steps).all(axis=1), dtype=bool) & ~rose
            before[idx], cost_before[idx] = xs[idx], cost
            xs[idx[finite]] += steps[finite]
            small = finite & (np.abs(np.where(finite[:, None], steps, 0.0)).max(axis=1) < tol)
            done[idx[~finite | small]] = True
            converged[idx[small]] = True
    return xs, converged


def _steps(H: NDArray[np.float64], g: NDArray[np.float64]) -> NDArray[np.float64]:
    """(m, 12) Gauss–Newton steps −H⁻¹·g; NaN rows where H or g is not finite or H is singular."""
    ok = np.isfinite(H).all(axis=(1, 2)) & np.isfinite(g).all(axis=1)
    steps = np.full(g.shape, np.nan)
    try:
        steps[ok] = -np.linalg.solve(H[ok], g[ok][..., None])[..., 0]
    except np.linalg.LinAlgError:  # one singular H fails the batch: solve them one by one
        for j in np.flatnonzero(ok):
            try:
                steps[j] = -np.linalg.solve(H[j], g[j])
            except np.linalg.LinAlgError:
                pass
    return steps
