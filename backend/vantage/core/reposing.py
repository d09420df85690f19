"""Views re-posed under a camera model close to the one their poses were solved with (a jackknife replicate's):
`solve_pose` from scratch, `refine_pose` by Gauss–Newton from the old pose, and `Reposer`, every view of a
location under many models at once (what σ(ΔY)'s jackknife needs, `vantage.core.resampling`).

Frames and units: image points px (OpenCV pixel centres), object points board frame mm, poses cam_from_board
(rvec rad, tvec mm; R 3×3), camera-frame points mm.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.calibration_types import ViewCorrespondence
from vantage.core.projection import add_skew, add_skew_rows, remove_skew, unskewed
from vantage.errors import InvalidInputError

#: Gauss–Newton iterations of a replicate at most, and the cost reduction its step predicts (relative to the
#: cost) under which it has converged: 2–4 iterations from the full solution.
GN_MAX_ITERATIONS = 10
GN_COST_TOLERANCE = 1e-11


def solve_pose(view: ViewCorrespondence, K: NDArray[np.float64], dist: NDArray[np.float64],
               rvec0: NDArray[np.float64] | None = None,
               tvec0: NDArray[np.float64] | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """cam_from_board (rvec rad, tvec mm) of one view for a given camera model: `solvePnP`, then
    Levenberg–Marquardt refinement (`solvePnPRefineLM`). `rvec0`/`tvec0` start it (else IPPE/homography).

    OpenCV's solvers ignore K[0, 1]: for a skewed K they run on the image points moved by K₀·K⁻¹ (`remove_skew`,
    exact in the pixel plane) under the unskewed K₀, and Gauss–Newton on the skewed model's own reprojection
    (`vantage.core.projection`) then moves that pose to its minimum (the moved points weigh u − γ/fy·v, not u)."""
    obj = view.object_points_mm.astype(np.float64)
    img = view.image_points_px.astype(np.float64)
    skewed = bool(K[0, 1])
    Kcv, img_cv = (unskewed(K), remove_skew(img, K)) if skewed else (K, img)
    if rvec0 is not None and tvec0 is not None:
        ok, r, t = cv2.solvePnP(obj, img_cv, Kcv, dist, np.asarray(rvec0, dtype=np.float64).reshape(3, 1).copy(),
                                np.asarray(tvec0, dtype=np.float64).reshape(3, 1).copy(), useExtrinsicGuess=True,
                                flags=cv2.SOLVEPNP_ITERATIVE)
    else:
        ok, r, t = cv2.solvePnP(obj, img_cv, Kcv, dist, flags=cv2.SOLVEPNP_IPPE if np.allclose(obj[:, 2], 0)
                                else cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise InvalidInputError(f"view {view.name!r}: solvePnP found no pose")
    r, t = cv2.solvePnPRefineLM(obj, img_cv, Kcv, dist, r, t)
    r, t = np.asarray(r, dtype=np.float64).reshape(3), np.asarray(t, dtype=np.float64).reshape(3)
    if skewed:
        refined = _gauss_newton(obj, img, K, dist, r, t)
        if refined is not None:
            return refined
    return r, t


def project_pose(obj: NDArray[np.float64], r: NDArray[np.float64], t: NDArray[np.float64], K: NDArray[np.float64],
                 dist: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels (M, 2) px of board points `obj` (M, 3) mm under cam_from_board (rvec `r` rad, tvec `t` mm) and the
    model K (3 × 3, px; K[0, 1] = γ honoured, `vantage.core.projection`), dist (OpenCV order), with the
    Jacobian (2M, 6) in (rvec, tvec): `cv2.projectPoints`' own for γ = 0, else its unskewed one times K·K₀⁻¹."""
    if not K[0, 1]:
        proj, jac = cv2.projectPoints(obj, r, t, K, dist)
        return np.asarray(proj, dtype=np.float64).reshape(-1, 2), np.asarray(jac, dtype=np.float64)[:, :6]
    proj, jac = cv2.projectPoints(obj, r, t, unskewed(K), dist)
    J = add_skew_rows(np.asarray(jac, dtype=np.float64)[:, :6].reshape(-1, 2, 6), K)
    return add_skew(np.asarray(proj, dtype=np.float64).reshape(-1, 2), K), J.reshape(-1, 6)


