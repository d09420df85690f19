"""Resampled uncertainty: a grouped delete-one jackknife over views (calibration, ΔY) and stops (errors).

Why a jackknife and not a bootstrap: it needs no seed (the same data always give the same σ), it costs
one re-solve per group (≤ `DEFAULT_GROUPS`), and every replicate keeps all views but one group, so a
replicate is never the degenerate resample a bootstrap draws now and then (a handful of distinct views
of 8). Its variance estimate is conservative (Efron–Stein: it over- rather than under-estimates), the
direction that matters for a σ someone acts on.

Every re-solve starts from the full solution (K, distortion, poses: `ReplicateSolver`, `Reposer`):
a replicate differs from it by about σ, so a few Gauss–Newton steps reach the minimum a cold re-solve finds.

Jackknife: the n items are dealt round-robin into g = min(n, max_groups) groups (g = n is the plain
delete-one jackknife); θ_k is the estimate without group k, and σ² = (g − 1)/g · Σ_k (θ_k − θ̄)².

ΔY of a location (README "Conventions") is a mean over fixed robot stops: the spread of Δy between stops
is the board's real orientation changing, not noise, so σ(ΔY) is *not* a jackknife of the mean over
views. It has two parts: the intrinsics (every view posed under every replicate's K and distortion — where the
replicate's own solve left its pose at that replicate's minimum when it has poses, else re-posed from its
full-model pose, all views and replicates together, `Reposer` — and ΔY is recomputed over all of them — the
jackknife spread is what an error in the camera model does to ΔY), and each view's own pose noise (σ of its
rvec from the Gauss–Newton covariance of its reprojection, scaled by its residuals, carried through Δy).
σ²(ΔY_mean) = σ²_jk + Σ σ²(Δy_i) / n².

Frames and units: image points px (OpenCV pixel centres), object points board frame mm, poses
cam_from_board (rvec rad, tvec mm), Δy and ΔY mm (camera y), errors mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board, delta_y, labelled_corners_cam
from vantage.core.calibration import CalibrationOptions, CalibrationResult, ViewCorrespondence
from vantage.core.calibration_replicates import ReplicateSolver
from vantage.core.projection import remove_skew, unskewed
from vantage.core.reposing import Reposer, project_pose, rotations
from vantage.core.reposing import refine_pose as refine_pose
from vantage.core.reposing import solve_pose as solve_pose
from vantage.errors import InvalidInputError

METHOD = "jackknife"
#: Re-solves per calibration at most (views are grouped beyond this), the default of `--resample`.
DEFAULT_GROUPS = 20
_INTRINSICS = ("fx", "fy", "cx", "cy")
#: A replicate's LM stops here: σ agree with 100 iterations / 1e-12 to 4 digits on the simulated scene, at
#: two thirds of the cost (the full solve keeps the service's criteria).
_REPLICATE_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-6)


def jackknife_groups(n: int, max_groups: int) -> list[NDArray[np.int64]]:
    """Indices 0…n−1 dealt round-robin into min(n, max_groups) groups (each a 1-D index array)."""
    if n < 2 or max_groups < 2:
        raise InvalidInputError(f"a jackknife needs ≥ 2 items and ≥ 2 groups, got {n} items, {max_groups} groups")
    g = min(n, max_groups)
    idx = np.arange(n)
    return [idx[idx % g == k] for k in range(g)]


def jackknife_std(replicates: NDArray[np.float64]) -> NDArray[np.float64]:
    """σ of the estimate from its g leave-one-group-out replicates (g, …): √((g−1)/g · Σ(θ_k − θ̄)²)."""
    r = np.asarray(replicates, dtype=np.float64)
    g = r.shape[0]
    if g < 2:
        raise InvalidInputError(f"a jackknife needs at least 2 replicates, got {g}")
    se: NDArray[np.float64] = np.sqrt((g - 1) / g * np.sum((r - r.mean(axis=0)) ** 2, axis=0))
    return se


@dataclass(frozen=True)
class IntrinsicsReplicates:
    """The camera model re-solved without each group of views.

    `K` (g, 3, 3) px, `dist` (g, m) OpenCV order; `std` the jackknife σ of fx, fy, cx, cy (px; None when
    the parameter is held fixed); `n` = g groups over `n_views` views. When the replicates were solved with
    their poses (`ReplicateSolver.solve_posed`): `R` (g, n_views, 3, 3) and `t` (g, n_views, 3) mm every view's
    pose (cam_from_board) where each replicate's solve left it (NaN where its step was singular), and
    `view_names` the views' names in that order; otherwise None, None and ().
    """

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    std: dict[str, float | None]
    n: int
    n_views: int
    method: str = METHOD
    R: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    t: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    view_names: tuple[str, ...] = field(default=(), repr=False, compare=False)

    def as_dict(self) -> dict[str, object]:
        """`{"fx": …, "fy": …, "cx": …, "cy": …, "method": "jackknife", "n": g}` (px)."""
        return {**{k: self.std[k] for k in _INTRINSICS}, "method": self.method, "n": self.n,
                "n_views": self.n_views}


def _solve(views: Sequence[ViewCorrespondence], image_size: tuple[int, int], options: CalibrationOptions,
           K0: NDArray[np.float64], dist0: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """K, dist of `views` by OpenCV's Levenberg–Marquardt from the full solve's K0, dist0 (the fallback of
    `ReplicateSolver`; a replicate differs from the full solution by about σ, so a few iterations suffice).

    A skewed K0 (OpenCV refuses a non-zero K[0, 1]): γ held at K0's, the image points moved by K₀·K0⁻¹
    (`projection.remove_skew`, K₀ = K0 unskewed; its fy, cy those of K0, the replicate's differ by about σ)."""
    gamma = float(K0[0, 1])
    obj = [v.object_points_mm.astype(np.float32) for v in views]
    img = [(remove_skew(v.image_points_px, K0) if gamma else v.image_points_px).astype(np.float32).reshape(-1, 1, 2)
           for v in views]
    flags = options.cv_flags() | cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_USE_LU
    _, K_cv, dist, _, _ = cv2.calibrateCamera(obj, img, tuple(image_size), unskewed(K0), dist0.copy(), flags=flags,
                                              criteria=_REPLICATE_CRITERIA)
    K = np.array(K_cv, dtype=np.float64)
    K[0, 1] = gamma
    return K, np.asarray(dist, dtype=np.float64).ravel()[: dist0.size]



def resample_intrinsics(views: Sequence[ViewCorrespondence], image_size: tuple[int, int],
                        options: CalibrationOptions, K: NDArray[np.float64], dist: NDArray[np.float64],
                        max_groups: int = DEFAULT_GROUPS, rvecs: NDArray[np.float64] | None = None,
                        tvecs: NDArray[np.float64] | None = None, workers: int = 1,
                        executor: Executor | None = None) -> IntrinsicsReplicates | None:
    """Jackknife of a calibration of `views` (those it used) whose full solution is `K`, `dist` and, when
    given, the poses `rvecs` (n, 3) rad / `tvecs` (n, 3) mm of the views (cam_from_board).

    With the poses every replicate is warm-started from the full solution (`ReplicateSolver`; OpenCV's
    warm-started LM where it does not converge, for the rational model and for a skewed K); without them
    OpenCV's, from K and dist (CALIB_USE_INTRINSIC_GUESS | CALIB_USE_LU; `calibrateCamera` takes no pose guess).
    Returns None when fewer than 3 views (a replicate needs 2) or `max_groups` < 2 (resampling off).
    `workers`: threads the warm-started replicates are split over (the same figures to the bit); with
    `executor` (a process pool) the processes of that pool instead (`ReplicateSolver.solve_posed`).
    """
    n = len(views)
    if n < 3 or max_groups < 2:
        return None
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64).ravel()
    # the rational model's undamped Gauss–Newton step overshoots (k4…k6 nearly redundant with k1…k3): OpenCV's LM
    solver = None
    if rvecs is not None and tvecs is not None and options.dist_model != "rational" and K[0, 1] == 0:
        solver = ReplicateSolver(views, options, K, dist, rvecs, tvecs)
    groups = jackknife_groups(n, max_groups)
    warm = solver.solve_posed(groups, workers, executor) if solver is not None else [None] * len(groups)
    Ks, ds, Rs, ts = [], [], [], []
    for group, solved in zip(groups, warm, strict=True):
        drop = set(group.tolist())
        keep = [i for i in range(n) if i not in drop]
        if solved is not None:
            Kk, dk, Rk, tk = solved
        else:  # OpenCV's solve gives no poses: σ(ΔY) starts them itself (`replicate_delta_y_means`)
            Kk, dk = _solve([views[i] for i in keep], image_size, options, K, dist)
            Rk, tk = np.full((n, 3, 3), np.nan), np.full((n, 3), np.nan)
        Ks.append(Kk)
        ds.append(dk)
        Rs.append(Rk)
        ts.append(tk)
    K_arr, d_arr = np.array(Ks), np.array(ds)
    values = np.stack([K_arr[:, 0, 0], K_arr[:, 1, 1], K_arr[:, 0, 2], K_arr[:, 1, 2]], axis=1)
    sd = jackknife_std(values)
    fixed = options.fixed()
    std = {k: (None if k in fixed else float(sd[i])) for i, k in enumerate(_INTRINSICS)}
    if solver is None:
        return IntrinsicsReplicates(K=K_arr, dist=d_arr, std=std, n=len(Ks), n_views=n)
    return IntrinsicsReplicates(K=K_arr, dist=d_arr, std=std, n=len(Ks), n_views=n, R=np.array(Rs), t=np.array(ts),
                                view_names=tuple(v.name for v in views))


