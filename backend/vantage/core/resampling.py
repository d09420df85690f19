"""Resampled uncertainty: a grouped delete-one jackknife over views (calibration, ΔY) and stops (errors).

Why a jackknife and not a bootstrap: it needs no seed (the same data always give the same σ), it costs
one re-solve per group (≤ `DEFAULT_GROUPS`), and every replicate keeps all views but one group, so a
replicate is never the degenerate resample a bootstrap draws now and then (a handful of distinct views
of 8). Its variance estimate is conservative (Efron–Stein: it over- rather than under-estimates), the
direction that matters for a σ someone acts on.

Every re-solve starts from the full solution (K, distortion, poses: `_ReplicateSolver`, `refine_pose`):
a replicate differs from it by about σ, so a few Gauss–Newton steps reach the minimum a cold re-solve finds.

Jackknife: the n items are dealt round-robin into g = min(n, max_groups) groups (g = n is the plain
delete-one jackknife); θ_k is the estimate without group k, and σ² = (g − 1)/g · Σ_k (θ_k − θ̄)².

ΔY of a location (README "Conventions") is a mean over fixed robot stops: the spread of Δy between stops
is the board's real orientation changing, not noise, so σ(ΔY) is *not* a jackknife of the mean over
views. It has two parts: the intrinsics (every replicate's K and distortion re-pose every view from its
full-model pose, `refine_pose`, and ΔY is recomputed over all of them — the jackknife spread is what an
error in the camera model does to ΔY), and each view's own pose noise (σ of its rvec from the Gauss–Newton covariance of
its reprojection, scaled by its residuals, carried through Δy). σ²(ΔY_mean) = σ²_jk + Σ σ²(Δy_i) / n².

Frames and units: image points px (OpenCV pixel centres), object points board frame mm, poses
cam_from_board (rvec rad, tvec mm), Δy and ΔY mm (camera y), errors mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board, delta_y, labelled_corners_cam
from vantage.core.calibration import CalibrationOptions, CalibrationResult, ViewCorrespondence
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
    the parameter is held fixed); `n` = g groups over `n_views` views.
    """

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    std: dict[str, float | None]
    n: int
    n_views: int
    method: str = METHOD

    def as_dict(self) -> dict[str, object]:
        """`{"fx": …, "fy": …, "cx": …, "cy": …, "method": "jackknife", "n": g}` (px)."""
        return {**{k: self.std[k] for k in _INTRINSICS}, "method": self.method, "n": self.n,
                "n_views": self.n_views}


def _solve(views: Sequence[ViewCorrespondence], image_size: tuple[int, int], options: CalibrationOptions,
           K0: NDArray[np.float64], dist0: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """K, dist of `views` by OpenCV's Levenberg–Marquardt from the full solve's K0, dist0 (the fallback of
    `_ReplicateSolver`; a replicate differs from the full solution by about σ, so a few iterations suffice)."""
    obj = [v.object_points_mm.astype(np.float32) for v in views]
    img = [v.image_points_px.astype(np.float32).reshape(-1, 1, 2) for v in views]
    flags = options.cv_flags() | cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_USE_LU
    _, K, dist, _, _ = cv2.calibrateCamera(obj, img, tuple(image_size), K0.copy(), dist0.copy(), flags=flags,
                                           criteria=_REPLICATE_CRITERIA)
    return np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64).ravel()[: dist0.size]


#: Gauss–Newton iterations of a replicate at most, and the cost reduction its step predicts (relative to the
#: cost) under which it has converged: 2–4 iterations from the full solution.
_GN_MAX_ITERATIONS = 10
_GN_COST_TOLERANCE = 1e-11


