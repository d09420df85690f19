"""Per-pixel projection uncertainty of a joint adjustment (`vantage.core.joint_adjustment`), mrcal-style.

For a grid of image points q of one location's camera: unproject q through the adjusted intrinsics to the point
at the working distance z (camera frame, mm), carry it into the frame the camera is fixed to (with a hand-eye
chain: the robot base eye-to-hand, the flange eye-in-hand, through the camera's adjusted transform; without a
chain: the camera frame itself), and ask how far its projection moves when the intrinsics and that transform
move within their joint covariance: σ(q) = √trace(G Σ Gᵀ) px, G = ∂q/∂(free intrinsics, camera transform) by
central differences, Σ the matching block of the adjustment's s²·(JᵀJ)⁻¹ (marginal over every other parameter,
the residuals' own scale). √trace is the convention of `vantage.core.crossval`'s map, so both read alike.

Carrying the point in the camera's mount frame is mrcal's point: the intrinsics and the camera's pose are
correlated (a principal-point shift is largely a rotation of the camera), and the error that matters for a
point known in the robot's frame is their joint one, smaller than the intrinsics' alone.

Frames and units: image px (OpenCV pixel centres), camera frame OpenCV's, mm; rotations of the transform's
perturbation rad (in its target frame, as `joint_adjustment` parametrises it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vantage.core.crossval import GRID_COLUMNS, grid
from vantage.core.handeye import FRAMES
from vantage.core.joint_adjustment import JointResult
from vantage.core.projection import DIST_OFFSET, project_cam
from vantage.errors import InvalidInputError

F64 = NDArray[np.float64]
#: Central-difference steps: intrinsics relative to max(|value|, 1) (px or dimensionless), rotation rad,
#: translation mm.
STEP_RELATIVE, STEP_RAD, STEP_MM = 1e-6, 1e-7, 1e-5


@dataclass
class UncertaintyMap:
    """σ (rows·cols,) px of the projection of the grid points `grid_px` (rows·cols, 2) px at `distance_mm`, the
    frame the point is held in (`fixed_in`), and what the covariance covered (`parameters`)."""

    label: str
    distance_mm: float
    grid_px: F64
    grid_shape: tuple[int, int]
    sigma_px: F64
    fixed_in: str
    parameters: list[str]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: the map rows × cols px, its grid (u, v px), median / p95 / max px, the distance mm."""
        rows, cols = self.grid_shape
        return {
            "title": f"projection uncertainty (1σ) at the working distance {self.distance_mm:.0f} mm, {self.label}",
            "unit": "px", "working_distance_mm": self.distance_mm, "fixed_in": self.fixed_in,
            "method": "σ(q) = √trace(G Σ Gᵀ): a point at the working distance, held in the camera's mount frame, "
                      "projected through the joint adjustment's intrinsics and camera transform, Σ their block of "
                      "s²(JᵀJ)⁻¹ with the residuals' own scale",
            "parameters": self.parameters,
            "grid": {"shape": [rows, cols], "u_px": self.grid_px[:cols, 0].round(2).tolist(),
                     "v_px": self.grid_px[::cols, 1].round(2).tolist()},
            "values": self.sigma_px.reshape(rows, cols).round(5).tolist(),
            "median_px": float(np.median(self.sigma_px)), "p95_px": float(np.percentile(self.sigma_px, 95)),
            "max_px": float(np.max(self.sigma_px)),
        }


def unproject_cam(q_px: F64, intrinsics: F64, z_mm: float) -> F64:
    """Camera-frame points (n, 3) mm at depth `z_mm` whose projection through `intrinsics` (13,)
    (`vantage.core.projection`, skew included) is q (n, 2) px."""
    fx, fy, cx, cy, skew = intrinsics[:5]
    y = (q_px[:, 1] - cy) / fy
    x = (q_px[:, 0] - cx - skew * y) / fx
    n = cv2.undistortPoints(np.stack([x, y], 1).reshape(-1, 1, 2), np.eye(3), intrinsics[DIST_OFFSET:],
                            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    return np.column_stack([n * z_mm, np.full(len(n), z_mm)])


def projection_uncertainty(result: JointResult, k: int, image_size: tuple[int, int], distance_mm: float,
                           columns: int = GRID_COLUMNS) -> UncertaintyMap:
    """The map of location `k` of `result` (module docstring) at `distance_mm` (camera z, mm) over a grid of
    `columns` points across `image_size` (w, h px). Raises InvalidInputError when the adjustment has no
    covariance (it fell back to the sequential start, or its Jacobian was singular) or the distance is not > 0."""
    if result.covariance is None or result.source != "joint":
        raise InvalidInputError("the projection uncertainty needs the joint adjustment's covariance; this result "
                                f"is {result.source!r} without one")
    if not distance_mm > 0:
        raise InvalidInputError(f"working distance must be > 0 mm, got {distance_mm}")
    loc = result.locations[k]
    s = 0 if result.shared else k
    cols: list[int] = []
    if f"intrinsics/{s}" in result.slices:
        cols += list(range(*result.slices[f"intrinsics/{s}"].indices(result.covariance.shape[0])))
    n_intr = len(cols)
    chained = f"base_from_cam/{k}" in result.slices and loc.base_from_cam is not None
    if chained:
        cols += list(range(*result.slices[f"base_from_cam/{k}"].indices(result.covariance.shape[0])))
    if not cols:
        raise InvalidInputError(f"location {loc.label}: neither its intrinsics nor its camera transform was adjusted")
    cov = result.covariance[np.ix_(cols, cols)]
    q, shape = grid(image_size, columns)
    p_cam = unproject_cam(q, loc.intrinsics, distance_mm)
    T = loc.base_from_cam if chained else np.eye(4)
    assert T is not None
    p_fixed = p_cam @ T[:3, :3].T + T[:3, 3]
    x0 = np.concatenate([loc.intrinsics[result.free_intrinsics], np.zeros(6 if chained else 0)])

    def project(x: F64) -> F64:
        v = loc.intrinsics.copy()
        v[result.free_intrinsics] = x[:n_intr]
        R, t = T[:3, :3], T[:3, 3]
        if chained:
            R, t = Rotation.from_rotvec(x[n_intr:n_intr + 3]).as_matrix() @ R, t + x[n_intr + 3:]
        return project_cam((p_fixed - t) @ R, v)  # cam_from_fixed = (R, t)⁻¹

    steps = np.concatenate([STEP_RELATIVE * np.maximum(np.abs(x0[:n_intr]), 1.0),
                            [STEP_RAD] * 3 + [STEP_MM] * 3 if chained else []])
    G = np.empty((len(q), 2, len(x0)))
    for j, h in enumerate(steps):
        e = np.zeros(len(x0))
        e[j] = h
        G[:, :, j] = (project(x0 + e) - project(x0 - e)) / (2 * h)
    var = np.einsum("nak,kl,nal->n", G, cov, G)
    cam_name = FRAMES[result.mount][0]
    fixed_in = (cam_name.split("_from_")[0] + " frame (through " + cam_name + ")") if chained else "camera frame"
    return UncertaintyMap(loc.label, float(distance_mm), q, shape, np.sqrt(np.clip(var, 0.0, None)), fixed_in,
                          [result.parameter_names[c] for c in cols])
