"""Zhang's 7-parameter intrinsics (α, β, γ, u0, v0 with K[0, 1] = γ) plus distortion: a refinement of OpenCV's.

OpenCV's `calibrateCamera` cannot estimate skew. `refine_with_skew` starts from its solution (γ = 0) and
minimises the same cost — the sum over every corner of |detected − projected|², px² — over the intrinsics
with γ free and every view's pose cam_from_board, with scipy's `least_squares` (trust-region reflective,
sparse Jacobian: a corner's residual depends on the intrinsics and its own view's six pose parameters).

Frames and units as `vantage.core.calibration`: image points px, object points board frame mm, poses
cam_from_board (rvec rad, tvec mm). The projection is `vantage.core.projection`'s model, computed as OpenCV's
`projectPoints` with K = I (distorted normalised points and their analytic Jacobian) followed by K with γ.
σ of every parameter is from the Gauss–Newton covariance s²·(JᵀJ)⁻¹ at the solution, s² = Σr²/(m − n) (the
residuals' own scale), as OpenCV's `stdDeviationsIntrinsics` is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.calibration_types import CalibrationResult, ViewCorrespondence, ViewResult
from vantage.core.calibration_types import view_tilt as _tilt
from vantage.core.camera_model import DIST_FREE, DIST_LENGTH
from vantage.core.projection import DIST_OFFSET, INTRINSIC_NAMES, intrinsic_vector
from vantage.errors import CalibrationError

if TYPE_CHECKING:  # scipy.optimize and scipy.sparse are imported where used: ≈ 50 MB for every importer
    from scipy.optimize import OptimizeResult
    from scipy.sparse import csr_matrix

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class _Layout:
    """Which intrinsic entries (indices into INTRINSIC_NAMES) are free; fx follows fy·ratio when tied."""

    free: tuple[int, ...]
    aspect_ratio: float | None  # fx / fy held fixed, or None


def _layout(result: CalibrationResult) -> _Layout:
    opts = result.options
    free_dist = set(DIST_FREE[opts.dist_model])
    if opts.zero_tangential:
        free_dist -= {2, 3}
    free = [1, 4]  # fy and γ
    if not opts.fix_aspect_ratio:
        free.insert(0, 0)
    if not opts.fix_principal_point:
        free += [2, 3]
    free += sorted(DIST_OFFSET + j for j in free_dist)
    return _Layout(tuple(sorted(free)), result.fx / result.fy if opts.fix_aspect_ratio else None)


def _split(x: F64, base: F64, layout: _Layout, n_views: int) -> tuple[F64, F64, F64]:
    intr = base.copy()
    nf = len(layout.free)
    intr[list(layout.free)] = x[:nf]
    if layout.aspect_ratio is not None:
        intr[0] = layout.aspect_ratio * intr[1]
    poses = x[nf:].reshape(n_views, 6)
    return intr, poses[:, :3], poses[:, 3:]


class _Cost:
    """The reprojection cost of the views `used` over x = (free intrinsics, per view rvec rad and tvec mm): residuals
    projected − detected (2 per corner, px) and their sparse Jacobian, as a `least_squares` problem."""

    def __init__(self, used: list[ViewCorrespondence], base: F64, layout: _Layout, n_dist: int) -> None:
        self.used, self.base, self.layout, self.n_dist = used, base, layout, n_dist
        self.img = np.concatenate([c.image_points_px for c in used])
        counts = np.array([len(c.object_points_mm) for c in used])
        self.starts = np.concatenate([[0], np.cumsum(counts)])
        self.m = 2 * int(counts.sum())

    def normalised(self, x: F64) -> tuple[F64, list[tuple[F64, F64]]]:
        """Intrinsics and, per view, the distorted normalised points (n, 2) and their Jacobian (2n, 6 + n_dist)
        in rvec, tvec, dist (OpenCV's projectPoints with K = I)."""
        intr, rv, tv = _split(x, self.base, self.layout, len(self.used))
        out: list[tuple[F64, F64]] = []
        for i, c in enumerate(self.used):
            pts, jac = cv2.projectPoints(c.object_points_mm, rv[i], tv[i], np.eye(3),
                                         intr[DIST_OFFSET:DIST_OFFSET + self.n_dist])
            d = np.asarray(jac, dtype=np.float64)
            out.append((np.asarray(pts, dtype=np.float64).reshape(-1, 2),
                        np.hstack([d[:, :6], d[:, 10:10 + self.n_dist]])))
        return intr, out

    def residuals(self, x: F64) -> F64:
        intr, per_view = self.normalised(x)
        xd = np.concatenate([p for p, _ in per_view])
        fx, fy, cx, cy, g = intr[:5]
        uv = np.stack([fx * xd[:, 0] + g * xd[:, 1] + cx, fy * xd[:, 1] + cy], axis=1)
        return np.asarray(uv - self.img, dtype=np.float64).ravel()

    def jacobian(self, x: F64) -> csr_matrix:
        from scipy.sparse import csr_matrix

        intr, per_view = self.normalised(x)
        fx, fy, _, _, g = intr[:5]
        M = np.array([[fx, g], [0.0, fy]])
        free = list(self.layout.free)
        nf = len(free)
        J = np.zeros((self.m, x.size))
        for i, (xd, d) in enumerate(per_view):
            rows = slice(2 * self.starts[i], 2 * self.starts[i + 1])
            n = len(xd)
            d3 = d.reshape(n, 2, -1)
            md = np.einsum("ab,nbk->nak", M, d3)  # d(u, v)/d(rvec, tvec, dist)
            J[rows, nf + 6 * i: nf + 6 * i + 6] = md[:, :, :6].reshape(2 * n, 6)
            blocks = np.zeros((n, 2, len(INTRINSIC_NAMES)))
            blocks[:, 0, 0] = xd[:, 0]
            blocks[:, 1, 1] = xd[:, 1]
            blocks[:, 0, 2] = 1.0
            blocks[:, 1, 3] = 1.0
            blocks[:, 0, 4] = xd[:, 1]
            blocks[:, :, DIST_OFFSET:DIST_OFFSET + self.n_dist] = md[:, :, 6:]
            if self.layout.aspect_ratio is not None:  # fx = ratio·fy
                blocks[:, :, 1] += self.layout.aspect_ratio * blocks[:, :, 0]
            J[rows, :nf] = blocks[:, :, free].reshape(2 * n, nf)
        return csr_matrix(J)


def refine_with_skew(result: CalibrationResult) -> CalibrationResult:
    """`result` (an OpenCV solve of planar views) re-solved with the skew γ (px) free; same views and options.

    Returns a new CalibrationResult: intrinsics px, `skew` γ px (K[0, 1]), distortion, poses cam_from_board,
    per-view and overall RMS px, and `std` including "skew". Raises CalibrationError when the refinement
    fails to converge or the Jacobian is rank-deficient (a parameter the views cannot determine).
    """

    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    used = [c for c in result.correspondences if c.name not in set(result.excluded)]
    n_views = len(used)
    counts = np.array([len(c.object_points_mm) for c in used])
    view_of = np.repeat(np.arange(n_views), counts)
    layout = _layout(result)
    base = intrinsic_vector(result.fx, result.fy, result.cx, result.cy, 0.0, result.dist)
    x0 = np.concatenate([base[list(layout.free)],
                         np.concatenate([np.concatenate([v.rvec, v.tvec_mm]) for v in result.views])])
    nf = len(layout.free)
    n_dist = DIST_LENGTH[result.dist_model]
    cost = _Cost(used, base, layout, n_dist)
    # lsmr's default tolerances stall on this ill-conditioned problem (γ is weakly observable): solve each
    # trust-region step to rounding.
    sol = least_squares(cost.residuals, x0, jac=cost.jacobian, method="trf", x_scale="jac",
                        ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=200,
                        tr_options={"atol": 1e-14, "btol": 1e-14, "maxiter": 5000})
    if not sol.success and sol.status <= 0:
        raise CalibrationError(f"skew refinement of {n_views} views did not converge: {sol.message}")
    sigma = _sigma(sol, cost.m)
    intr, rv, tv = _split(sol.x, base, layout, n_views)

    std: dict[str, float | None] = {}
    for idx, name in enumerate(INTRINSIC_NAMES[:DIST_OFFSET + n_dist]):
        std[name] = float(sigma[layout.free.index(idx)]) if idx in layout.free else None
    if layout.aspect_ratio is not None and std["fy"] is not None:
        std["fx"] = std["fy"] * layout.aspect_ratio
    resid = sol.fun.reshape(-1, 2)
    views = []
    for i, c in enumerate(used):
        e = -resid[view_of == i]  # detected − reprojected
        s = sigma[nf + 6 * i: nf + 6 * i + 6]
        views.append(ViewResult(name=c.name, rvec=rv[i].copy(), tvec_mm=tv[i].copy(), std_rvec=s[:3].copy(),
                                std_tvec_mm=s[3:].copy(), rms_px=float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
                                residuals_px=e, image_points_px=c.image_points_px,
                                tilt_rad=_tilt(rv[i], tv[i], c.object_points_mm)))
    return CalibrationResult(
        fx=float(intr[0]), fy=float(intr[1]), cx=float(intr[2]), cy=float(intr[3]), skew=float(intr[4]),
        dist=intr[DIST_OFFSET:DIST_OFFSET + n_dist].copy(), dist_model=result.dist_model,
        image_size=result.image_size, rms_px=float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))), std=std,
        views=views, options=result.options, correspondences=result.correspondences, excluded=result.excluded,
        board=result.board, seconds=result.seconds + time.perf_counter() - t0)


def _sigma(sol: OptimizeResult, m: int) -> F64:
    """σ of every parameter of the solution `sol` over `m` residuals (px): the Gauss–Newton covariance
    s²·(JᵀJ)⁻¹, s² = Σr²/(m − n). Raises CalibrationError without degrees of freedom or for a singular Jacobian."""
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    JTJ = J.T @ J
    dof = m - sol.x.size
    if dof <= 0:
        raise CalibrationError(f"skew refinement: {m} residuals cannot determine {sol.x.size} parameters")
    sv = np.linalg.svd(J, compute_uv=False)
    if sv[-1] <= sv[0] * 1e-12:
        raise CalibrationError(f"skew refinement: the views do not determine every parameter (Jacobian singular "
                               f"values {sv[0]:.3g} … {sv[-1]:.3g})")
    r = sol.fun
    s2 = float(r @ r) / dof
    return np.asarray(np.sqrt(np.diag(np.linalg.inv(JTJ)) * s2), dtype=np.float64)