class _ReplicateSolver:
    """Re-solves of one calibration without groups of its views, warm-started from its full solution.

    Gauss–Newton on the reprojection error in the free intrinsics (those `options` leave free, the way
    `CalibrationOptions.cv_flags` tells OpenCV) and every kept view's pose, started at the full solution's
    K, distortion and poses (cam_from_board, rvec rad / tvec mm), the poses eliminated per view (Schur
    complement: a 6×6 block each, so the cost is linear in the views). The first step of every replicate
    reuses the full solution's Jacobians (their sum minus the dropped views'). It solves the same least-squares
    problem as `calibrateCamera`, so it converges to the same minimum (tests: σ equal to a cold re-solve's to
    3 significant digits). Image points px, object points board frame mm.
    """

    def __init__(self, views: Sequence[ViewCorrespondence], options: CalibrationOptions, K: NDArray[np.float64],
                 dist: NDArray[np.float64], rvecs: NDArray[np.float64], tvecs: NDArray[np.float64]) -> None:
        self.views, self.options = list(views), options
        self.K, self.dist = np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64).ravel()
        self.rvecs = np.asarray(rvecs, dtype=np.float64).reshape(-1, 3)
        self.tvecs = np.asarray(tvecs, dtype=np.float64).reshape(-1, 3)
        self.T = self._free_map()
        self.blocks = [self._block(i, self.K, self.dist, self.rvecs[i], self.tvecs[i]) for i in range(len(self.views))]

    def _free_map(self) -> NDArray[np.float64]:
        """(4 + m, q) map from the q free intrinsics to (fx, fy, cx, cy, dist…): fixed ones get no column;
        with a fixed aspect ratio fx moves with fy."""
        nd = self.dist.size
        fixed = self.options.fixed()
        cols: list[NDArray[np.float64]] = []
        e = np.eye(4 + nd)
        if self.options.fix_aspect_ratio:
            cols.append(e[0] * (self.K[0, 0] / self.K[1, 1]) + e[1])
        else:
            cols += [e[0], e[1]]
        cols += [e[2 + k] for k, name in enumerate(("cx", "cy")) if name not in fixed]
        names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
        cols += [e[4 + k] for k in range(nd) if names[k] not in fixed]
        return np.array(cols).T

    def _block(self, i: int, K: NDArray[np.float64], dist: NDArray[np.float64], rvec: NDArray[np.float64],
               tvec: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """(U, W, V, b_intr, b_pose, cost) of view i: the normal-equation blocks of its reprojection."""
        v = self.views[i]
        proj, jac = cv2.projectPoints(v.object_points_mm, rvec, tvec, K, dist)
        r = (v.image_points_px - proj.reshape(-1, 2)).ravel()
        jac = np.asarray(jac, dtype=np.float64)
        Jp = np.asarray(jac[:, :6], dtype=np.float64)
        Ji = np.asarray(jac[:, 6:] @ self.T, dtype=np.float64)
        blocks: tuple[NDArray[np.float64], ...] = (Ji.T @ Ji, Ji.T @ Jp, Jp.T @ Jp, Ji.T @ r, Jp.T @ r,
                                                   np.array(float(r @ r)))
        return blocks

    def _intrinsics(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(K, dist) of the full intrinsic vector (fx, fy, cx, cy, dist…)."""
        K = np.array([[theta[0], 0.0, theta[2]], [0.0, theta[1], theta[3]], [0.0, 0.0, 1.0]])
        return K, theta[4:].copy()

    def solve(self, keep: Sequence[int]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(K, dist) of the views `keep` (indices), or None where Gauss–Newton does not converge."""
        theta = np.concatenate([[self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]], self.dist])
        rv, tv = self.rvecs[list(keep)].copy(), self.tvecs[list(keep)].copy()
        blocks = [self.blocks[i] for i in keep]
        cost = sum(float(b[5]) for b in blocks)
        for _ in range(_GN_MAX_ITERATIONS):
            q = self.T.shape[1]
            S, rhs = np.zeros((q, q)), np.zeros(q)
            Vinv = []
            try:
                for U, W, V, bi, bp, _c in blocks:
                    vi = np.linalg.inv(V)
                    Vinv.append(vi)
                    S += U - W @ vi @ W.T
                    rhs += bi - W @ vi @ bp
                d_free = np.linalg.solve(S, rhs)
            except np.linalg.LinAlgError:
                return None  # a degenerate view or intrinsics block: OpenCV's damped solver decides
            d_theta = self.T @ d_free
            new_theta = theta + d_theta
            if float(d_free @ rhs) <= _GN_COST_TOLERANCE * cost:
                return self._intrinsics(new_theta)  # converged: this step no longer lowers the cost
            K, dist = self._intrinsics(new_theta)
            new_rv, new_tv = rv.copy(), tv.copy()
            for j, (_U, W, _V, _bi, bp, _c) in enumerate(blocks):
                d_pose = Vinv[j] @ (bp - W.T @ d_free)
                new_rv[j] += d_pose[:3]
                new_tv[j] += d_pose[3:]
            new_blocks = [self._block(i, K, dist, new_rv[j], new_tv[j]) for j, i in enumerate(keep)]
            new_cost = sum(float(b[5]) for b in new_blocks)
            if not np.isfinite(new_cost) or new_cost > cost * (1 + 1e-9) + 1e-12:
                return None  # not descending: leave it to OpenCV's damped solver
            theta, rv, tv, blocks, cost = new_theta, new_rv, new_tv, new_blocks, new_cost
        return None


def resample_intrinsics(views: Sequence[ViewCorrespondence], image_size: tuple[int, int],
                        options: CalibrationOptions, K: NDArray[np.float64], dist: NDArray[np.float64],
                        max_groups: int = DEFAULT_GROUPS, rvecs: NDArray[np.float64] | None = None,
                        tvecs: NDArray[np.float64] | None = None) -> IntrinsicsReplicates | None:
    """Jackknife of a calibration of `views` (those it used) whose full solution is `K`, `dist` and, when
    given, the poses `rvecs` (n, 3) rad / `tvecs` (n, 3) mm of the views (cam_from_board).

    With the poses every replicate is warm-started from the full solution (`_ReplicateSolver`; OpenCV's
    warm-started LM where it does not converge, for the rational model and for a skewed K); without them
    OpenCV's, from K and dist (CALIB_USE_INTRINSIC_GUESS | CALIB_USE_LU; `calibrateCamera` takes no pose guess).
    Returns None when fewer than 3 views (a replicate needs 2) or `max_groups` < 2 (resampling off).
    """
    n = len(views)
    if n < 3 or max_groups < 2:
        return None
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64).ravel()
    # the rational model's undamped Gauss–Newton step overshoots (k4…k6 nearly redundant with k1…k3): OpenCV's LM
    solver = None
    if rvecs is not None and tvecs is not None and options.dist_model != "rational" and K[0, 1] == 0:
        solver = _ReplicateSolver(views, options, K, dist, rvecs, tvecs)
    Ks, ds = [], []
    for group in jackknife_groups(n, max_groups):
        drop = set(group.tolist())
        keep = [i for i in range(n) if i not in drop]
        solved = solver.solve(keep) if solver is not None else None
        Kk, dk = solved if solved is not None else _solve([views[i] for i in keep], image_size, options, K, dist)
        Ks.append(Kk)
        ds.append(dk)
    K_arr, d_arr = np.array(Ks), np.array(ds)
    values = np.stack([K_arr[:, 0, 0], K_arr[:, 1, 1], K_arr[:, 0, 2], K_arr[:, 1, 2]], axis=1)
    sd = jackknife_std(values)
    fixed = options.fixed()
    std = {k: (None if k in fixed else float(sd[i])) for i, k in enumerate(_INTRINSICS)}
    return IntrinsicsReplicates(K=K_arr, dist=d_arr, std=std, n=len(Ks), n_views=n)