def resample_calibration(result: CalibrationResult, max_groups: int = DEFAULT_GROUPS,
                         workers: int = 1, executor: Executor | None = None) -> IntrinsicsReplicates | None:
    """`resample_intrinsics` of the views `result` used (its exclusions stay out), warm-started from its
    solution: K, distortion and every view's pose; its replicates on `workers` threads (or, with `executor`, in
    `workers` batches on that process pool)."""
    by_name = {c.name: c for c in result.correspondences}
    used = [by_name[v.name] for v in result.views]
    return resample_intrinsics(used, result.image_size, result.options, result.K, result.dist, max_groups,
                               rvecs=np.array([v.rvec for v in result.views]),
                               tvecs=np.array([v.tvec_mm for v in result.views]), workers=workers,
                               executor=executor)


def pose_std(view: ViewCorrespondence, K: NDArray[np.float64], dist: NDArray[np.float64],
             rvec: NDArray[np.float64], tvec: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """σ of (rvec rad, tvec mm) of one view given the camera model, and its RMS px.

    Gauss–Newton covariance s²·(JᵀJ)⁻¹ of the reprojection in the 6 pose parameters, s² the residual
    variance with 2n − 6 degrees of freedom. Returns (σ (6,), rms_px).
    """
    obj = view.object_points_mm.astype(np.float64)
    img = view.image_points_px.astype(np.float64)
    proj, J = project_pose(obj, rvec, tvec, K, dist)  # K[0, 1] honoured (OpenCV's projectPoints drops it)
    resid = img - proj
    dof = max(2 * len(obj) - 6, 1)
    s2 = float(np.sum(resid**2)) / dof
    cov = s2 * np.linalg.pinv(J.T @ J)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None)), float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))


