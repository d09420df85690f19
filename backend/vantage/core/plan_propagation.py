"""The planner's numerics for many candidates at once: projection with jacobians, visibility, error propagation.

Arrays are batched over C candidates and M stops (N corners per board, Q outline points). Frames and
units as `vantage.core.planner`: mm, OpenCV camera frame, px. A pose perturbation is (ω, δt) in the
camera frame, R' = (I + [ω]×)·R, t' = t + δt, so X_cam' = X_cam + ω × (R·X_board) + δt; to first order
the board centres' covariance does not depend on how the pose is parametrised, so this is the same
propagation as through OpenCV's (rvec, tvec).
The projection is `cv2.projectPoints`' pinhole with distortion k1 k2 p1 p2 k3 [k4 k5 k6] (rational;
like OpenCV it ignores a skew term); `tests/test_planner.py` checks it and its jacobians against OpenCV.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

from vantage.core.camera_model import DIST_FREE, CameraModel

F64 = NDArray[np.float64]

#: Visibility problems in the order they are checked (the first failing one is reported per stop).
PROBLEMS = ("behind", "back", "frame", "oblique", "small")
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


def expected_norm(eigenvalues: F64) -> F64:
    """E‖e‖ (mm) of zero-mean 3-D Gaussians with covariance eigenvalues (..., 3) mm².

    e = r·Λ^½·u with r ~ χ(3) independent of u uniform on the sphere, so E‖e‖ = E[r]·E_u[√(uᵀΛu)];
    the sphere average is a 512-point Fibonacci quadrature (relative error < 1e-4 for condition ≤ 1e4).
    """
    mean: NDArray[np.float64] = _CHI3_MEAN * np.sqrt(eigenvalues @ _SPHERE_SQ.T).mean(axis=-1)
    return mean


def skew(v: F64) -> F64:
    """(..., 3, 3) cross-product matrices [v]× of (..., 3) vectors."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def project(model: CameraModel, X: F64, jacobians: bool = False) -> tuple[F64, F64 | None, F64 | None]:
    """Pixels (..., 2) of camera-frame points X (..., 3) mm (depth must be positive), and optionally the
    jacobians ∂(u, v)/∂X_cam (2, 3, ...) and ∂(u, v)/∂(fx, fy, cx, cy, dist…) (2, 4 + len(dist), ...),
    component axes first (so each component is one contiguous array)."""
    d = np.zeros(8)
    d[: len(model.dist)] = model.dist
    k1, k2, p1, p2, k3, k4, k5, k6 = d
    rational = bool(k4 or k5 or k6) or len(model.dist) > 5
    inv_z = 1.0 / X[..., 2]
    x, y = X[..., 0] * inv_z, X[..., 1] * inv_z
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    da = k1 + r2 * (2 * k2 + 3 * k3 * r2)
    if rational:
        b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        radial = a / b
        dradial = (da * b - a * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (b * b)
    else:
        b, radial, dradial = None, a, da
    xd = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * xx)
    yd = y * radial + p1 * (r2 + 2 * yy) + 2 * p2 * xy
    uv = np.stack([model.fx * xd + model.cx, model.fy * yd + model.cy], axis=-1)
    if not jacobians:
        return uv, None, None
    cross = 2 * xy * dradial + 2 * p1 * x + 2 * p2 * y       # ∂xd/∂y = ∂yd/∂x
    du_dx = model.fx * inv_z * (radial + 2 * xx * dradial + 2 * p1 * y + 6 * p2 * x)
    du_dy = model.fx * inv_z * cross
    dv_dx = model.fy * inv_z * cross
    dv_dy = model.fy * inv_z * (radial + 2 * yy * dradial + 6 * p1 * y + 2 * p2 * x)
    # ∂(x, y)/∂X = [[1/Z, 0, −x/Z], [0, 1/Z, −y/Z]], folded into the rows below
    J_X = np.array([[du_dx, du_dy, -(du_dx * x + du_dy * y)], [dv_dx, dv_dy, -(dv_dx * x + dv_dy * y)]])
    zero, one = np.zeros_like(x), np.ones_like(x)
    r4, r6 = r2 * r2, r2 * r2 * r2
    by_k = [r2, r4, r6] if b is None else [r2 / b, r4 / b, r6 / b, -radial * r2 / b, -radial * r4 / b,
                                           -radial * r6 / b]
    u_cols, v_cols = [xd, zero, one, zero], [zero, yd, zero, one]
    for j in range(len(model.dist)):  # OpenCV order k1 k2 p1 p2 k3 k4 k5 k6
        if j == 2:
            dx_, dy_ = 2 * xy, r2 + 2 * yy
        elif j == 3:
            dx_, dy_ = r2 + 2 * xx, 2 * xy
        else:
            f = by_k[{0: 0, 1: 1, 4: 2, 5: 3, 6: 4, 7: 5}[j]] if (b is not None or j in (0, 1, 4)) else zero
            dx_, dy_ = x * f, y * f
        u_cols.append(model.fx * dx_)
        v_cols.append(model.fy * dy_)
    J_K = np.array([u_cols, v_cols])
    return uv, J_X, J_K


