"""Cross-validation of a calibration, mrcal-style, and the per-pixel projection uncertainty.

Two calibrations from disjoint halves of the views (alternate views in the given order, so both halves span
the set), then over a grid of image points q: unproject q through half 0's model to the point at the working
distance z (camera frame, mm), project it through half 1's model, and take |q₁ − q| (px): the projection
difference map. No implied transform between the two camera frames is fitted (mrcal fits one): the difference
and its prediction both include the principal point's shift, and neither depends on the distance (a point
moves along its ray); the working distance (the median board depth) fixes where the maps are drawn.

Prediction: each half's intrinsics covariance Σ_k (s²·(JᵀJ)⁻¹ over intrinsics and every view pose, the
residuals' own scale s², marginalised to the intrinsics) propagated to the projection of that point,
unc_k(q) = √trace(G_k Σ_k G_kᵀ) px (G_k = ∂q/∂intrinsics, OpenCV's projectPoints Jacobian), and the difference
is expected to be about unc₀ + unc₁. The verdict says the model does not fit when the median difference over
the image exceeds `MISFIT_RATIO` × the median prediction.

Frames and units: pixels OpenCV's (centre of the top-left pixel is (0, 0)); camera frame OpenCV's, mm; board
frame mm. Skew is not modelled here (OpenCV's projectPoints ignores K[0, 1]): a skewed model is refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.calibration import CalibrationOptions, CalibrationResult, ViewCorrespondence, calibrate
from vantage.core.camera_model import DIST_FREE
from vantage.errors import CalibrationError, InvalidInputError

F64 = NDArray[np.float64]
#: The model does not fit when the median difference exceeds this many times the median predicted unc₀ + unc₁
#: (the map is a draw of a few correlated parameters: a good set scatters about 1 and passes 2 a few % of the time).
MISFIT_RATIO = 3.0
#: Grid of the maps: points across the image width (the height gets as many per pixel).
GRID_COLUMNS = 32


def _free(result: CalibrationResult) -> list[int]:
    """Indices into projectPoints' intrinsic Jacobian columns (fx fy cx cy d0 …) of the free intrinsics."""
    fixed = result.options.fixed()
    cols = [0, 1] + ([] if {"cx", "cy"} <= fixed else [2, 3])
    free_dist = set(DIST_FREE[result.dist_model]) - ({2, 3} if result.options.zero_tangential else set())
    return cols + [4 + j for j in sorted(free_dist)]


def intrinsics_covariance(result: CalibrationResult) -> tuple[F64, list[int]]:
    """Covariance (p, p) of the free intrinsics (order of `_free`: fx fy cx cy then free distortion; px and
    dimensionless), marginalised over every view pose: s²·(JᵀJ)⁻¹ with s² = Σr²/(m − n). Raises
    CalibrationError when the Jacobian is singular. With `fix_aspect_ratio`, fx and fy are treated as free (a
    slight over-estimate of σ)."""
    if result.skew != 0.0:
        raise InvalidInputError("cross-validation does not model skew (OpenCV's projectPoints ignores K[0, 1]); "
                                f"the model's skew is {result.skew:.6g} px")
    free = _free(result)
    used = [c for c in result.correspondences if c.name not in set(result.excluded)]
    p, n_views = len(free), len(used)
    blocks, resid = [], []
    for i, (c, v) in enumerate(zip(used, result.views, strict=True)):
        proj, jac = cv2.projectPoints(c.object_points_mm, v.rvec, v.tvec_mm, result.K, result.dist)
        jac = np.asarray(jac, dtype=np.float64)
        J = np.zeros((jac.shape[0], p + 6 * n_views))
        J[:, :p] = jac[:, [6 + j for j in free]]
        J[:, p + 6 * i: p + 6 * i + 6] = jac[:, :6]
        blocks.append(J)
        resid.append((proj.reshape(-1, 2) - c.image_points_px).ravel())
    J = np.concatenate(blocks)
    r = np.concatenate(resid)
    dof = len(r) - J.shape[1]
    if dof <= 0:
        raise CalibrationError(f"{len(r)} residuals cannot determine {J.shape[1]} parameters")
    try:
        cov = np.linalg.inv(J.T @ J) * float(r @ r) / dof
    except np.linalg.LinAlgError as exc:
        raise CalibrationError("the views do not determine every intrinsic parameter (singular Jacobian)") from exc
    return cov[:p, :p], free


def grid(image_size: tuple[int, int], columns: int = GRID_COLUMNS) -> tuple[F64, tuple[int, int]]:
    """Grid points (rows·cols, 2) px covering the image, and (rows, cols)."""
    w, h = image_size
    rows = max(2, round(columns * h / w))
    us, vs = np.linspace(0, w - 1, columns), np.linspace(0, h - 1, rows)
    uu, vv = np.meshgrid(us, vs)
    return np.stack([uu.ravel(), vv.ravel()], axis=1), (rows, columns)


def unproject(q_px: F64, result: CalibrationResult, z_mm: float) -> F64:
    """Camera-frame points (n, 3) mm at depth `z_mm` whose projection through `result` is q (n, 2) px."""
    n = cv2.undistortPoints(q_px.reshape(-1, 1, 2), result.K, result.dist,
                            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    return np.column_stack([n * z_mm, np.full(len(n), z_mm)])


def uncertainty_px(p_cam: F64, result: CalibrationResult, cov: F64, free: list[int]) -> tuple[F64, F64]:
    """Projection (n, 2) px of camera-frame points (n, 3) mm through `result` and its 1σ uncertainty (n,) px,
    √trace of the 2×2 covariance G Σ Gᵀ from the intrinsics covariance `cov`."""
    q, jac = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), result.K, result.dist)
    G = np.asarray(jac, dtype=np.float64)[:, [6 + j for j in free]].reshape(len(p_cam), 2, len(free))
    var = np.einsum("nak,kl,nal->n", G, cov, G)
    return np.asarray(q, dtype=np.float64).reshape(-1, 2), np.sqrt(np.clip(var, 0.0, None))