def resample_calibration(result: CalibrationResult, max_groups: int = DEFAULT_GROUPS) -> IntrinsicsReplicates | None:
    """`resample_intrinsics` of the views `result` used (its exclusions stay out), warm-started from its
    solution: K, distortion and every view's pose."""
    by_name = {c.name: c for c in result.correspondences}
    used = [by_name[v.name] for v in result.views]
    return resample_intrinsics(used, result.image_size, result.options, result.K, result.dist, max_groups,
                               rvecs=np.array([v.rvec for v in result.views]),
                               tvecs=np.array([v.tvec_mm for v in result.views]))


def solve_pose(view: ViewCorrespondence, K: NDArray[np.float64], dist: NDArray[np.float64],
               rvec0: NDArray[np.float64] | None = None,
               tvec0: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """cam_from_board (rvec rad, tvec mm) of one view for a given camera model: `solvePnP`, then
    Levenberg–Marquardt refinement (`solvePnPRefineLM`). `rvec0`/`tvec0` start it (else IPPE/homography)."""
    obj = view.object_points_mm.astype(np.float64)
    img = view.image_points_px.astype(np.float64)
    if rvec0 is not None and tvec0 is not None:
        ok, r, t = cv2.solvePnP(obj, img, K, dist, np.asarray(rvec0, dtype=np.float64).reshape(3, 1).copy(),
                                np.asarray(tvec0, dtype=np.float64).reshape(3, 1).copy(), useExtrinsicGuess=True,
                                flags=cv2.SOLVEPNP_ITERATIVE)
    else:
        ok, r, t = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE if np.allclose(obj[:, 2], 0)
                                else cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise InvalidInputError(f"view {view.name!r}: solvePnP found no pose")
    r, t = cv2.solvePnPRefineLM(obj, img, K, dist, r, t)
    return np.asarray(r, dtype=np.float64).reshape(3), np.asarray(t, dtype=np.float64).reshape(3)


def refine_pose(view: ViewCorrespondence, K: NDArray[np.float64], dist: NDArray[np.float64],
                rvec0: NDArray[np.float64], tvec0: NDArray[np.float64],
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """cam_from_board (rvec rad, tvec mm) of one view under a camera model close to the one its pose `rvec0`,
    `tvec0` was solved with (a jackknife replicate's): Gauss–Newton on the reprojection from that pose, 2–3
    steps; `solve_pose` where it does not converge. Same minimum as `solve_pose` (tests)."""
    obj = view.object_points_mm.astype(np.float64)
    img = view.image_points_px.astype(np.float64)
    r = np.asarray(rvec0, dtype=np.float64).reshape(3).copy()
    t = np.asarray(tvec0, dtype=np.float64).reshape(3).copy()
    proj, jac = cv2.projectPoints(obj, r, t, K, dist)
    res = (img - proj.reshape(-1, 2)).ravel()
    cost = float(res @ res)
    for _ in range(_GN_MAX_ITERATIONS):
        J = np.asarray(jac, dtype=np.float64)[:, :6]
        g = J.T @ res
        try:
            step = np.linalg.solve(J.T @ J, g)
        except np.linalg.LinAlgError:
            break
        if float(step @ g) <= _GN_COST_TOLERANCE * cost:
            return r + step[:3], t + step[3:]
        r_new, t_new = r + step[:3], t + step[3:]
        proj, jac = cv2.projectPoints(obj, r_new, t_new, K, dist)
        res = (img - proj.reshape(-1, 2)).ravel()
        new_cost = float(res @ res)
        if not np.isfinite(new_cost) or new_cost > cost * (1 + 1e-9) + 1e-12:
            break
        r, t, cost = r_new, t_new, new_cost
    return solve_pose(view, K, dist, rvec0, tvec0)


def pose_std(view: ViewCorrespondence, K: NDArray[np.float64], dist: NDArray[np.float64],
             rvec: NDArray[np.float64], tvec: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """σ of (rvec rad, tvec mm) of one view given the camera model, and its RMS px.

    Gauss–Newton covariance s²·(JᵀJ)⁻¹ of the reprojection in the 6 pose parameters, s² the residual
    variance with 2n − 6 degrees of freedom. Returns (σ (6,), rms_px).
    """
    obj = view.object_points_mm.astype(np.float64)
    img = view.image_points_px.astype(np.float64)
    proj, jac = cv2.projectPoints(obj, rvec, tvec, K, dist)
    resid = img - proj.reshape(-1, 2)
    J = np.asarray(jac, dtype=np.float64)[:, :6]
    dof = max(2 * len(obj) - 6, 1)
    s2 = float(np.sum(resid**2)) / dof
    cov = s2 * np.linalg.pinv(J.T @ J)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None)), float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))