def free_intrinsics(model: CameraModel, dist_model: str, fix_aspect_ratio: bool) -> tuple[list[int], bool]:
    """(columns of `project`'s intrinsics jacobian a per-location calibration frees, whether fy is tied to fx)."""
    cols = [0, 1, 2, 3] + [4 + i for i in DIST_FREE[dist_model] if i < len(model.dist)]
    if fix_aspect_ratio:
        cols.remove(1)
    return cols, fix_aspect_ratio


@functools.lru_cache(maxsize=4)
def _unit_normals(shape: tuple[int, int], seed: int) -> F64:
    """A fixed unit-Gaussian sample (seeded: the same plan gives the same numbers)."""
    return np.random.default_rng(seed).standard_normal(shape)


def visibility(model: CameraModel, R: F64, t: F64, outline_board: F64, corners_board: F64, board_shape: tuple[int, int],
               centre_board: F64, margin_px: float, max_obliquity_deg: float, min_square_px: float
               ) -> tuple[NDArray[np.int_], F64]:
    """Per (C, M) stop: the index into `PROBLEMS` of its first failing check (−1 if visible) and the value
    that failed (clearance px, obliquity deg, square px; NaN for the others). `R` (C, M, 3, 3), `t` (C, M, 3)
    are cam_from_board; outline (Q, 3), corners (N, 3), centre (3,) in the board frame, mm."""
    X_out = np.swapaxes(R @ outline_board.T, -1, -2) + t[:, :, None, :]
    behind = np.any(X_out[..., 2] <= 1.0, axis=2)
    centre = R @ centre_board + t
    facing = np.einsum("cmi,cmi->cm", R[..., :, 2], centre)
    back = facing <= 0
    obliquity = np.degrees(np.arccos(np.clip(facing / np.linalg.norm(centre, axis=-1), -1.0, 1.0)))
    safe = np.where(behind[..., None, None], np.array([0.0, 0.0, 1000.0]), X_out)
    uv_out = project(model, safe)[0]
    w, h = model.image_size
    clearance = np.minimum.reduce([uv_out[..., 0].min(axis=2), uv_out[..., 1].min(axis=2),
                                   (w - 1) - uv_out[..., 0].max(axis=2), (h - 1) - uv_out[..., 1].max(axis=2)])
    X_c = np.swapaxes(R @ corners_board.T, -1, -2) + t[:, :, None, :]
    safe_c = np.where(behind[..., None, None], np.array([0.0, 0.0, 1000.0]), X_c)
    uv = project(model, safe_c)[0].reshape(R.shape[:2] + board_shape + (2,))
    square = np.minimum(np.linalg.norm(np.diff(uv, axis=3), axis=-1).min(axis=(2, 3)),
                        np.linalg.norm(np.diff(uv, axis=2), axis=-1).min(axis=(2, 3)))
    code = np.full(R.shape[:2], -1)
    value = np.full(R.shape[:2], np.nan)
    checks = [(behind, None), (back, None), (clearance < margin_px, clearance),
              (obliquity > max_obliquity_deg, obliquity), (square < min_square_px, square)]
    for k in reversed(range(len(checks))):  # the first failing check wins
        fail, v = checks[k]
        code = np.where(fail, k, code)
        value = np.where(fail, v if v is not None else np.nan, value)
    return code, value


