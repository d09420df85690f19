"""Vectorised pinhole projection with OpenCV's distortion and a skew term, for the least-squares refinements.

Frames and units: points in a camera frame (OpenCV's: x right, y down, z forward), mm; pixels OpenCV's
(centre of the top-left pixel is (0, 0)). The model is OpenCV's `projectPoints` with K[0, 1] = γ honoured:

    x' = X/Z, y' = Y/Z, r² = x'² + y'²
    x'' = x'·(1 + k1 r² + k2 r⁴ + k3 r⁶)/(1 + k4 r² + k5 r⁴ + k6 r⁶) + 2 p1 x'y' + p2 (r² + 2x'²)
    y'' = y'·(same radial factor) + p1 (r² + 2y'²) + 2 p2 x'y'
    u = fx·x'' + γ·y'' + cx,  v = fy·y'' + cy

(Zhang's model: the distortion acts on the ideal normalised coordinates, then K with its skew.) OpenCV's own
`projectPoints` ignores K[0, 1]; with γ = 0 the two agree to rounding (`tests/test_skew.py`).

Intrinsic vector layout (`INTRINSIC_NAMES`): fx fy cx cy γ k1 k2 p1 p2 k3 k4 k5 k6 (px, px, px, px, px, then
dimensionless); a 5-coefficient model has k4 = k5 = k6 = 0.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

#: Names of the 13 entries of an intrinsic vector, in order.
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
#: Index of distortion coefficient j (OpenCV order) in the intrinsic vector.
DIST_OFFSET = 5


def intrinsic_vector(fx: float, fy: float, cx: float, cy: float, skew: float, dist: F64) -> F64:
    """The 13-vector of `INTRINSIC_NAMES` from px values and OpenCV-order `dist` (≤ 8 coefficients)."""
    out = np.zeros(len(INTRINSIC_NAMES))
    out[:5] = (fx, fy, cx, cy, skew)
    d = np.asarray(dist, dtype=np.float64).ravel()
    out[DIST_OFFSET:DIST_OFFSET + d.size] = d
    return out


def distort_normalised(xy: F64, dist: F64) -> F64:
    """Distorted normalised coordinates (n, 2) of ideal ones `xy` (n, 2) (dimensionless), OpenCV model,
    `dist` (8,) k1 k2 p1 p2 k3 k4 k5 k6."""
    k1, k2, p1, p2, k3, k4, k5, k6 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def project_cam(p_cam: F64, intrinsics: F64) -> F64:
    """Pixels (n, 2) of points `p_cam` (n, 3) camera frame, mm, under `intrinsics` (13,) (module doc).

    Points at or behind the camera (Z ≤ 0) project to non-finite values rather than being clipped, so a
    solver stepping there sees a bad cost; callers validate Z > 0 on their inputs."""
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = p_cam[:, :2] / z[:, None]
    d = distort_normalised(xy, intrinsics[DIST_OFFSET:DIST_OFFSET + 8])
    fx, fy, cx, cy, skew = intrinsics[:5]
    return np.stack([fx * d[:, 0] + skew * d[:, 1] + cx, fy * d[:, 1] + cy], axis=1)


def rotate(rvecs: F64, points: F64) -> F64:
    """R(rvec_j)·point_j for rvecs (n, 3) rad (Rodrigues) and points (n, 3); one rotation per point."""
    from scipy.spatial.transform import Rotation  # here: scipy.spatial costs every importer ≈ 38 MB

    return Rotation.from_rotvec(rvecs).apply(points)


def matrices(rvecs: F64) -> F64:
    """Rotation matrices (n, 3, 3) of Rodrigues vectors (n, 3) rad."""
    from scipy.spatial.transform import Rotation  # here: scipy.spatial costs every importer ≈ 38 MB

    return Rotation.from_rotvec(np.atleast_2d(rvecs)).as_matrix()


def rvecs_of(R: F64) -> F64:
    """Rodrigues vectors (n, 3) rad of rotation matrices (n, 3, 3)."""
    from scipy.spatial.transform import Rotation  # here: scipy.spatial costs every importer ≈ 38 MB

    return Rotation.from_matrix(R).as_rotvec()


def skew_of(K: F64) -> float:
    """γ / fy of a 3 × 3 K (px / px): how much of (v − cy) px OpenCV's projection leaves out of u."""
    return float(K[0, 1] / K[1, 1])


def unskewed(K: F64) -> F64:
    """K with K[0, 1] = 0: the matrix OpenCV's `projectPoints`, `solvePnP`, `undistortPoints` use of K anyway."""
    out = np.array(K, dtype=np.float64)
    out[0, 1] = 0.0
    return out


def add_skew(uv: F64, K: F64) -> F64:
    """Pixels (..., 2) of this module's model from pixels `uv` (..., 2) px of OpenCV's projection under the same
    K (3 × 3, px), which ignores γ = K[0, 1]: u + γ·y'' with y'' = (v − cy)/fy, v unchanged (K·K₀⁻¹, K₀ the
    unskewed K). Exact: OpenCV's v is fy·y'' + cy whatever K[0, 1]."""
    out = np.array(uv, dtype=np.float64)
    out[..., 0] += skew_of(K) * (out[..., 1] - K[1, 2])
    return out


def remove_skew(uv: F64, K: F64) -> F64:
    """Pixels (..., 2) px `uv` of this module's model under K (3 × 3, px) moved to where OpenCV's projection
    (which ignores K[0, 1]) puts the same point: u − γ·(v − cy)/fy (K₀·K⁻¹); the inverse of `add_skew`."""
    out = np.array(uv, dtype=np.float64)
    out[..., 0] -= skew_of(K) * (out[..., 1] - K[1, 2])
    return out


def add_skew_rows(jac: F64, K: F64) -> F64:
    """A Jacobian (..., 2, k) of OpenCV's (u, v) in parameters that move the point (its pose, the camera-frame
    point, the distortion), made this module's: ∂u/∂· + (γ/fy)·∂v/∂· (in place, returned). Not for the columns
    of fx, fy, cx, cy, whose effect on u does not go through y''."""
    jac[..., 0, :] += skew_of(K) * jac[..., 1, :]
    return jac