def delta_y_sigma_from_pose(board: Board, rvec: NDArray[np.float64], tvec: NDArray[np.float64],
                       std_rvec: NDArray[np.float64]) -> float:
    """σ of one view's Δy (mm) from σ of its rvec (rad, 3,), by central differences (translation cancels)."""
    steps = np.diag([max(float(std_rvec[k]), 1e-9) for k in range(3)])
    # the six perturbed poses in one call (row by row the same arithmetic as one call each): +h_k, then −h_k
    dy = delta_y(labelled_corners_cam(board, np.concatenate([rvec + steps, rvec - steps]), np.repeat(
        np.asarray(tvec, dtype=np.float64).reshape(1, 3), 6, axis=0)))
    out = 0.0
    for k in range(3):
        out += ((dy[k] - dy[3 + k]) / 2.0) ** 2  # (∂Δy/∂r_k · σ_k)²
    return float(np.sqrt(out))


def rvec_stds(views: Sequence[ViewCorrespondence], K: NDArray[np.float64], dist: NDArray[np.float64],
              rvecs: NDArray[np.float64], tvecs: NDArray[np.float64]) -> NDArray[np.float64]:
    """σ of each view's rvec (n, 3) rad given the camera model `K` (3×3 px), `dist`: `pose_std`'s Gauss–Newton
    covariance s²·(JᵀJ)⁻¹ (s² with 2m − 6 degrees of freedom, m the view's corners) for every view, its pose
    cam_from_board `rvecs` (n, 3) rad, `tvecs` (n, 3) mm; the 6 × 6 inverses taken together."""
    H = np.empty((len(views), 6, 6))
    s2 = np.empty(len(views))
    for i, (view, r, t) in enumerate(zip(views, rvecs, tvecs, strict=True)):
        proj, J = project_pose(view.object_points_mm.astype(np.float64), r, t, K, dist)  # K[0, 1] honoured
        resid = view.image_points_px.astype(np.float64) - proj
        H[i] = J.T @ J
        s2[i] = float(np.sum(resid**2)) / max(2 * len(resid) - 6, 1)
    cov = s2[:, None] * np.diagonal(np.linalg.pinv(H), axis1=1, axis2=2)[:, :3]
    out: NDArray[np.float64] = np.sqrt(np.clip(cov, 0.0, None))
    return out