def _normal_equations(model: CameraModel, R: F64, t: F64, visible: NDArray[np.bool_], corners_board: F64,
                      intrinsics_cols: list[int] | None, tie_fy: bool) -> tuple[F64, F64, F64]:
    """Per (C, M) stop its Gauss–Newton normal equations JᵀJ (C, M, 6 + p, 6 + p) over its 2N corner
    residuals (px) in the columns (ω rad, δt mm, intrinsics), the inverse of its pose block Cinv
    (C, M, 6, 6) (identity where not visible) and RXb = R·X_board (C, M, N, 3) mm, camera frame."""
    N = len(corners_board)
    C, M = visible.shape
    RXb = np.swapaxes(R @ corners_board.T, -1, -2)                     # (C, M, N, 3)
    X = RXb + t[:, :, None, :]
    X = np.where(visible[:, :, None, None], X, np.array([0.0, 0.0, 1000.0]))
    _, J_X, J_K = project(model, X, jacobians=True)
    assert J_X is not None and J_K is not None
    # J (C, M, 6 + p, 2N): the columns (ω, δt, intrinsics) of each stop's 2N residuals, written in place.
    # −J_X·[R·X_b]× row by row is (R·X_b) × (row): the ω columns.
    v = np.moveaxis(RXb, -1, 0)                                        # (3, C, M, N)
    cols = list(intrinsics_cols or [])
    J = np.empty((C, M, 6 + len(cols), 2, N))
    for r in range(2):
        jx = J_X[r]
        J[:, :, 0, r] = v[1] * jx[2] - v[2] * jx[1]
        J[:, :, 1, r] = v[2] * jx[0] - v[0] * jx[2]
        J[:, :, 2, r] = v[0] * jx[1] - v[1] * jx[0]
        J[:, :, 3:6, r] = np.moveaxis(jx, 0, 2)
        for k, col in enumerate(cols):
            J[:, :, 6 + k, r] = J_K[r, col]
        if cols and tie_fy:
            J[:, :, 6, r] += J_K[r, 1] * (model.fy / model.fx)
    J_flat = J.reshape(C, M, 6 + len(cols), 2 * N)                     # (C, M, 6 + k, 2N)
    JtJ = J_flat @ np.swapaxes(J_flat, -1, -2)
    Cm = np.where(visible[:, :, None, None], JtJ[..., :6, :6], np.eye(6))
    return JtJ, np.linalg.inv(Cm), RXb


def intrinsics_information(model: CameraModel, R: F64, t: F64, visible: NDArray[np.bool_], corners_board: F64,
                           intrinsics_cols: list[int], tie_fy: bool) -> F64:
    """(C, p, p) information on the intrinsics (px⁻² per unit of fx, fy, cx, cy px and distortion) of each
    candidate's visible stops with their poses eliminated (the Schur complement A − Σ B·C⁻¹·Bᵀ), per
    unit corner variance; `R`, `t` (C, M, …) cam_from_board, mm. Summed over locations it is the
    information of a shared calibration that pools their views (each location's poses its own)."""
    JtJ, Cinv, _ = _normal_equations(model, R, t, visible, corners_board, intrinsics_cols, tie_fy)
    mask = visible.astype(np.float64)[..., None, None]
    B = JtJ[..., 6:, :6] * mask
    A = (JtJ[..., 6:, 6:] * mask).sum(axis=1)
    S: F64 = A - (B @ Cinv @ np.swapaxes(B, -1, -2)).sum(axis=1)
    return S


