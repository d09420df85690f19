"""A calibration re-solved without groups of its views (the jackknife's replicates, `vantage.core.resampling`),
every replicate warm-started from the full solution and all of them solved together (`ReplicateSolver`).

Frames and units: image points px (OpenCV pixel centres), object points board frame mm, poses cam_from_board
(rvec rad, tvec mm; R 3×3), camera-frame points mm; intrinsics fx, fy, cx, cy px, distortion OpenCV's order.
"""

from __future__ import annotations

import pickle
from collections.abc import Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core import native
from vantage.core.calibration_types import CalibrationOptions, ViewCorrespondence
from vantage.core.reposing import (
    GN_COST_TOLERANCE,
    GN_MAX_ITERATIONS,
    project_with_jacobian,
    rotations,
)

#: Corners (over all models) projected in one numpy pass of the jackknife's Gauss–Newton.
_CHUNK_CORNERS = 20000


class ReplicateSolver:
    """Re-solves of one calibration without groups of its views, warm-started from its full solution.

    Gauss–Newton on the reprojection error in the free intrinsics (those `options` leave free, the way
    `CalibrationOptions.cv_flags` tells OpenCV) and every kept view's pose, started at the full solution's
    K, distortion and poses (cam_from_board, rvec rad / tvec mm), the poses eliminated per view (Schur
    complement: a 6×6 block each, so the cost is linear in the views). A pose step is R ← Rod(δω)·R,
    t ← t + δt. All replicates are solved together (`solve_all`): every Gauss–Newton step projects every
    corner under every replicate's model in one numpy pass (`project_with_jacobian`, with `intrinsics_jacobian`'s
    columns: OpenCV's model and Jacobian), a replicate's dropped views weighted out. The first step of every replicate
    is the full solution's normal equations without the dropped views'. It solves the same least-squares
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
        #: Whether every intrinsic is free (T the identity): the blocks are then H's and b's own, bit for bit.
        self.identity = self.T.shape[0] == self.T.shape[1] and bool(np.array_equal(self.T, np.eye(len(self.T))))
        self.obj = np.concatenate([v.object_points_mm for v in self.views]).astype(np.float64).reshape(-1, 3)
        self.img = np.concatenate([v.image_points_px for v in self.views]).astype(np.float64).reshape(-1, 2)
        counts = np.array([len(v.object_points_mm) for v in self.views])
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.ends = np.cumsum(counts)
        self.owner = np.repeat(np.arange(len(self.views)), counts)
        self.equal = bool(np.all(counts == counts[0]))
        self.theta0 = np.concatenate([[self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]], self.dist])
        self.R0 = rotations(self.rvecs)
        self.full = self.normal_blocks(self.theta0[None], self.R0[None], self.tvecs[None])

    def __getstate__(self) -> dict[str, Any]:
        """What a batch needs in another process (`solve_posed` with an executor): the arrays, not the views
        (their corners are `obj` and `img` already), only how many there are."""
        state = dict(self.__dict__)
        state["views"] = [None] * len(self.views)
        return state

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

    def normal_blocks(self, theta: NDArray[np.float64], R: NDArray[np.float64],
                      t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Every view's normal-equation blocks under g models (`_chunk_blocks`: intrinsics theta (g, 4 + m) px and
        OpenCV's distortion order, poses R (g, n, 3, 3), t (g, n, 3) mm; U, W, V, b_intr, b_pose, cost px²), the
        models a few at a time (≈ `_CHUNK_CORNERS` corners a pass: the per-corner arrays stay in cache), the same
        arithmetic as all at once. Also the joint model's own solve (`calibration_schur`)."""
        step = max(1, _CHUNK_CORNERS // len(self.obj))
        parts = [self._chunk_blocks(theta[a:a + step], R[a:a + step], t[a:a + step])
                 for a in range(0, len(theta), step)]
        return tuple(np.concatenate(c) for c in zip(*parts, strict=True)) if len(parts) > 1 else parts[0]

    def _chunk_blocks(self, theta: NDArray[np.float64], R: NDArray[np.float64],
                      t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Every view's normal-equation blocks under g models theta (g, 4 + m) (fx, fy, cx, cy px, dist…) with
        poses R (g, n, 3, 3), t (g, n, 3) mm: (U (g, n, q, q), W (g, n, q, 6), V (g, n, 6, 6), b_intr (g, n, q),
        b_pose (g, n, 6), cost (g, n) px²), q the free intrinsics, the pose columns (δω rad, δt mm)."""
        g, n = len(theta), len(self.views)
        K = np.zeros((g, 3, 3))
        K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = theta[:, 0], theta[:, 1], theta[:, 2], theta[:, 3]
        K[:, 2, 2] = 1.0
        dist = np.ascontiguousarray(theta[:, 4:])
        if self.equal:  # (g, n, N, 3) = P (n, N, 3) @ Rᵀ: a batched product, not a gather of M rotations
            rotated = self.obj.reshape(n, -1, 3)[None] @ np.swapaxes(R, 2, 3)
            pts = rotated.reshape(g, -1, 3)
            p = (rotated + t[:, :, None, :]).reshape(g, -1, 3)  # each view's t broadcast, not gathered per corner
        else:
            pts = np.einsum("gmij,mj->gmi", R[:, self.owner], self.obj)
            p = pts + t[:, self.owner]
        ni = theta.shape[1]  # the columns: fx, fy, cx, cy, dist… (mapped to the free ones below), δω, δt
        J = np.empty((g, len(self.obj), 2, ni + 6))
        res = np.empty((g, len(self.obj), 2))
        if not native.jacobian_rows(theta, p, pts, self.img, J, res):
            res = self._jacobian_rows(K, dist, p, pts, J)
        k = ni + 6
        if self.equal:
            Jn = J.reshape(g, n, -1, k)
            JnT = np.swapaxes(Jn, 2, 3)
            H, b = JnT @ Jn, (JnT @ res.reshape(g, n, -1, 1))[..., 0]
        else:
            H, b = np.empty((g, n, k, k)), np.empty((g, n, k))
            for i, (lo, hi) in enumerate(zip(self.starts, self.ends, strict=True)):
                Jv = J[:, lo:hi].reshape(g, -1, k)
                JT = np.swapaxes(Jv, 1, 2)
                H[:, i], b[:, i] = JT @ Jv, (JT @ res[:, lo:hi].reshape(g, -1, 1))[..., 0]
        cost = native.view_costs(res, self.starts)
        if cost is None:
            cost = np.add.reduceat(np.sum(res * res, axis=2), self.starts, axis=1)
        T = self.T
        if self.identity:  # every intrinsic free: the map is the identity, its products would copy the blocks
            return (H[..., :ni, :ni].copy(), H[..., :ni, ni:].copy(), H[..., ni:, ni:], b[..., :ni].copy(),
                    b[..., ni:], cost)
        return (T.T @ H[..., :ni, :ni] @ T, T.T @ H[..., :ni, ni:], H[..., ni:, ni:], b[..., :ni] @ T,
                b[..., ni:], cost)

    def _jacobian_rows(self, K: NDArray[np.float64], dist: NDArray[np.float64], p: NDArray[np.float64],
                       pts: NDArray[np.float64], J: NDArray[np.float64]) -> NDArray[np.float64]:
        """The numpy reference of `native.jacobian_rows` (the compiled kernel `_chunk_blocks` takes where it is built):
        into J (g, M, 2, ni + 6) every corner's rows ∂(u, v)/∂(intrinsics, δω, δt) under g models K (g, 3, 3) px,
        dist (g, m), of the camera-frame corners p = R·P + t and their rotated board points pts = R·P (g, M, 3) mm;
        returns the residuals (g, M, 2) px, detected − projected."""
        ni = 4 + dist.shape[1]
        # the intrinsics' columns and the δt ones (∂(u, v)/∂p) written in place, from one normalisation of the points
        uv, duv = project_with_jacobian(p, K, dist, out=J[..., ni + 3:], intrinsics_out=J[..., :ni])
        # ∂(u, v)/∂δω = R·P × ∂(u, v)/∂p, from contiguous copies of the columns into two scratch arrays (the same
        # products and differences as written out, without a temporary per term)
        qx, qy, qz = (np.ascontiguousarray(pts[:, :, c])[:, :, None] for c in range(3))
        d0, d1, d2 = (np.ascontiguousarray(duv[..., c]) for c in range(3))
        a, b_ = np.empty_like(d0), np.empty_like(d0)
        for col, (x1, y1, x2, y2) in enumerate(((qy, d2, qz, d1), (qz, d0, qx, d2), (qx, d1, qy, d0))):
            np.subtract(np.multiply(x1, y1, out=a), np.multiply(x2, y2, out=b_), out=J[..., ni + col])
        res: NDArray[np.float64] = self.img - uv
        return res

    def _intrinsics(self, theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(K, dist) of the full intrinsic vector (fx, fy, cx, cy, dist…)."""
        K = np.array([[theta[0], 0.0, theta[2]], [0.0, theta[1], theta[3]], [0.0, 0.0, 1.0]])
        return K, theta[4:].copy()

    def _step(self, blocks: Sequence[NDArray[np.float64]],
              keep: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The Gauss–Newton step of r replicates from their blocks (r, n, …) over the views `keep` (r, n):
        (δ free intrinsics (r, q), its predicted cost reduction (r,) px², δ pose (r, n, 6), 0 for a dropped
        view). Raises LinAlgError for a singular kept pose block or reduced system."""
        U, W, V, bi, bp, _ = blocks
        Vinv = np.linalg.inv(np.where(keep[..., None, None], V, np.eye(6)))
        WVi = W @ Vinv
        S = np.sum(np.where(keep[..., None, None], U - WVi @ np.swapaxes(W, 2, 3), 0.0), axis=1)
        rhs = np.sum(np.where(keep[..., None], bi - (WVi @ bp[..., None])[..., 0], 0.0), axis=1)
        d_free = np.linalg.solve(S, rhs[..., None])[..., 0]
        d_pose = (Vinv @ (bp - (np.swapaxes(W, 2, 3) @ d_free[:, None, :, None])[..., 0])[..., None])[..., 0]
        return d_free, np.sum(d_free * rhs, axis=1), np.where(keep[..., None], d_pose, 0.0)

    def _steps(self, blocks: Sequence[NDArray[np.float64]], keep: NDArray[np.bool_]) -> tuple[
            NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """`_step` of every replicate together, or one by one where one of them is singular: (…, ok (r,))."""
        try:
            return (*self._step(blocks, keep), np.ones(len(keep), dtype=bool))
        except np.linalg.LinAlgError:
            q, n = self.T.shape[1], len(self.views)
            d_free, gain, d_pose = np.zeros((len(keep), q)), np.zeros(len(keep)), np.zeros((len(keep), n, 6))
            ok = np.ones(len(keep), dtype=bool)
            for k in range(len(keep)):
                try:
                    d_free[k], gain[k], d_pose[k] = (a[0] for a in self._step([b[k:k + 1] for b in blocks],
                                                                               keep[k:k + 1]))
                except np.linalg.LinAlgError:
                    ok[k] = False  # a degenerate view or intrinsics block: OpenCV's damped solver decides
            return d_free, gain, d_pose, ok

    def solve_all(self, groups: Sequence[NDArray[np.int64]], workers: int = 1) -> list[
            tuple[NDArray[np.float64], NDArray[np.float64]] | None]:
        """(K, dist) of the views without each group (indices), in order; None for a replicate where
        Gauss–Newton does not converge (a singular step, a step that raises the cost, or not converged in
        `GN_MAX_ITERATIONS`). `solve_posed` with the poses left out.

        With `workers` > 1 the replicates are split into that many consecutive batches, each solved on a
        thread of its own (numpy's products and LAPACK release the GIL). A replicate's arithmetic does not
        depend on the others in its batch (every product, inverse and sum is per replicate, as when converged
        ones leave the batch), so the result is the same to the bit as with one batch."""
        return [None if r is None else (r[0], r[1]) for r in self.solve_posed(groups, workers)]

    def solve_posed(self, groups: Sequence[NDArray[np.int64]], workers: int = 1,
                    executor: Executor | None = None) -> list[
            tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None]:
        """`solve_all` with every view's pose where the replicate's solve left it: (K, dist, R (n, 3, 3),
        t (n, 3) mm, cam_from_board) or None; R and t NaN for a view whose pose step was singular.

        A kept view's pose is the replicate's own; a dropped view's (its group's) is moved along too, by its
        Gauss–Newton step under the replicate's intrinsics, δ = V⁻¹(b − Wᵀ·δθ), which enters neither the
        reduced system nor the cost, so K and dist are those of `solve_all` to the bit. The replicate stops
        when its intrinsics have converged, not its poses: they are a start (`reposing.Reposer.repose`'s
        `start`) about one Gauss–Newton step closer to each view's minimum under the replicate's model than the
        full-model pose moved to first order.

        With `executor` (a process pool, e.g. the idle detection workers) and `workers` > 1 the batches go to its
        processes instead of threads: the solver pickled once (its arrays, `__getstate__`) and sent with each
        batch; a batch's arithmetic is the same there (`_solve_batch_of`)."""
        k = max(1, min(int(workers), len(groups)))
        if k == 1:
            return self._solve_batch(groups)
        bounds = [len(groups) * i // k for i in range(k + 1)]
        batches = [list(groups[bounds[i]:bounds[i + 1]]) for i in range(k)]
        if executor is not None:
            blob = pickle.dumps(self, protocol=pickle.HIGHEST_PROTOCOL)
            futures = [executor.submit(_solve_batch_of, blob, batch) for batch in batches]
            return [r for f in futures for r in f.result()]
        with ThreadPoolExecutor(max_workers=k, thread_name_prefix="vantage-replicates") as pool:
            parts = list(pool.map(self._solve_batch, batches))
        return [r for part in parts for r in part]

    def _pose_steps(self, blocks: Sequence[NDArray[np.float64]], keep: NDArray[np.bool_],
                    d_free: NDArray[np.float64], d_pose: NDArray[np.float64]) -> tuple[
                        NDArray[np.float64], NDArray[np.bool_]]:
        """(every view's pose step (r, n, 6): `d_pose` for the kept views as it is, δ = V⁻¹(b − Wᵀ·δθ) for the
        dropped ones; whether it is finite (r, n): False for a dropped view's singular V or non-finite δ, whose
        pose then stays, and for a kept view's non-finite step)."""
        _, W, V, _, bp, _ = blocks
        steps = d_pose.copy()
        drop = ~keep
        if drop.any():
            rhs = bp[drop] - (np.swapaxes(W[drop], 1, 2) @ np.broadcast_to(
                d_free[:, None, :], (*keep.shape, d_free.shape[1]))[drop][..., None])[..., 0]
            try:
                solved = np.linalg.solve(V[drop], rhs[..., None])[..., 0]
            except np.linalg.LinAlgError:
                solved = np.full(rhs.shape, np.nan)
            # a dropped view's failed step leaves its pose where it is; a kept view's step stays as `_steps` gave it
            steps[drop] = np.where(np.all(np.isfinite(solved), axis=1)[:, None], solved, 0.0)
            ok = np.all(np.isfinite(np.where(drop[..., None], 0.0, d_pose)), axis=2)
            ok[drop] = np.all(np.isfinite(solved), axis=1)
            return steps, ok
        return steps, np.all(np.isfinite(steps), axis=2)

    def _solve_batch(self, groups: Sequence[NDArray[np.int64]]) -> list[
            tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None]:
        """`solve_posed` of one batch of replicates together, on the calling thread."""
        g, n = len(groups), len(self.views)
        keep = np.ones((g, n), dtype=bool)
        for k, group in enumerate(groups):
            keep[k, group] = False
        theta = np.repeat(self.theta0[None], g, axis=0)
        R, t = np.repeat(self.R0[None], g, axis=0), np.repeat(self.tvecs[None], g, axis=0)
        blocks = [np.repeat(b, g, axis=0) for b in self.full]
        cost = np.sum(np.where(keep, blocks[5], 0.0), axis=1)
        out: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None] = \
            [None] * g
        live = np.arange(g)  # the replicates still iterating; blocks, theta, R, t, cost are theirs
        for _ in range(GN_MAX_ITERATIONS):
            kp = keep[live]
            d_free, gain, d_pose, ok = self._steps(blocks, kp)
            new_theta = theta + d_free @ self.T.T
            done = ok & (gain <= GN_COST_TOLERANCE * cost)
            if done.any():
                steps, posed = self._pose_steps([b[done] for b in blocks], kp[done], d_free[done], d_pose[done])
                R_done = rotations(steps[..., :3].reshape(-1, 3)).reshape(-1, n, 3, 3) @ R[done]
                t_done = t[done] + steps[..., 3:]
                R_done[~posed], t_done[~posed] = np.nan, np.nan
                for j, Rj, tj in zip(np.nonzero(done)[0], R_done, t_done, strict=True):
                    # converged: this step no longer lowers the cost
                    out[live[j]] = (*self._intrinsics(new_theta[j]), Rj, tj)
            go = ok & ~done
            if not go.any():
                break
            steps, _ = self._pose_steps([b[go] for b in blocks], kp[go], d_free[go], d_pose[go])
            live, kp, cost = live[go], kp[go], cost[go]
            new_R = rotations(steps[..., :3].reshape(-1, 3)).reshape(len(live), n, 3, 3) @ R[go]
            new_t = t[go] + steps[..., 3:]
            theta = new_theta[go]
            blocks = list(self.normal_blocks(theta, new_R, new_t))
            new_cost = np.sum(np.where(kp, blocks[5], 0.0), axis=1)
            # not descending: leave it to OpenCV's damped solver
            down = np.isfinite(new_cost) & (new_cost <= cost * (1 + 1e-9) + 1e-12)
            if not down.any():
                break
            live, theta, R, t, cost = live[down], theta[down], new_R[down], new_t[down], new_cost[down]
            blocks = [b[down] for b in blocks]
        return out

    def solve(self, keep: Sequence[int]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(K, dist) of the views `keep` (indices), or None where Gauss–Newton does not converge."""
        drop = np.setdiff1d(np.arange(len(self.views)), np.asarray(keep, dtype=np.int64))
        return self.solve_all([drop])[0]


def _solve_batch_of(blob: bytes, groups: Sequence[NDArray[np.int64]]) -> list[
        tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None]:
    """`ReplicateSolver._solve_batch` of the pickled solver `blob` (the picklable task of a process pool)."""
    solver: ReplicateSolver = pickle.loads(blob)
    return solver._solve_batch(groups)