def delta_y_sigmas_from_rvecs(board: Board, rvecs: NDArray[np.float64],
                              std_rvecs: NDArray[np.float64]) -> NDArray[np.float64]:
    """σ of each view's Δy (n,) mm from σ of its rvec `std_rvecs` (n, 3) rad, its rvec `rvecs` (n, 3) rad
    (cam_from_board), by central differences (`delta_y_sigma_from_pose`, every view at once: Δy = R[1]·(p1 + p2 −
    p3 − p4), translation cancels)."""
    p = board.labelled_corners_board()
    lever = p[0] + p[1] - p[2] - p[3]
    steps = np.maximum(std_rvecs, 1e-9)[:, :, None] * np.eye(3)[None]  # (n, 3, 3): row k = h_k along axis k
    turned = np.concatenate([rvecs[:, None] + steps, rvecs[:, None] - steps], axis=1)  # (n, 6, 3): +h_k, −h_k
    dy = (rotations(turned.reshape(-1, 3))[:, 1, :] @ lever).reshape(len(rvecs), 6)
    out: NDArray[np.float64] = np.sqrt(np.sum(((dy[:, :3] - dy[:, 3:]) / 2.0) ** 2, axis=1))
    return out


def replicate_delta_y_means(board: Board, views: Sequence[ViewCorrespondence], rvecs: NDArray[np.float64],
                            tvecs: NDArray[np.float64], K: NDArray[np.float64], dist: NDArray[np.float64],
                            replicates: IntrinsicsReplicates,
                            names: Sequence[str] | None = None) -> NDArray[np.float64]:
    """(g,) mm: ΔY (mean Δy over `views`) under each replicate camera model, every view posed under it. Δy =
    (y_p1 + y_p2) − (y_p3 + y_p4) of R·p + t depends on the rotation alone: R[1]·(p1 + p2 − p3 − p4).

    Where the replicates hold every one of these views' poses (`IntrinsicsReplicates.R`, `t`; `names`: the
    views' names in the replicates' solve, default their own), those are the poses: the jackknife's Gauss–Newton
    stopped at each replicate's minimum in its intrinsics and every kept view's pose together (a pose's gradient
    is zero there), and moved each dropped view by its Gauss–Newton step under the replicate's final intrinsics
    (`ReplicateSolver.solve_posed`). Re-posing them again (`Reposer` from there, one projection of every corner
    under every replicate) moved no rotation by more than 7e-11 rad on the demo's joint model, 2e-10 on the real
    sets (tests: σ equal to it to 1e-8 and 1e-6 relative, to `refine_pose` per view and replicate to 3 significant
    digits, on the demo's scene and the real sets).
    Otherwise (no poses: OpenCV's fallback solve, a stored or file model) every view is re-posed by `Reposer`
    from its full-model pose (`rvecs` (n, 3) rad, `tvecs` (n, 3) mm, cam_from_board), moved first to first
    order with the intrinsics."""
    p = board.labelled_corners_board()
    lever = p[0] + p[1] - p[2] - p[3]
    posed = _replicate_poses(replicates, [v.name for v in views] if names is None else list(names))
    R = posed[0] if posed is not None else Reposer(views, rvecs, tvecs).repose(
        np.asarray(replicates.K, dtype=np.float64),
        np.asarray(replicates.dist, dtype=np.float64).reshape(len(replicates.K), -1),
        np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64).ravel())
    out: NDArray[np.float64] = np.mean(R[:, :, 1, :] @ lever, axis=1)
    return out


