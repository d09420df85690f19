"""The planner's numerics for many candidates at once: visibility, normal equations, error propagation, the band.

Arrays are batched over C candidates and M stops (N corners per board, Q outline points). Frames and
units as `vantage.core.planner`: mm, OpenCV camera frame, px. A pose perturbation is (ω, δt) in the
camera frame, R' = (I + [ω]×)·R, t' = t + δt, so X_cam' = X_cam + ω × (R·X_board) + δt; to first order
the board centres' covariance does not depend on how the pose is parametrised, so this is the same
propagation as through OpenCV's (rvec, tvec).
The projection and its jacobians are `vantage.core.plan_jacobian`'s (`cv2.projectPoints`' model).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

from vantage.core import native
from vantage.core.camera_model import CameraModel
from vantage.core.plan_jacobian import (
    Pinhole,
    assemble_normal,
    distortion,
    fill_constant_columns,
    pose_columns,
    row_products,
    row_split_layout,
    unit_columns,
    write_jacobian,
)
from vantage.core.plan_jacobian import free_intrinsics as free_intrinsics
from vantage.core.plan_jacobian import project as project
from vantage.core.plan_jacobian import residual_jacobian as residual_jacobian
from vantage.core.plan_linalg import _THREADED_PRODUCT as _THREADED_PRODUCT
from vantage.core.plan_linalg import (
    eliminate_poses,
    inverse_and_condition,
    project_rows,
    registration_factors,
    rotate,
    symmetric_eigenvalues_3x3,
)
from vantage.core.plan_linalg import registration_projection as registration_projection
from vantage.core.plan_linalg import single_threaded_product as single_threaded_product
from vantage.core.plan_linalg import skew as skew

F64 = NDArray[np.float64]

#: Visibility problems in the order they are checked (the first failing one is reported per stop); "unposed" is
#: not a check of `survey`: a stop the import did not pose at a session's own location (`plan_pool.posed_visibility`).
PROBLEMS = ("behind", "back", "frame", "oblique", "small", "unposed")
#: Samples of the joint Gaussian behind a measured overall's spread (MC error of its sd ≈ 4 %).
_JOINT_SAMPLES = 256
#: E[r] of r ~ χ(3), the length of a 3-D unit Gaussian.
_CHI3_MEAN = 2.0 * math.sqrt(2.0 / math.pi)


def _fibonacci_sphere(n: int) -> F64:
    """(n, 3) nearly uniform unit vectors (a Fibonacci lattice): a deterministic quadrature on the sphere."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


_SPHERE_SQ = _fibonacci_sphere(512) ** 2
_SPHERE_WEIGHTS = np.full(len(_SPHERE_SQ), 1.0 / len(_SPHERE_SQ))
#: Rows (covariances) per block of the sphere quadrature: its (rows, 512) block stays in the cache, and its
#: product (k = 3) under `_THREADED_PRODUCT`.
_QUADRATURE_ROWS = 64


def expected_norm(eigenvalues: F64) -> F64:
    """E‖e‖ (mm) of zero-mean 3-D Gaussians with covariance eigenvalues (..., 3) mm².

    e = r·Λ^½·u with r ~ χ(3) independent of u uniform on the sphere, so E‖e‖ = E[r]·E_u[√(uᵀΛu)];
    the sphere average is a 512-point Fibonacci quadrature (relative error < 1e-4 for condition ≤ 1e4),
    taken in blocks of `_QUADRATURE_ROWS` covariances through one reused buffer.
    """
    lam = eigenvalues.reshape(-1, 3)
    mean = np.empty(len(lam))
    q = np.empty((min(_QUADRATURE_ROWS, len(lam)), len(_SPHERE_SQ)))
    for lo in range(0, len(lam), _QUADRATURE_ROWS):
        block = q[:len(lam[lo:lo + _QUADRATURE_ROWS])]
        np.matmul(lam[lo:lo + _QUADRATURE_ROWS], _SPHERE_SQ.T, out=block)
        np.sqrt(block, out=block)
        np.matmul(block, _SPHERE_WEIGHTS, out=mean[lo:lo + _QUADRATURE_ROWS])    # the mean, as one product
    out: F64 = (_CHI3_MEAN * mean).reshape(eigenvalues.shape[:-1])
    return out


