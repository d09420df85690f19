"""Zhang calibration by a sparse Levenberg–Marquardt: the intrinsics block dense, every view's 6 × 6 pose block
eliminated by the Schur complement, so one step costs O(views) instead of the O(views³) of a dense solve over
the 6·n pose parameters (what `cv2.calibrateCamera`'s LM does).

It minimises the cost `cv2.calibrateCamera` minimises — the sum over every corner of |detected − projected|², px²,
under OpenCV's projection (`cv2.projectPoints`' model: fx, fy, cx, cy; k1 k2 p1 p2 k3 in OpenCV's order) with
the parameters `CalibrationOptions` leaves free (`CalibrationOptions.cv_flags`: a fixed aspect ratio, principal
point, tangential or k3 stays at its start) — from OpenCV's own start (`zhang_start`: `initCameraMatrix2D`, the
distortion zero, each view's pose by `solvePnP` under that model; `calibration.calibrate` makes it once, and a
k1k2p1p2 solve that replaces an undetermined k3 starts from it too). Its normal equations are
`ReplicateSolver.normal_blocks` (the jackknife's, `calibration_replicates`): the same Jacobian, to rounding, as
`cv2.projectPoints`'. A pose step is R ← Rod(δω)·R, t ← t + δt.

Frames and units: image points px (OpenCV pixel centres), object points board frame mm (z = 0), poses
cam_from_board (rvec rad, tvec mm), intrinsics px.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.calibration_replicates import ReplicateSolver
from vantage.core.calibration_types import CalibrationOptions, ViewCorrespondence
from vantage.core.camera_model import DIST_LENGTH
from vantage.core.reposing import project_with_jacobian, rotations
from vantage.core.rotation import rvec_from_matrix

F64 = NDArray[np.float64]

#: The models this solver takes: OpenCV's five-coefficient ones (the rational model's k4…k6 are nearly redundant
#: with k1…k3; its solve stays OpenCV's).
MODELS = ("k1k2", "k1k2p1p2", "k1k2p1p2k3")
#: Converged when the undamped Gauss–Newton step predicts a decrease below this fraction of the cost (px²/px²):
#: that step moves no parameter by more than ≈ 1e-6 of its σ; it is taken, and its error is of the order of its
#: square (Gauss–Newton converges quadratically on a reprojection cost this small).
COST_TOLERANCE = 1e-14
#: Steps at most; a solve that has not converged by then is left to OpenCV (`calibration._solve`).
MAX_ITERATIONS = 100
_LAMBDA_START, _LAMBDA_MIN, _LAMBDA_MAX = 1e-3, 1e-15, 1e12


@dataclass(frozen=True)
class SchurSolution:
    """The minimum: `K` (3, 3) px, `dist` OpenCV's order, each view's pose `rvecs` (n, 3) rad and `tvecs` (n, 3) mm
    (cam_from_board), the RMS over every corner px (as `cv2.calibrateCamera` returns it), and the steps taken."""

    K: F64
    dist: F64
    rvecs: F64
    tvecs: F64
    rms_px: float
    iterations: int


def zhang_start(views: Sequence[ViewCorrespondence], image_size: tuple[int, int],
                options: CalibrationOptions) -> tuple[F64, F64, F64, F64] | None:
    """OpenCV's start of a calibration of planar `views` (image points px, board points mm, z = 0) of an image
    `image_size` (w, h) px: K from `initCameraMatrix2D` (Zhang's closed form from each view's homography; fx = fy
    with a fixed aspect ratio, as `calibrateCamera` does from an identity guess; principal point (w − 1)/2,
    (h − 1)/2), the distortion zero, each view's cam_from_board by `solvePnP` (IPPE) under that model: (K (3, 3) px,
    dist (5,), rvecs (n, 3) rad, tvecs (n, 3) mm). None where OpenCV finds no start (a degenerate homography, a
    view without a pose)."""
    obj = [v.object_points_mm.astype(np.float32) for v in views]
    img = [v.image_points_px.astype(np.float32).reshape(-1, 1, 2) for v in views]
    try:
        K = np.asarray(cv2.initCameraMatrix2D(obj, img, tuple(image_size),
                                              aspectRatio=1.0 if options.fix_aspect_ratio else 0.0), dtype=np.float64)
    except cv2.error:
        return None
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
        return None
    dist = np.zeros(DIST_LENGTH[options.dist_model])
    rvecs, tvecs = np.empty((len(views), 3)), np.empty((len(views), 3))
    for i, v in enumerate(views):
        try:
            ok, r, t = cv2.solvePnP(v.object_points_mm.astype(np.float64), v.image_points_px.astype(np.float64),
                                    K, dist, flags=cv2.SOLVEPNP_IPPE)
        except cv2.error:
            return None
        if not ok:
            return None
        rvecs[i], tvecs[i] = np.asarray(r, dtype=np.float64).ravel(), np.asarray(t, dtype=np.float64).ravel()
    return K, dist, rvecs, tvecs


def schur_lm(views: Sequence[ViewCorrespondence], options: CalibrationOptions, K: F64, dist: F64, rvecs: F64,
             tvecs: F64, max_iterations: int = MAX_ITERATIONS) -> SchurSolution | None:
    """The minimum of the reprojection cost of `views` (image points px, board points mm) over the intrinsics
    `options` leaves free and every view's pose, by Levenberg–Marquardt from K (3, 3) px, dist (OpenCV order),
    rvecs (n, 3) rad, tvecs (n, 3) mm (cam_from_board). Marquardt's damping λ·diag(JᵀJ), λ from 1e-3, ÷10 after
    a step that lowers the cost, ×10 after one that does not; converged when the undamped step predicts a
    decrease below `COST_TOLERANCE` of the cost (that step taken), or when no damped step lowers the cost any
    more (at the minimum to the cost's rounding). Only OpenCV's five-coefficient models (`MODELS`) and an
    unskewed K. None where a pose block or the reduced system is singular, or it has not converged in
    `max_iterations` steps (the caller's solver then decides)."""
    if options.dist_model not in MODELS or K[0, 1] != 0.0:
        return None
    solver = ReplicateSolver(views, options, K, dist, rvecs, tvecs)
    T = solver.T
    theta, R, t = solver.theta0.copy(), solver.R0.copy(), solver.tvecs.copy()
    blocks = [b[0] for b in solver.full]
    cost = float(np.sum(blocks[5]))
    lam = _LAMBDA_START
    for iteration in range(max_iterations):
        step = _damped_step(blocks, lam)
        if step is None:
            return None
        # the damped step's decrease is the smaller: only where it is small is the undamped one solved for the test
        newton = _damped_step(blocks, 0.0) if step[2] <= COST_TOLERANCE * cost else None
        if newton is not None and newton[2] <= COST_TOLERANCE * cost:
            # converged: this last Gauss–Newton step is taken (it moves no parameter by more than ≈ 1e-6 σ)
            return _solution(*_moved(theta, R, t, T, newton), solver, iteration + 1)
        new_theta, new_R, new_t = _moved(theta, R, t, T, step)
        trial = [b[0] for b in solver.normal_blocks(new_theta[None], new_R[None], new_t[None])]
        new_cost = float(np.sum(trial[5]))
        if np.isfinite(new_cost) and new_cost < cost:
            theta, R, t, blocks, cost = new_theta, new_R, new_t, trial, new_cost
            lam = max(lam / 10.0, _LAMBDA_MIN)
        else:
            lam *= 10.0
            if lam > _LAMBDA_MAX:  # no step lowers the cost: at the minimum to the cost's rounding
                return _solution(theta, R, t, solver, iteration + 1)
    return None


def _moved(theta: F64, R: F64, t: F64, T: F64, step: tuple[F64, F64, float]) -> tuple[F64, F64, F64]:
    """(theta, R, t) after `step` (`_damped_step`): theta + T·δ, Rod(δω)·R, t + δt."""
    d_free, d_pose, _ = step
    return theta + T @ d_free, rotations(np.ascontiguousarray(d_pose[:, :3])) @ R, t + d_pose[:, 3:]


def _damped_step(blocks: Sequence[F64], lam: float) -> tuple[F64, F64, float] | None:
    """(δ free intrinsics (q,), δ poses (n, 6) (δω rad, δt mm), the decrease δᵀJᵀr it predicts px²) of the normal
    equations `blocks` (U (n, q, q), W (n, q, 6), V (n, 6, 6), b_intr (n, q), b_pose (n, 6)) damped by
    λ·diag; None where a damped pose block or the reduced system is singular."""
    U, W, V, bi, bp = blocks[:5]
    U_sum = U.sum(axis=0)
    eye6 = np.eye(6)
    V_damped = V + lam * eye6 * np.diagonal(V, axis1=1, axis2=2)[:, :, None]
    try:
        V_inv = np.linalg.inv(V_damped)
        WVi = W @ V_inv
        S = U_sum + lam * np.diag(np.diag(U_sum)) - np.einsum("nij,nkj->ik", WVi, W)
        b_free = bi.sum(axis=0)
        rhs = b_free - np.einsum("nij,nj->i", WVi, bp)
        d_free = np.linalg.solve(S, rhs)
    except np.linalg.LinAlgError:
        return None
    d_pose = np.einsum("nij,nj->ni", V_inv, bp - np.einsum("nji,j->ni", W, d_free))
    gain = float(d_free @ b_free + np.sum(d_pose * bp))
    if not (np.all(np.isfinite(d_free)) and np.all(np.isfinite(d_pose)) and np.isfinite(gain)):
        return None
    return d_free, d_pose, gain


def _solution(theta: F64, R: F64, t: F64, solver: ReplicateSolver, iterations: int) -> SchurSolution:
    """The solution at intrinsics theta (fx, fy, cx, cy px, dist…), poses R (n, 3, 3), t (n, 3) mm, with its RMS
    over every corner of the solved (given) image points, px."""
    K = np.array([[theta[0], 0.0, theta[2]], [0.0, theta[1], theta[3]], [0.0, 0.0, 1.0]])
    rvecs = np.array([rvec_from_matrix(Ri) for Ri in R])
    p_cam = np.einsum("mij,mj->mi", R[solver.owner], solver.obj) + t[solver.owner]
    uv, _ = project_with_jacobian(p_cam[None], K[None], theta[None, 4:])
    rms = float(np.sqrt(np.mean(np.sum((solver.img - uv[0]) ** 2, axis=1))))
    return SchurSolution(K, theta[4:].copy(), rvecs, t.copy(), rms, iterations)