@dataclass
class CrossValidation:
    """Two half calibrations, their projection difference and its prediction (px) over `grid_shape` points at
    the working distance `z_mm`, the full set's uncertainty map, and the verdict."""

    halves: tuple[list[str], list[str]]
    calibrations: tuple[CalibrationResult, CalibrationResult]
    z_mm: float
    grid_px: F64
    grid_shape: tuple[int, int]
    difference_px: F64
    predicted_px: F64
    uncertainty_px: F64
    fits: bool
    verdict: str
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (px, mm); maps as nested lists rows × cols."""
        rows, cols = self.grid_shape

        def m(a: F64) -> list[list[float]]:
            return a.reshape(rows, cols).round(5).tolist()

        def cal(c: CalibrationResult) -> dict[str, Any]:
            return {"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "dist": c.dist.tolist(), "rms_px": c.rms_px,
                    "views": [v.name for v in c.views]}

        return {
            "method": "two calibrations from disjoint halves (alternate views); difference |q1 − q| of a point "
                      "unprojected through half 0 at the working distance and projected through half 1, against "
                      "unc0 + unc1 (each half's intrinsics covariance, s²(JᵀJ)⁻¹ with the residuals' own scale); "
                      "no implied rotation fitted",
            "halves": [cal(c) for c in self.calibrations],
            "working_distance_mm": self.z_mm,
            "at_working_distance": {
                "difference_median_px": float(np.median(self.difference_px)),
                "difference_p95_px": float(np.percentile(self.difference_px, 95)),
                "predicted_median_px": float(np.median(self.predicted_px)),
                "predicted_p95_px": float(np.percentile(self.predicted_px, 95)),
                "ratio_median": float(np.median(self.difference_px) / np.median(self.predicted_px)),
            },
            "fits": self.fits, "verdict": self.verdict, "misfit_ratio": MISFIT_RATIO,
            "grid": {"shape": [rows, cols], "u_px": self.grid_px[:cols, 0].round(3).tolist(),
                     "v_px": self.grid_px[::cols, 1].round(3).tolist()},
            "difference_map_px": {"title": "projection difference between the halves at the working distance",
                                  "unit": "px", "values": m(self.difference_px)},
            "predicted_map_px": {"title": "predicted difference unc0 + unc1 at the working distance", "unit": "px",
                                 "values": m(self.predicted_px)},
            "uncertainty_map_px": {"title": "projection uncertainty (1σ) of the calibration of every view at the "
                                            "working distance", "unit": "px", "values": m(self.uncertainty_px)},
            "warnings": self.warnings,
        }


def _difference(q: F64, c0: CalibrationResult, c1: CalibrationResult, cov: tuple[tuple[F64, list[int]], ...],
                z_mm: float) -> tuple[F64, F64]:
    p = unproject(q, c0, z_mm)
    q0, u0 = uncertainty_px(p, c0, *cov[0])
    q1, u1 = uncertainty_px(p, c1, *cov[1])
    return np.linalg.norm(q1 - q0, axis=1), u0 + u1


def cross_validate(views: Sequence[ViewCorrespondence], image_size: tuple[int, int],
                   options: CalibrationOptions | None = None, *, columns: int = GRID_COLUMNS) -> CrossValidation:
    """Cross-validation of the calibration of `views` (module docstring). Needs ≥ 6 views (3 a half); raises
    InvalidInputError with fewer, CalibrationError when a half cannot be calibrated."""
    opts = options or CalibrationOptions()
    if opts.skew:
        raise InvalidInputError("cross-validation does not model skew; calibrate without --skew")
    vs = list(views)
    if len(vs) < 6:
        raise InvalidInputError(f"cross-validation needs at least 6 views (3 per half), got {len(vs)}")
    halves = (vs[0::2], vs[1::2])
    cals = tuple(calibrate(h, image_size, opts) for h in halves)
    full = calibrate(vs, image_size, opts)
    covs = tuple(intrinsics_covariance(c) for c in cals)
    z = float(np.median([v.tvec_mm[2] for v in full.views]))
    q, shape = grid(image_size, columns)
    diff, pred = _difference(q, cals[0], cals[1], covs, z)
    cov_full = intrinsics_covariance(full)
    _, unc = uncertainty_px(unproject(q, full, z), full, *cov_full)
    ratio = float(np.median(diff) / np.median(pred))
    fits = ratio <= MISFIT_RATIO
    verdict = (f"the halves agree: median difference {np.median(diff):.3f} px against {np.median(pred):.3f} px "
               f"predicted (× {ratio:.2f})" if fits else
               f"the model does not fit: the halves' projections differ by {np.median(diff):.3f} px (median), "
               f"{ratio:.1f} × the {np.median(pred):.3f} px their uncertainties predict; try a richer distortion "
               "model or check the data")
    return CrossValidation(([v.name for v in halves[0]], [v.name for v in halves[1]]), (cals[0], cals[1]), z, q,
                           shape, diff, pred, unc, fits, verdict)