@functools.lru_cache(maxsize=4)
def _unit_normals(shape: tuple[int, int], seed: int) -> F64:
    """A fixed unit-Gaussian sample (seeded: the same plan gives the same numbers)."""
    return np.random.default_rng(seed).standard_normal(shape)


def _outline_checks(model: CameraModel, R: F64, t: F64, outline_board: F64, centre_board: F64
                    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_], F64, F64]:
    """Per (C, M) stop: behind (an outline point at depth ≤ 1 mm), back (the camera behind the board's plane),
    the outline's clearance inside the image (px) and the obliquity of the board (deg)."""
    C, M = R.shape[:2]
    RXo = single_threaded_product(np.ascontiguousarray(R).reshape(C * M * 3, 3), outline_board.T).reshape(C, M, 3, -1)
    X = [RXo[:, :, k] + t[:, :, k, None] for k in range(3)]          # camera-frame components (C, M, Q) each
    behind = np.any(X[2] <= 1.0, axis=2)
    centre = rotate(R, centre_board) + t
    facing = np.einsum("cmi,cmi->cm", R[..., :, 2], centre)
    obliquity = np.degrees(np.arccos(np.clip(facing / np.linalg.norm(centre, axis=-1), -1.0, 1.0)))
    if behind.any():  # such a stop's outline moved to the optical axis: its values are never used
        X = [np.where(behind[..., None], fill, Xk) for Xk, fill in zip(X, (0.0, 0.0, 1000.0), strict=True)]
    p = Pinhole(model, X[0], X[1], X[2])
    w, h = model.image_size
    clearance = np.minimum.reduce([p.u.min(axis=2), p.v.min(axis=2), (w - 1) - p.u.max(axis=2),
                                   (h - 1) - p.v.max(axis=2)])
    return behind, facing <= 0, clearance, obliquity


def _first_failing(checks: list[tuple[NDArray[np.bool_], F64 | None]], shape: tuple[int, ...]
                   ) -> tuple[NDArray[np.int_], F64]:
    """The index of the first failing check per element (−1: none fails) and its value (NaN: none carried)."""
    code = np.full(shape, -1)
    value = np.full(shape, np.nan)
    for k in reversed(range(len(checks))):  # the first failing check wins
        fail, v = checks[k]
        code = np.where(fail, k, code)
        value = np.where(fail, v if v is not None else np.nan, value)
    return code, value


def _smallest_square_px(u: F64, v: F64, board_shape: tuple[int, int]) -> F64:
    """(C, M) smallest projected side (px) between neighbouring corners of pixels u, v (C, M, N), N = rows·cols
    (row-major corners: a row's neighbour is the next corner, a column's the one `cols` on).

    Each side's square is taken from differences over the whole contiguous arrays at once (lag 1 along a row,
    lag `cols` across rows), the pairs that are no side (a row's end to the next row's start, the last row to
    the next stop) set to +inf before the least per stop: the same values and the same least as side by side."""
    C, M, N = u.shape
    cols = board_shape[1]
    out = np.empty((C, M))
    least = None
    du = np.empty((C, M, N))                                                 # each lag's squared sides, reused
    for lag in (1, cols):
        flat_u, flat_v, sq = u.reshape(-1), v.reshape(-1), du.reshape(-1)[:-lag]
        du.reshape(-1)[-lag:] = np.inf                                       # past the last corner: no side
        np.subtract(flat_u[lag:], flat_u[:-lag], out=sq)
        dv = flat_v[lag:] - flat_v[:-lag]
        np.multiply(sq, sq, out=sq)
        dv *= dv
        sq += dv
        if lag == 1:
            du[..., cols - 1::cols] = np.inf                                  # a row's end: no side
        else:
            du[..., N - cols:] = np.inf                                      # the last row: no side across
        side = du.min(axis=2)
        least = side if least is None else np.minimum(least, side, out=out)
    assert least is not None
    smallest: F64 = np.sqrt(least)                                           # √ of the least
    return smallest


#: Corners (candidates × stops × board corners) per batch of the jacobians: their arrays stay in the cache.
_POINTS_PER_BATCH = 6_000