def propagate(model: CameraModel, R: F64, t: F64, visible: NDArray[np.bool_], corners_board: F64, centre_board: F64,
              ref_from_cam: F64, sigma_px: float, tracker_noise_mm: float, intrinsics_cols: list[int] | None,
              tie_fy: bool, pooled_information: F64 | None = None) -> dict[str, F64]:
    """First-order Ex, Ey, Ez, overall and the overall's spread (mm) per candidate, (C,) arrays.

    `R`, `t` (C, M, …) cam_from_board; `visible` (C, M); `ref_from_cam` (C, 4, 4); `intrinsics_cols`
    None for known intrinsics. `pooled_information` (p, p) (`intrinsics_information` units): what the
    other locations of a shared calibration add to each candidate's own information on the intrinsics
    (None: a calibration of the candidate's views alone). Also `cond` (C,): condition number of the
    intrinsics' Schur complement (∞ when the visible stops do not determine them). Candidates need
    ≥ 1 visible stop; the caller discards those with too few.
    """
    C, M = visible.shape
    mask = visible.astype(np.float64)
    JtJ, Cinv, _ = _normal_equations(model, R, t, visible, corners_board, intrinsics_cols, tie_fy)
    centre_cam = R @ centre_board                                      # R·c_board, (C, M, 3)
    g = np.concatenate([-skew(centre_cam), np.broadcast_to(np.eye(3), (C, M, 3, 3))], axis=-1)
    R_rc = ref_from_cam[:, None, :3, :3]
    g = R_rc @ g                                                       # (C, M, 3, 6), in the ref frame
    gC = g @ Cinv
    D = gC @ np.swapaxes(g, -1, -2) * mask[..., None, None]            # (C, M, 3, 3)
    Sigma = np.zeros((C, 3 * M, 3 * M))
    for m in range(M):
        Sigma[:, 3 * m:3 * m + 3, 3 * m:3 * m + 3] = D[:, m]
    cond = np.ones(C)
    if intrinsics_cols:
        B = JtJ[..., 6:, :6] * mask[..., None, None]                   # (C, M, p, 6)
        A = (JtJ[..., 6:, 6:] * mask[..., None, None]).sum(axis=1)     # (C, p, p)
        BC = B @ Cinv
        S = A - (BC @ np.swapaxes(B, -1, -2)).sum(axis=1)
        if pooled_information is not None:
            S = S + pooled_information
        scale = np.sqrt(np.clip(np.einsum("cii->ci", S), 1e-300, None))
        Sn = S / (scale[:, :, None] * scale[:, None, :])
        cond = np.linalg.cond(Sn)
        good = np.isfinite(cond) & (cond < 1e14)
        Sn = np.where(good[:, None, None], Sn, np.eye(Sn.shape[-1]))
        S_inv = np.linalg.inv(Sn) / (scale[:, :, None] * scale[:, None, :])
        H = (gC @ np.swapaxes(B, -1, -2)).reshape(C, 3 * M, -1)       # (C, 3M, p)
        Sigma = Sigma + H @ S_inv @ np.swapaxes(H, -1, -2)
        cond = np.where(good, cond, np.inf)
    m3 = np.repeat(mask, 3, axis=1)                                    # (C, 3M)
    Sigma = Sigma * sigma_px**2 + np.eye(3 * M) * (tracker_noise_mm**2 * m3)[:, :, None]
    Sigma = Sigma * m3[:, :, None] * m3[:, None, :]
    # the registration's residual: remove the span of a small rigid motion of the visible centres
    centres = np.einsum("cij,cmj->cmi", ref_from_cam[:, :3, :3], centre_cam + t)  # translation cancels below
    n_vis = mask.sum(axis=1, keepdims=True)
    q = centres - (centres * mask[..., None]).sum(axis=1, keepdims=True) / np.maximum(n_vis, 1)[..., None]
    A_fit = np.concatenate([-skew(q), np.broadcast_to(np.eye(3), (C, M, 3, 3))], axis=-1) * mask[..., None, None]
    A_fit = A_fit.reshape(C, 3 * M, 6)
    P = np.eye(3 * M) - A_fit @ np.linalg.pinv(np.swapaxes(A_fit, -1, -2) @ A_fit, rcond=1e-10) @ np.swapaxes(
        A_fit, -1, -2)
    E = P @ Sigma @ np.swapaxes(P, -1, -2)                              # (C, 3M, 3M)
    blocks = np.stack([E[:, 3 * m:3 * m + 3, 3 * m:3 * m + 3] for m in range(M)], axis=1)   # (C, M, 3, 3)
    sd = np.sqrt(np.clip(np.einsum("cmii->cmi", blocks), 0.0, None))
    weights = mask / np.maximum(n_vis, 1)
    ex, ey, ez = (math.sqrt(2 / math.pi) * np.einsum("cmi,cm->ci", sd, weights)).T
    lam = np.clip(np.linalg.eigvalsh(blocks), 0.0, None)               # (C, M, 3)
    mean_norm = expected_norm(lam)
    overall = (mean_norm * weights).sum(axis=1)
    w, V = np.linalg.eigh((E + np.swapaxes(E, -1, -2)) / 2)
    root = V * np.sqrt(np.clip(w, 0.0, None))[:, None, :]
    z = _unit_normals((_JOINT_SAMPLES, 3 * M), 20261217 + M)
    e = (z @ np.swapaxes(root, -1, -2)).reshape(C, _JOINT_SAMPLES, M, 3)
    sample_overall = (np.sqrt((e * e).sum(axis=-1)) * weights[:, None, :]).sum(axis=2)   # (C, samples)
    p10, p90 = np.percentile(sample_overall, [10, 90], axis=1)
    return {"ex_mm": ex, "ey_mm": ey, "ez_mm": ez, "overall_mm": overall, "overall_sd_mm": sample_overall.std(axis=1),
            "overall_p10_mm": p10, "overall_p90_mm": p90, "cond": cond}