def _replicate_poses(replicates: IntrinsicsReplicates,
                     names: list[str]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """(R (g, n, 3, 3), t (g, n, 3) mm) the poses of the views `names` where each replicate's solve left them
    (`replicates.R`, `t`), or None when it holds none, lacks one of the names or one of theirs is NaN."""
    if replicates.R is None or replicates.t is None or not names:
        return None
    index = {name: i for i, name in enumerate(replicates.view_names)}
    if any(name not in index for name in names):
        return None
    rows = [index[name] for name in names]
    R, t = replicates.R[:, rows], replicates.t[:, rows]
    return (R.copy(), t.copy()) if bool(np.all(np.isfinite(R)) and np.all(np.isfinite(t))) else None


@dataclass(frozen=True)
class DeltaYUncertainty:
    """σ of a location's ΔY (mm): `mean_mm`, `sum_mm` and their parts (intrinsics jackknife, view poses)."""

    mean_mm: float
    sum_mm: float
    intrinsics_mm: float
    views_mm: float
    n_views: int
    method: str

    def as_dict(self) -> dict[str, object]:
        return {"delta_y_mean_sigma_mm": self.mean_mm, "delta_y_sum_sigma_mm": self.sum_mm,
                "delta_y_intrinsics_sigma_mm": self.intrinsics_mm, "delta_y_views_sigma_mm": self.views_mm,
                "n_views": self.n_views, "method": self.method}


def delta_y_uncertainty(board: Board, views: Sequence[ViewCorrespondence], rvecs: NDArray[np.float64],
                        tvecs: NDArray[np.float64], K: NDArray[np.float64], dist: NDArray[np.float64],
                        replicates: IntrinsicsReplicates | None,
                        names: Sequence[str] | None = None) -> DeltaYUncertainty:
    """σ(ΔY) of one location (module docstring) from its used `views`, their poses (n, 3) rad / mm under
    the camera model `K`, `dist`, and the jackknife `replicates` of that model (None: taken as exact);
    `names`: the views' names in the replicates' solve (`replicate_delta_y_means`; default their own)."""
    n = len(views)
    if n == 0 or len(rvecs) != n or len(tvecs) != n:
        raise InvalidInputError(f"{n} views with {len(rvecs)} rvecs and {len(tvecs)} tvecs; need one pose each")
    sd_rvecs = rvec_stds(views, K, dist, np.asarray(rvecs, dtype=np.float64).reshape(-1, 3),
                         np.asarray(tvecs, dtype=np.float64).reshape(-1, 3))
    sigma_views = float(np.sqrt(np.sum(delta_y_sigmas_from_rvecs(board, np.asarray(rvecs, dtype=np.float64)
                                                                 .reshape(-1, 3), sd_rvecs) ** 2))) / n
    sigma_intr = 0.0
    method = "view poses (Gauss–Newton σ); intrinsics taken as exact"
    if replicates is not None:
        means = replicate_delta_y_means(board, views, rvecs, tvecs, K, dist, replicates, names)
        sigma_intr = float(jackknife_std(means))
        method = f"{replicates.method} of the intrinsics over {replicates.n} view groups + view poses (Gauss–Newton σ)"
    mean = float(np.hypot(sigma_intr, sigma_views))
    return DeltaYUncertainty(mean_mm=mean, sum_mm=n * mean, intrinsics_mm=sigma_intr, views_mm=sigma_views,
                         n_views=n, method=method)


def error_jackknife(c_cam_mm: NDArray[np.float64], p_tracker_mm: NDArray[np.float64],
                    collinear: bool) -> float | None:
    """Jackknife σ (mm) of the overall detection error (mean ‖e‖ after the best-fit rigid transform)
    over the n ≥ 4 matched stops: each replicate re-fits without one stop and averages ‖e‖ over the rest.

    `c_cam_mm`, `p_tracker_mm` (n, 3) mm; `collinear` fits the line model of degenerate stops.
    None for fewer than 4 stops.
    """
    from vantage.core.registration import kabsch_stack, line_fit, without_each

    c = np.asarray(c_cam_mm, dtype=np.float64)
    p = np.asarray(p_tracker_mm, dtype=np.float64)
    n = len(c)
    if n < 4:
        return None
    cs, ps = without_each(c), without_each(p)
    if collinear:
        fits = [line_fit(ci, pi) for ci, pi in zip(cs, ps, strict=True)]
        R, t = np.array([f[0] for f in fits]), np.array([f[1] for f in fits])
    else:
        R, t = kabsch_stack(cs, ps)  # every replicate's fit in one pass
    e = np.sum(R[:, None, :, :] * cs[:, :, None, :], axis=3) + t[:, None, :] - ps
    return float(jackknife_std(np.mean(np.linalg.norm(e, axis=2), axis=1)))