def survey(model: CameraModel, R: F64, t: F64, outline_board: F64, corners_board: F64, board_shape: tuple[int, int],
           centre_board: F64, limits: tuple[float, float, float, int], cols: list[int] | None, tie_fy: bool,
           posed: NDArray[np.bool_] | None = None, out: F64 | None = None
           ) -> tuple[NDArray[np.int_], F64, F64, NDArray[np.bool_]]:
    """Visibility of every (C, M) stop and the Gauss–Newton normal equations of those that may be used.

    `R` (C, M, 3, 3), `t` (C, M, 3) are cam_from_board; outline (Q, 3), corners (N, 3), centre (3,) in the
    board frame, mm; `limits` (margin px, max obliquity deg, min square px, min stops). Returns `code`
    (C, M): the index into `PROBLEMS` of the stop's first failing check (−1 if visible), `value` (C, M):
    the value that failed (clearance px, obliquity deg, square px; NaN for the others), `normal`
    (C, M, 6 + p, 6 + p): JᵀJ over each stop's 2N corner residuals (px) in the columns (ω rad, δt mm,
    intrinsics `cols`; p = 0 when `cols` is None), and `has_normal` (C,): the candidates whose `normal`
    was computed (those with `min stops` stops passing the checks before the square size, a stop of `posed`
    (C, M) counted whatever frame or obliquity limit it fails — the stops a session's import posed, all False
    for a candidate not measured, `plan_pool.posed_visibility` —; zeros elsewhere). `code` is the limits' own
    verdict either way. One projection of the corners serves both the square-size check and the jacobians.
    `out` (C, M, 6 + p, 6 + p), C-ordered rows: where `normal` is written (None: a new array), so that a caller
    gathering several surveys' normal equations does not copy them.
    """
    margin_px, max_obliquity_deg, min_square_px, min_stops = limits
    C, M = R.shape[:2]
    N = len(corners_board)
    behind, back, clearance, obliquity = _outline_checks(model, R, t, outline_board, centre_board)
    before_square = [(behind, None), (back, None), (clearance < margin_px, clearance),
                     (obliquity > max_obliquity_deg, obliquity)]
    passing = ~(behind | back | (clearance < margin_px) | (obliquity > max_obliquity_deg))
    if posed is not None:
        passing |= posed & ~(behind | back)
    has_normal = passing.sum(axis=1) >= min_stops
    free = [] if cols is None else cols
    K = 6 + len(free)
    square = np.empty((C, M))
    batch = max(1, _POINTS_PER_BATCH // max(1, M * N))
    # the normal equations and the jacobian in `row_split_layout`; the jacobian (row, column, batch, M, N) reused
    # by every batch (one allocation per survey, sized to stay in the cache): each entry's corners of the whole
    # batch one contiguous run, so each of its operations is one pass
    position, u_range, v_range = row_split_layout(free, tie_fy)
    pose_columns(position)                                   # contiguous, as `write_jacobian` and the kernel need
    dist, rational = distortion(model)
    coefficients = np.concatenate([[model.fx, model.fy, model.cx, model.cy, model.skew], dist])
    cx, cy = unit_columns(free, tie_fy)
    # each image row's JᵀJ over its own columns less its unit column (cx, cy: their products are the row's sums),
    # every stop's written by the products and sums straight into these
    buffer, Gu, Gv, Su, Sv, (u0, u1), (v0, v1) = row_products(C, M, N, u_range, v_range, cx, cy)
    buffer[~has_normal] = 0.0
    J_all = np.empty((2, K, min(batch, int(has_normal.sum())), M, N))
    ones = np.ones(N)
    fill_constant_columns(J_all, position, free, tie_fy)
    for with_normal in (False, True):
        rows = np.flatnonzero(has_normal == with_normal)
        for lo in range(0, len(rows), batch if with_normal else len(rows) or 1):
            idx = rows[lo:lo + batch] if with_normal else rows
            sl = slice(idx[0], idx[-1] + 1) if len(idx) == idx[-1] - idx[0] + 1 else idx
            # v = R·X_board (3, b, M, N) by one matrix product (in single-threaded blocks; the components' axis
            # first); X_cam = v + t, the behind stops' corners moved to the optical axis (their values are never
            # used; this keeps the projection finite)
            Rk = np.ascontiguousarray(R[sl].transpose(2, 0, 1, 3)).reshape(-1, 3)   # (3, b, M, 3): moveaxis(2, 0)
            v = single_threaded_product(Rk, corners_board.T).reshape(3, len(idx), M, N)
            J = J_all[:, :, :len(idx)]                                 # this batch's jacobian (with_normal)
            # the squares and (with the normal equations) the jacobian: the compiled kernel, else numpy's reference
            squares = native.survey_rows(coefficients, rational, tie_fy, v, t[sl], behind[sl], board_shape[1],
                                         free, position, J_all if with_normal else None)
            if squares is None:
                hide, t_sl = behind[sl][..., None], t[sl]
                X = [v[k] + t_sl[:, :, k, None] for k in range(3)]
                if hide.any():
                    X = [np.where(hide, fill, Xk) for Xk, fill in zip(X, (0.0, 0.0, 1000.0), strict=True)]
                p = Pinhole(model, X[0], X[1], X[2])
                squares = _smallest_square_px(p.u, p.v, board_shape)
                if with_normal:
                    write_jacobian(p, v, free, tie_fy, J, position)
            square[sl] = squares
            if with_normal:
                Ju, Jv = J[0, u0:u1].transpose(1, 2, 0, 3), J[1, v0:v1].transpose(1, 2, 0, 3)   # (b, M, K_u, N)
                if isinstance(sl, slice):
                    np.matmul(Ju, np.swapaxes(Ju, -1, -2), out=Gu[sl])
                    np.matmul(Jv, np.swapaxes(Jv, -1, -2), out=Gv[sl])
                    if cx:                                             # the sums as products with ones
                        np.matmul(J[0, u0:u1], ones, out=Su[sl].transpose(2, 0, 1))
                    if cy:
                        np.matmul(J[1, v0:v1], ones, out=Sv[sl].transpose(2, 0, 1))
                else:
                    Gu[sl], Gv[sl] = Ju @ np.swapaxes(Ju, -1, -2), Jv @ np.swapaxes(Jv, -1, -2)
                    if cx:
                        Su[sl] = (J[0, u0:u1] @ ones).transpose(1, 2, 0)
                    if cy:
                        Sv[sl] = (J[1, v0:v1] @ ones).transpose(1, 2, 0)
    normal = np.empty((C, M, K, K)) if out is None else out
    assemble_normal(normal, buffer, Gu, Gv, position, u_range, v_range, cx, cy)
    code, value = _first_failing(before_square + [(square < min_square_px, square)], (C, M))
    return code, value, normal, has_normal


def _intrinsics_sum(normal: F64, mask: F64) -> F64:
    """(C, p, p) Σ_m mask[c, m]·normal[c, m, 6:, 6:]: the intrinsics' blocks of the stops weighted `mask` (C, M),
    as one product per candidate over the whole (contiguous) normal equations (C, M, K, K), then the block."""
    C, M, K, _ = normal.shape
    whole = np.matmul(mask[:, None, :], np.ascontiguousarray(normal).reshape(C, M, K * K)).reshape(C, K, K)
    out: F64 = whole[:, 6:, 6:]
    return out


def intrinsics_information(normal: F64, visible: NDArray[np.bool_]) -> F64:
    """(C, p, p) information on the intrinsics (px⁻² per unit of fx, fy, cx, cy px and distortion) of each
    candidate's visible stops with their poses eliminated (the Schur complement A − Σ B·C⁻¹·Bᵀ), per
    unit corner variance, from `survey`'s `normal` (C, M, 6 + p, 6 + p) and `visible` (C, M). Summed
    over locations it is the information of a shared calibration that pools their views (each
    location's poses its own)."""
    A = _intrinsics_sum(normal, visible.astype(np.float64))
    S: F64 = A - eliminate_poses(normal, visible, None)[2]
    return S


def _pose_covariances(normal: F64, visible: NDArray[np.bool_], R: F64, centre_board: F64, ref_from_cam: F64,
                      intrinsics: bool, pooled_information: F64 | None,
                      intrinsics_covariance: F64 | None = None) -> tuple[F64, F64, F64]:
    """(Σ (C, 3M, 3M) of the visible board centres in the ref frame per unit corner variance, mm²·px⁻²;
    cond (C,) of the intrinsics' Schur complement; R·c_board (C, M, 3) mm). Arguments as `propagate`."""
    C, M = visible.shape
    mask = visible.astype(np.float64)
    centre_cam = rotate(R, centre_board)                               # R·c_board, (C, M, 3)
    g = np.empty((C, M, 3, 6))                                         # ref_from_cam·[−[R·c]× | I], in the ref frame
    np.matmul(ref_from_cam[:, None, :3, :3], -skew(centre_cam), out=g[..., :3])
    g[..., 3:] = ref_from_cam[:, None, :3, :3]
    D, G, E = eliminate_poses(normal, visible, g)                      # g·C⁻¹·gᵀ, g·C⁻¹·Bᵀ, Σ B·C⁻¹·Bᵀ
    Sigma = np.zeros((C, 3 * M, 3 * M))
    for m in range(M):
        Sigma[:, 3 * m:3 * m + 3, 3 * m:3 * m + 3] = D[:, m]
    cond = np.ones(C)
    if intrinsics:
        A = _intrinsics_sum(normal, mask)                              # (C, p, p)
        S = A - E
        if pooled_information is not None:
            S = S + pooled_information
        scale = np.sqrt(np.clip(np.einsum("cii->ci", S), 1e-300, None))
        outer = scale[:, :, None] * scale[:, None, :]
        Sn_inv, cond = inverse_and_condition(S / outer)
        good = np.isfinite(cond)
        S_inv = Sn_inv / outer
        if intrinsics_covariance is not None:  # the unweighted solve's (`corner_noise.sandwich_covariance`)
            S_inv = np.where(good[:, None, None], intrinsics_covariance, S_inv)
        H = G.reshape(C, 3 * M, -1)                                    # (C, 3M, p)
        Sigma += H @ S_inv @ np.swapaxes(H, -1, -2)
    return Sigma, cond, centre_cam


def residual_root(Sigma: F64, P: F64, mask: F64) -> F64:
    """(C, 3M, 3M) a root of the registration residuals' covariance, P·L with L·Lᵀ = Σ (mm): `Sigma` (C, 3M, 3M)
    mm² of the centres before the registration (positive definite over the visible stops; its zero rows,
    the stops not visible, get a unit placeholder, which P keeps apart and their weight 0 leaves out), L
    its Cholesky factor (unique, so the root follows Σ continuously — no eigenvector choice within
    near-equal eigenvalues), `P` (C, 3M, 3M) the registration's projection (`registration_projection`),
    `mask` (C, M) 1 for the visible stops. The residuals r = P·L·z, z ~ N(0, I), have covariance P·Σ·Pᵀ."""
    root: F64 = P @ _centres_root(Sigma, mask)
    return root


def _centres_root(Sigma: F64, mask: F64) -> F64:
    """L (C, 3M, 3M), L·Lᵀ = Σ symmetrised, the stops not visible a unit placeholder (`residual_root`)."""
    S = Sigma + np.swapaxes(Sigma, -1, -2)
    S *= 0.5
    idx = np.arange(S.shape[-1])
    S[:, idx, idx] += np.repeat(mask == 0.0, 3, axis=1)
    return _cholesky(S)


def _error_statistics(root: F64, mask: F64) -> dict[str, F64]:
    """Ex, Ey, Ez and overall (mm, (C,) each) of the residuals r = root·z over the visible stops `mask` (C, M)
    (the module docstring of `vantage.core.planner`); `root` (C, 3M, 3M) mm from `residual_root`."""
    C, M = mask.shape
    n_vis = mask.sum(axis=1, keepdims=True)
    rows = root.reshape(C, M, 3, -1)
    blocks = rows @ np.swapaxes(rows, -1, -2)                          # (C, M, 3, 3): each stop's covariance
    sd = np.sqrt(np.clip(np.einsum("cmii->cmi", blocks), 0.0, None))
    weights = mask / np.maximum(n_vis, 1)
    ex, ey, ez = (math.sqrt(2 / math.pi) * np.einsum("cmi,cm->ci", sd, weights)).T
    lam = np.clip(symmetric_eigenvalues_3x3(blocks), 0.0, None)         # (C, M, 3)
    overall = (expected_norm(lam) * weights).sum(axis=1)
    return {"ex_mm": ex, "ey_mm": ey, "ez_mm": ez, "overall_mm": overall}


def band(root: F64, mask: F64) -> dict[str, F64]:
    """The spread a measured overall would show (mm, (C,) each: sd, 10th and 90th percentiles) from the
    `joint_sample` of the residuals r = root·z (`residual_root`); `mask` (C, M) the visible stops."""
    weights = mask / np.maximum(mask.sum(axis=1, keepdims=True), 1)
    sample = joint_sample(root, weights)
    p10, p90 = percentiles(sample, (10.0, 90.0))
    return {"overall_sd_mm": sample.std(axis=1), "overall_p10_mm": p10, "overall_p90_mm": p90}


def percentiles(sample: F64, qs: tuple[float, ...]) -> list[F64]:
    """Percentiles `qs` (0–100) of each row of `sample` (C, n), any unit, as `numpy.percentile`'s default
    ("linear": between the order statistics at (n − 1)·q/100, interpolated as numpy does), from one
    sort of the rows for all of them (the same order statistics as a partition's; numpy's vectorised sort of
    256-element rows costs a tenth of `numpy.partition` at four kth)."""
    n = sample.shape[1]
    at = [(n - 1) * (q / 100.0) for q in qs]
    low = [min(int(math.floor(h)), n - 1) for h in at]
    ordered = np.sort(sample, axis=1)
    out = []
    for h, lo in zip(at, low, strict=True):
        a, b, t = ordered[:, lo], ordered[:, min(lo + 1, n - 1)], h - lo
        out.append(b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t)
    return out


def _cholesky(S: F64) -> F64:
    """Lower Cholesky factors (C, n, n) of symmetric positive definite S (C, n, n); a candidate whose S
    is not numerically positive definite gets the root V·√Λ of its eigendecomposition instead (any
    root L with L·Lᵀ = S samples the same Gaussian)."""
    try:
        return np.asarray(np.linalg.cholesky(S), dtype=np.float64)
    except np.linalg.LinAlgError:
        pass
    roots: F64 = np.empty_like(S)
    for c in range(len(S)):
        try:
            roots[c] = np.linalg.cholesky(S[c])
        except np.linalg.LinAlgError:
            w, V = np.linalg.eigh(S[c])
            roots[c] = V * np.sqrt(np.clip(w, 0.0, None))
    return roots


#: Entries (candidates × samples × 3M) per block of the joint sample: its arrays stay in the cache.
_SAMPLE_BLOCK = 32_768


def joint_sample(root: F64, weights: F64) -> F64:
    """(C, samples) the weighted mean over stops of ‖r_m‖ for a fixed sample of residuals r = root·z, mm:
    `root` (C, 3M, 3M) from `residual_root`, z a fixed unit-Gaussian sample (the same plan gives the same
    numbers), `weights` (C, M), zero for the stops not visible. Taken in blocks of candidates through reused
    buffers, each product of z's rows under `_THREADED_PRODUCT`."""
    C, M = weights.shape
    n = 3 * M
    z = _unit_normals((_JOINT_SAMPLES, n), 20261217 + M)
    step = max(1, _SAMPLE_BLOCK // (_JOINT_SAMPLES * n))
    z_rows = max(1, (_THREADED_PRODUCT - 1) // (n * n))             # rows of z per product
    e_all = np.empty((min(step, C), _JOINT_SAMPLES, n))
    norms_all = np.empty((min(step, C), _JOINT_SAMPLES, M))
    sample = np.empty((C, _JOINT_SAMPLES))
    root_t = np.swapaxes(root, -1, -2)
    for lo in range(0, C, step):
        hi = min(C, lo + step)
        e, norms = e_all[:hi - lo], norms_all[:hi - lo]             # (b, samples, 3M), (b, samples, M)
        for s0 in range(0, _JOINT_SAMPLES, z_rows):
            np.matmul(z[s0:s0 + z_rows], root_t[lo:hi], out=e[:, s0:s0 + z_rows])
        np.multiply(e, e, out=e)
        np.add(e[..., 0::3], e[..., 1::3], out=norms)
        norms += e[..., 2::3]
        np.sqrt(norms, out=norms)
        np.matmul(norms, weights[lo:hi, :, None], out=sample[lo:hi, :, None])
    return sample


def residual_model(normal: F64, visible: NDArray[np.bool_], R: F64, t: F64, centre_board: F64, ref_from_cam: F64,
                   sigma_px: float, tracker_noise_mm: float, intrinsics: bool, pooled_information: F64 | None = None,
                   intrinsics_covariance: F64 | None = None) -> tuple[F64, F64, F64, F64]:
    """The first-order model of the registration's residuals, arguments as `propagate`: (Σ (C, 3M, 3M) mm² of
    the visible board centres in the ref frame with the tracker noise, zero rows for the other stops; P
    (C, 3M, 3M) the registration's projection, so the residuals' covariance is P·Σ·Pᵀ; `mask` (C, M) 1 for
    the visible stops; `cond` (C,) as `propagate`)."""
    Sigma, centres, mask, cond = _centres_model(normal, visible, R, t, centre_board, ref_from_cam, sigma_px,
                                                tracker_noise_mm, intrinsics, pooled_information,
                                                intrinsics_covariance)
    return Sigma, registration_projection(centres, mask), mask, cond


def _centres_model(normal: F64, visible: NDArray[np.bool_], R: F64, t: F64, centre_board: F64, ref_from_cam: F64,
                   sigma_px: float, tracker_noise_mm: float, intrinsics: bool, pooled_information: F64 | None,
                   intrinsics_covariance: F64 | None) -> tuple[F64, F64, F64, F64]:
    """`residual_model` with the registered centres (C, M, 3) mm in the ref frame in place of P (Σ, centres, mask,
    cond): `propagate` applies the projection by its factors instead of forming it."""
    M = visible.shape[1]
    mask = visible.astype(np.float64)
    Sigma, cond, centre_cam = _pose_covariances(normal, visible, R, centre_board, ref_from_cam, intrinsics,
                                                pooled_information, intrinsics_covariance)
    m3 = np.repeat(mask, 3, axis=1)                                    # (C, 3M)
    Sigma *= sigma_px**2                                               # in place: Σ is this function's own
    diagonal = np.arange(3 * M)
    Sigma[:, diagonal, diagonal] += tracker_noise_mm**2 * m3
    if not visible.all():                                              # the stops not visible: zero rows
        Sigma *= m3[:, :, None] * m3[:, None, :]
    # the registration's residual: translation cancels in the centred centres
    centres = (centre_cam + t) @ np.swapaxes(ref_from_cam[:, :3, :3], -1, -2)
    return Sigma, centres, mask, cond


def propagate(normal: F64, visible: NDArray[np.bool_], R: F64, t: F64, centre_board: F64, ref_from_cam: F64,
              sigma_px: float, tracker_noise_mm: float, intrinsics: bool, pooled_information: F64 | None = None,
              intrinsics_covariance: F64 | None = None) -> dict[str, F64]:
    """First-order Ex, Ey, Ez, overall and the overall's spread (mm) per candidate, (C,) arrays.

    `normal` (C, M, 6 + p, 6 + p): `survey`'s normal equations; `R`, `t` (C, M, …) cam_from_board;
    `visible` (C, M); `ref_from_cam` (C, 4, 4); `intrinsics`: whether `normal` holds the intrinsics'
    columns (False for known intrinsics). `pooled_information` (p, p) (`intrinsics_information` units):
    what the other locations of a shared calibration add to each candidate's own information on the
    intrinsics (None: a calibration of the candidate's views alone). Also `cond` (C,): condition number
    of the intrinsics' Schur complement, or an upper bound of it under 1e14 (`inverse_and_condition`; ∞ when
    the visible stops do not determine them). Candidates
    need ≥ 1 visible stop; the caller discards those with too few. `intrinsics_covariance` (C, p, p), per unit
    corner variance: the intrinsics' covariance to use in place of the inverse of that information (the
    unweighted solve's under σ per view, `corner_noise.sandwich_covariance`; None: the inverse).
    """
    Sigma, centres, mask, cond = _centres_model(normal, visible, R, t, centre_board, ref_from_cam, sigma_px,
                                                tracker_noise_mm, intrinsics, pooled_information,
                                                intrinsics_covariance)
    # the residual root P·L (`residual_root`) with P applied by its rank-3 and mean factors, not formed
    root = project_rows(*registration_factors(centres, mask), mask, _centres_root(Sigma, mask))
    return {**_error_statistics(root, mask), **band(root, mask), "cond": cond}