def delta_y_sigma_from_pose(board: Board, rvec: NDArray[np.float64], tvec: NDArray[np.float64],
                       std_rvec: NDArray[np.float64]) -> float:
    """σ of one view's Δy (mm) from σ of its rvec (rad, 3,), by central differences (translation cancels)."""
    out = 0.0
    for k in range(3):
        h = max(float(std_rvec[k]), 1e-9)
        step = np.zeros(3)
        step[k] = h
        plus = delta_y(labelled_corners_cam(board, (rvec + step)[None], tvec[None]))[0]
        minus = delta_y(labelled_corners_cam(board, (rvec - step)[None], tvec[None]))[0]
        out += ((plus - minus) / 2.0) ** 2  # (∂Δy/∂r_k · σ_k)²
    return float(np.sqrt(out))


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
                   replicates: IntrinsicsReplicates | None) -> DeltaYUncertainty:
    """σ(ΔY) of one location (module docstring) from its used `views`, their poses (n, 3) rad / mm under
    the camera model `K`, `dist`, and the jackknife `replicates` of that model (None: taken as exact)."""
    n = len(views)
    if n == 0 or len(rvecs) != n or len(tvecs) != n:
        raise InvalidInputError(f"{n} views with {len(rvecs)} rvecs and {len(tvecs)} tvecs; need one pose each")
    var_views = 0.0
    for v, r, t in zip(views, rvecs, tvecs, strict=True):
        sd, _ = pose_std(v, K, dist, r, t)
        var_views += delta_y_sigma_from_pose(board, r, t, sd[:3]) ** 2
    sigma_views = float(np.sqrt(var_views)) / n
    sigma_intr = 0.0
    method = "view poses (Gauss–Newton σ); intrinsics taken as exact"
    if replicates is not None:
        means = []
        for Kk, dk in zip(replicates.K, replicates.dist, strict=True):
            poses = [refine_pose(v, Kk, dk, r, t) for v, r, t in zip(views, rvecs, tvecs, strict=True)]
            dys = delta_y(labelled_corners_cam(board, np.array([p[0] for p in poses]), np.array([p[1] for p in poses])))
            means.append(float(np.mean(dys)))
        sigma_intr = float(jackknife_std(np.array(means)))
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
    from vantage.core.registration import kabsch, line_fit

    c = np.asarray(c_cam_mm, dtype=np.float64)
    p = np.asarray(p_tracker_mm, dtype=np.float64)
    n = len(c)
    if n < 4:
        return None
    reps = []
    for i in range(n):
        keep = np.arange(n) != i
        R, t = (line_fit if collinear else kabsch)(c[keep], p[keep])
        reps.append(float(np.mean(np.linalg.norm(c[keep] @ R.T + t - p[keep], axis=1))))
    return float(jackknife_std(np.array(reps)))