def _gauss_newton(obj: NDArray[np.float64], img: NDArray[np.float64], K: NDArray[np.float64],
                  dist: NDArray[np.float64], r: NDArray[np.float64],
                  t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Gauss–Newton on the reprojection (px) of `obj` (M, 3) mm against `img` (M, 2) px from cam_from_board
    (`r` rad, `t` mm) under K, dist (`project_pose`): the converged pose, or None (no descent, singular, or
    not converged in GN_MAX_ITERATIONS)."""
    r, t = r.copy(), t.copy()
    proj, J = project_pose(obj, r, t, K, dist)
    res = (img - proj).ravel()
    cost = float(res @ res)
    for _ in range(GN_MAX_ITERATIONS):
        g = J.T @ res
        try:
            step = np.linalg.solve(J.T @ J, g)
        except np.linalg.LinAlgError:
            return None
        if float(step @ g) <= GN_COST_TOLERANCE * cost:
            return r + step[:3], t + step[3:]
        r_new, t_new = r + step[:3], t + step[3:]
        proj, J = project_pose(obj, r_new, t_new, K, dist)
        res = (img - proj).ravel()
        new_cost = float(res @ res)
        if not np.isfinite(new_cost) or new_cost > cost * (1 + 1e-9) + 1e-12:
            return None
        r, t, cost = r_new, t_new, new_cost
    return None


def refine_pose(view: ViewCorrespondence, K: NDArray[np.float64], dist: NDArray[np.float64],
                rvec0: NDArray[np.float64], tvec0: NDArray[np.float64],
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """cam_from_board (rvec rad, tvec mm) of one view under a camera model close to the one its pose `rvec0`,
    `tvec0` was solved with (a jackknife replicate's): Gauss–Newton on the reprojection from that pose, 2–3
    steps; `solve_pose` where it does not converge. Same minimum as `solve_pose` (tests). K[0, 1] honoured."""
    obj = view.object_points_mm.astype(np.float64)
    img = view.image_points_px.astype(np.float64)
    r = np.asarray(rvec0, dtype=np.float64).reshape(3)
    t = np.asarray(tvec0, dtype=np.float64).reshape(3)
    refined = _gauss_newton(obj, img, K, dist, r, t)
    return refined if refined is not None else solve_pose(view, K, dist, rvec0, tvec0)


def rotations(rvecs: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, 3, 3) rotations of Rodrigues vectors (n, 3) rad (Rodrigues' formula, vectorised)."""
    theta = np.linalg.norm(rvecs, axis=1)
    small = theta < 1e-12
    k = rvecs / np.where(small, 1.0, theta)[:, None]
    Kx = np.zeros((len(rvecs), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], (1.0 - np.cos(theta))[:, None, None]
    R: NDArray[np.float64] = np.eye(3) + s * Kx + c * (Kx @ Kx)
    R[small] = np.eye(3)
    return R


def project_with_jacobian(p: NDArray[np.float64], K: NDArray[np.float64], dist: NDArray[np.float64],
                          out: NDArray[np.float64] | None = None, intrinsics_out: NDArray[np.float64] | None = None,
                          ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """OpenCV's projection (`cv2.projectPoints`' model: fx, fy, cx, cy of K; k1 k2 p1 p2 [k3 [k4 k5 k6]]) with
    K[0, 1] = γ honoured (u += γ·y'', `vantage.core.projection`'s model) of camera-frame points p (g, M, 3) mm
    under g models K (g, 3, 3) px, dist (g, m), m ∈ {4, 5, 8}, with its Jacobian in the point: ((g, M, 2) px,
    ∂(u, v)/∂p (g, M, 2, 3) px/mm), all models at once. Unskewed models: the same arithmetic as before γ was.
    `out`: where to write that Jacobian (an array of its shape, or a view of one); `intrinsics_out`: where to write
    `intrinsics_jacobian` too (unskewed models), from the normalised point and radial factor computed here once —
    the same expressions, so the same bits as calling it."""
    k = np.zeros((len(K), 8))
    k[:, :dist.shape[1]] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = (k[:, j:j + 1] for j in range(8))
    fx, fy, cx, cy = K[:, 0, 0:1], K[:, 1, 1:2], K[:, 0, 2:3], K[:, 1, 2:3]
    z = p[..., 2]
    x, y = p[..., 0] / z, p[..., 1] / z
    r2 = x * x + y * y
    a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    radial = a / b
    if intrinsics_out is not None:
        _intrinsics_columns(intrinsics_out, k, dist.shape[1], fx, fy, x, y, r2, b, radial)
    d_radial = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) * b - a * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (b * b)
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    dxd_dx = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
    cross = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y  # ∂xd/∂y = ∂yd/∂x
    dyd_dy = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
    uv = np.stack([fx * xd + cx, fy * yd + cy], axis=-1)
    jac = np.empty((*p.shape[:-1], 2, 3)) if out is None else out
    jac[..., 0, 0], jac[..., 0, 1] = fx * dxd_dx / z, fx * cross / z
    jac[..., 0, 2] = -fx * (dxd_dx * x + cross * y) / z
    jac[..., 1, 0], jac[..., 1, 1] = fy * cross / z, fy * dyd_dy / z
    jac[..., 1, 2] = -fy * (cross * x + dyd_dy * y) / z
    if np.any(K[:, 0, 1]):
        jac[..., 0, :] += (K[:, 0, 1:2] / fy)[..., None] * jac[..., 1, :]  # ∂u/∂p += γ·∂y''/∂p
        uv[..., 0] += K[:, 0, 1:2] * yd
    return uv, jac


def intrinsics_jacobian(p: NDArray[np.float64], K: NDArray[np.float64], dist: NDArray[np.float64],
                        out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """∂(u, v)/∂(fx, fy, cx, cy, dist…) (g, M, 2, 4 + m) px per unit of each parameter, of the projection of
    `project_with_jacobian` (OpenCV's model, no skew; dist (g, m) in OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6]],
    m ∈ {4, 5, 8}) of camera-frame points p (g, M, 3) mm under g models K (g, 3, 3) px: the columns of
    `cv2.projectPoints`' Jacobian after rvec and tvec (tests: equal to rounding); written into `out` when given
    (an array of that shape, or a view of one)."""
    m = dist.shape[1]
    k = np.zeros((len(K), 8))
    k[:, :m] = dist
    k1, k2, _, _, k3, k4, k5, k6 = (k[:, j:j + 1] for j in range(8))
    fx, fy = K[:, 0, 0:1], K[:, 1, 1:2]
    z = p[..., 2]
    x, y = p[..., 0] / z, p[..., 1] / z
    r2 = x * x + y * y
    a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    radial = a / b
    jac = np.empty((*p.shape[:-1], 2, 4 + m)) if out is None else out
    _intrinsics_columns(jac, k, m, fx, fy, x, y, r2, b, radial)
    return jac


def _intrinsics_columns(jac: NDArray[np.float64], k: NDArray[np.float64], m: int, fx: NDArray[np.float64],
                        fy: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64],
                        r2: NDArray[np.float64], b: NDArray[np.float64], radial: NDArray[np.float64]) -> None:
    """`intrinsics_jacobian`'s columns written into `jac` (g, M, 2, 4 + m) from the models' coefficients k (g, 8)
    (OpenCV order, zero past m), fx, fy (g, 1) px and the normalised points x, y (g, M) with r2 = x² + y², the
    radial denominator b and factor radial = a / b (g, M)."""
    p1, p2 = k[:, 2:3], k[:, 3:4]
    r4 = r2 * r2
    r6 = r4 * r2
    xy2 = 2 * x * y
    xd = x * radial + p1 * xy2 + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + p2 * xy2
    jac[..., 0, 1], jac[..., 0, 3], jac[..., 1, 0], jac[..., 1, 2] = 0.0, 0.0, 0.0, 0.0
    jac[..., 0, 0], jac[..., 1, 1], jac[..., 0, 2], jac[..., 1, 3] = xd, yd, 1.0, 1.0
    # ∂radial/∂k for k1 k2 k3 (numerator) and k4 k5 k6 (denominator); p1, p2 enter xd, yd directly
    powers = {0: r2, 1: r4, 4: r6, 5: r2, 6: r4, 7: r6}
    fxx, fyy = fx * x, fy * y
    inv_b, minus_radial_b = 1.0 / b, -radial / b  # ∂radial/∂k: r^2j / b (k1 k2 k3), −a·r^2j / b² (k4 k5 k6)
    for j in range(m):
        if j == 2:
            jac[..., 0, 6], jac[..., 1, 6] = fx * xy2, fy * (r2 + 2 * y * y)
        elif j == 3:
            jac[..., 0, 7], jac[..., 1, 7] = fx * (r2 + 2 * x * x), fy * xy2
        else:
            d_radial = powers[j] * (inv_b if j < 5 else minus_radial_b)
            jac[..., 0, 4 + j], jac[..., 1, 4 + j] = fxx * d_radial, fyy * d_radial


class Reposer:
    """Every view of a location re-posed under another camera model, all views at once (`repose`).

    Gauss–Newton on each view's reprojection from its full-model pose (cam_from_board: R, t mm), the views'
    6 × 6 normal equations built together from one `cv2.projectPoints` of every corner (its ∂(u, v)/∂p of the
    camera-frame corner p; a pose update is R ← Rod(δω)·R, t ← t + δt, so ∂p/∂δω = −[R·P]× and ∂p/∂δt = I).
    The convergence test and the descent check are `refine_pose`'s, per view; a view that does not converge
    goes to `refine_pose` itself. Same minimum as `refine_pose` (tests: σ(ΔY) equal to 3 significant
    digits and more), at one projection per Gauss–Newton step of the location instead of one per view.
    Image points px, object points board frame mm."""

    def __init__(self, views: Sequence[ViewCorrespondence], rvecs: NDArray[np.float64],
                 tvecs: NDArray[np.float64]) -> None:
        self.views = list(views)
        self.obj = np.concatenate([v.object_points_mm for v in self.views]).astype(np.float64).reshape(-1, 3)
        self.img = np.concatenate([v.image_points_px for v in self.views]).astype(np.float64).reshape(-1, 2)
        counts = np.array([len(v.object_points_mm) for v in self.views])
        self.starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        self.owner = np.repeat(np.arange(len(self.views)), counts)
        self.equal = bool(np.all(counts == counts[0]))
        self.rvecs = np.asarray(rvecs, dtype=np.float64).reshape(-1, 3)
        self.tvecs = np.asarray(tvecs, dtype=np.float64).reshape(-1, 3)
        self.R0 = rotations(self.rvecs)

    def _project(self, R: NDArray[np.float64], t: NDArray[np.float64], K: NDArray[np.float64],
                 dist: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Under g models K (g, 3, 3), dist (g, m) with poses R (g, n, 3, 3), t (g, n, 3) mm: (R·P (g, M, 3),
        residuals (g, M, 2) px, ∂(u, v)/∂p (g, M, 2, 3), cost per view (g, n) px²)."""
        if self.equal:  # (g, n, N, 3) = P (n, N, 3) @ Rᵀ: a batched product, not a gather of M rotations
            q = (self.obj.reshape(len(self.views), -1, 3)[None] @ np.swapaxes(R, 2, 3)).reshape(len(K), -1, 3)
        else:
            q = np.einsum("gmij,mj->gmi", R[:, self.owner], self.obj)
        p = q + t[:, self.owner]
        if dist.shape[1] in (4, 5, 8):
            proj, duv = project_with_jacobian(p, K, dist)
        else:  # a thin-prism or tilted model: OpenCV's projection, one model at a time (its γ put back)
            proj, duv = np.empty((len(K), len(self.obj), 2)), np.empty((len(K), len(self.obj), 2, 3))
            for k in range(len(K)):
                uv, jac = cv2.projectPoints(p[k].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), unskewed(K[k]), dist[k])
                proj[k], duv[k] = uv.reshape(-1, 2), np.asarray(jac, dtype=np.float64)[:, 3:6].reshape(-1, 2, 3)
                if K[k, 0, 1]:
                    proj[k], duv[k] = add_skew(proj[k], K[k]), add_skew_rows(duv[k], K[k])
        res = self.img - proj
        return q, res, duv, np.add.reduceat(np.sum(res * res, axis=2), self.starts, axis=1)

    def _normal(self, J: NDArray[np.float64], res: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Each view's normal equations (JᵀJ (g, n, 6, 6), Jᵀr (g, n, 6)) from the corners' Jacobian rows
        J (g, M, 2, 6) and residuals (g, M, 2): one batched product when every view has as many corners."""
        g_models, n = J.shape[0], len(self.views)
        if self.equal:
            Jn = J.reshape(g_models, n, -1, 6)
            JnT = np.swapaxes(Jn, 2, 3)
            return JnT @ Jn, (JnT @ res.reshape(g_models, n, -1, 1))[..., 0]
        H, grad = np.empty((g_models, n, 6, 6)), np.empty((g_models, n, 6))
        for i, (a, b) in enumerate(zip(self.starts, [*self.starts[1:], len(self.obj)], strict=True)):
            Jv = J[:, a:b].reshape(g_models, -1, 6)
            JT = np.swapaxes(Jv, 1, 2)
            H[:, i], grad[:, i] = JT @ Jv, (JT @ res[:, a:b].reshape(g_models, -1, 1))[..., 0]
        return H, grad

    def _start(self, K: NDArray[np.float64], dist: NDArray[np.float64], K0: NDArray[np.float64],
               dist0: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The start of every view under each model (R (g, n, 3, 3), t (g, n, 3) mm): the full-model pose
        moved by its first-order change with the intrinsics, δ = (J_pᵀJ_p)⁻¹J_pᵀ(r − J_θ·(θ_k − θ)), the
        Jacobians J_p (pose) and J_θ (fx, fy, cx, cy, distortion) and residuals r those of the full model
        `K0`, `dist0` — so Gauss–Newton starts about σ²-close to the replicate's minimum."""
        q, res, duv, _ = self._project(self.R0[None], self.tvecs[None], K0[None], dist0[None])
        p = (q + self.tvecs[self.owner])[0].reshape(-1, 1, 3)
        uv0, jac = cv2.projectPoints(p, np.zeros(3), np.zeros(3), unskewed(K0), dist0)
        Jt = np.asarray(jac, dtype=np.float64)[:, 6:10 + dist0.size].reshape(-1, 2, 4 + dist0.size)
        theta0 = np.concatenate([[K0[0, 0], K0[1, 1], K0[0, 2], K0[1, 2]], dist0])
        d_theta = np.column_stack([K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], dist]) - theta0  # (g, q)
        if K0[0, 1] or np.any(K[:, 0, 1]):  # γ: ∂u/∂dist += γ·∂y''/∂dist, ∂u/∂γ = y''
            add_skew_rows(Jt[..., 4:], K0)
            yd = (uv0.reshape(-1, 2)[:, 1] - K0[1, 2]) / K0[1, 1]
            Jt = np.concatenate([Jt, np.stack([yd, np.zeros_like(yd)], axis=1)[..., None]], axis=2)
            d_theta = np.column_stack([d_theta, K[:, 0, 1] - K0[0, 1]])
        moved = res - np.einsum("maj,gj->gma", Jt, d_theta)  # (g, M, 2) px: residuals to first order
        H, grad = self._normal(np.broadcast_to(np.concatenate([np.cross(q[:, :, None, :], duv), duv], axis=3),
                                               (len(K), len(self.obj), 2, 6)), moved)
        step = np.linalg.solve(H, grad[..., None])[..., 0]  # (g, n, 6)
        R = rotations(np.asarray(step[..., :3], dtype=np.float64).reshape(-1, 3)).reshape(len(K), -1, 3, 3) @ self.R0
        return R, self.tvecs + step[..., 3:]

    def repose(self, K: NDArray[np.float64], dist: NDArray[np.float64], K0: NDArray[np.float64],
               dist0: NDArray[np.float64],
               start: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None) -> NDArray[np.float64]:
        """(g, n, 3, 3) the views' rotations (cam_from_board) under each of g models `K` (g, 3, 3) px and
        `dist` (g, m), close to the full model `K0`, `dist0` their poses were solved with. Gauss–Newton starts
        at `start` (R (g, n, 3, 3), t (g, n, 3) mm: the poses a jackknife's solve left, nearer the minimum;
        not modified) when given, else at the first-order start `_start`."""
        g_models, n = len(K), len(self.views)
        R, t = (start[0].copy(), start[1].copy()) if start is not None else self._start(K, dist, K0, dist0)
        q, res, duv, cost = self._project(R, t, K, dist)
        active = np.ones((g_models, n), dtype=bool)
        failed = np.zeros((g_models, n), dtype=bool)
        for _ in range(GN_MAX_ITERATIONS):
            H, grad = self._normal(np.concatenate([np.cross(q[:, :, None, :], duv), duv], axis=3), res)
            try:
                step = np.linalg.solve(H, grad[..., None])[..., 0]
            except np.linalg.LinAlgError:
                failed |= active
                break
            converged = active & (np.sum(step * grad, axis=2) <= GN_COST_TOLERANCE * cost)
            R[active] = rotations(np.asarray(step[active][:, :3], dtype=np.float64)) @ R[active]
            t[active] += step[active][:, 3:]
            active &= ~converged
            if not active.any():
                break
            q, res, duv, new_cost = self._project(R, t, K, dist)
            worse = active & (~np.isfinite(new_cost) | (new_cost > cost * (1 + 1e-9) + 1e-12))
            failed |= worse
            active &= ~worse
            cost = np.where(active, new_cost, cost)
            if not active.any():
                break
        failed |= active  # not converged in GN_MAX_ITERATIONS
        for k, i in zip(*np.nonzero(failed), strict=True):
            R[k, i] = rotations(refine_pose(self.views[i], K[k], dist[k], self.rvecs[i], self.tvecs[i])[0][None])[0]
        return R
