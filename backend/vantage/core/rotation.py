"""Rotations: Rodrigues vectors, the paper's angles R = Rz(α)·Ry(β)·Rx(γ), and comparisons.

All angles are radians; matrices are 3×3 float64 proper rotations. `rotation_log` and `rotation_angle` are the
well-conditioned matrix → vector / angle conversions for rotations that may be small (differences of two
estimates of one rotation): `cv2.Rodrigues` returns exactly zero for any turn with sin θ < 1e-5, and
acos((tr R − 1)/2) loses about half the digits of a small angle.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.errors import InvalidInputError

Mat3 = NDArray[np.float64]


def matrix_from_rvec(rvec: ArrayLike) -> Mat3:
    """3×3 rotation from a Rodrigues vector `rvec` (3,), radians (axis × angle)."""
    r = np.asarray(rvec, dtype=np.float64).reshape(3)
    if not np.isfinite(r).all():  # the method, not np.all: its Python wrapper was half the call (600 a recording)
        raise InvalidInputError(f"rvec must be finite, got {r.tolist()}")
    return cv2.Rodrigues(r)[0].astype(np.float64, copy=False)


def rvec_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues vector (3,), radians, of the 3×3 rotation `R`: OpenCV's (the bits stored poses have always had),
    except where OpenCV returns exactly zero for a turn it does not see (sin θ < 1e-5 with cos θ > 0, the
    identity aside): there `rotation_log`'s. Differences of two estimates of one rotation take `rotation_log`."""
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    r = cv2.Rodrigues(m)[0].reshape(3).astype(np.float64, copy=False)
    return r if r.any() else rotation_log(m)


def _rz(a: float) -> Mat3:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(b: float) -> Mat3:
    c, s = np.cos(b), np.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(g: float) -> Mat3:
    c, s = np.cos(g), np.sin(g)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def matrix_from_zyx(alpha: float, beta: float, gamma: float) -> Mat3:
    """R = Rz(alpha)·Ry(beta)·Rx(gamma) (paper eq. 3), angles in radians."""
    return _rz(alpha) @ _ry(beta) @ _rx(gamma)


def zyx_from_matrix(R: ArrayLike) -> tuple[float, float, float]:
    """(alpha, beta, gamma) in radians with R = Rz(alpha)·Ry(beta)·Rx(gamma); beta in [−π/2, π/2].

    At gimbal lock (|beta| = π/2) alpha and gamma are not separable; gamma is then set to 0.
    """
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    beta = float(np.arcsin(np.clip(-m[2, 0], -1.0, 1.0)))
    if abs(m[2, 0]) < 1.0 - 1e-12:
        alpha = float(np.arctan2(m[1, 0], m[0, 0]))
        gamma = float(np.arctan2(m[2, 1], m[2, 2]))
    else:
        alpha = float(np.arctan2(-m[0, 1], m[1, 1]))
        gamma = 0.0
    return alpha, beta, gamma


def _sin_cos(m: NDArray[np.float64]) -> tuple[float, float, float, float, float]:
    """(s_x, s_y, s_z, ‖s‖, c) of the 3×3 `m`: s = axial(m − mᵀ)/2 (sin θ × the axis), c = (tr m − 1)/2 (cos θ)."""
    sx = 0.5 * (float(m[2, 1]) - float(m[1, 2]))
    sy = 0.5 * (float(m[0, 2]) - float(m[2, 0]))
    sz = 0.5 * (float(m[1, 0]) - float(m[0, 1]))
    c = 0.5 * (float(m[0, 0]) + float(m[1, 1]) + float(m[2, 2]) - 1.0)
    return sx, sy, sz, math.sqrt(sx * sx + sy * sy + sz * sz), c


def rotation_angle(R: ArrayLike) -> float:
    """Angle θ (radians, in [0, π]) of the 3×3 rotation `R`: atan2(‖axial(R − Rᵀ)‖/2, (tr R − 1)/2), accurate
    to round-off relative to θ at every angle (acos of the trace is not, for small θ)."""
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    *_, s, c = _sin_cos(m)
    return math.atan2(s, c)


def rotation_log(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector (3,), radians (axis × θ, θ in [0, π]), of the 3×3 rotation `R`, in R's own frame (the
    vector r with R = Rodrigues(r)); unlike `cv2.Rodrigues`, exact to round-off relative for tiny turns too.

    θ = atan2(‖s‖, c) with s = axial(R − Rᵀ)/2 = sin θ·axis and c = (tr R − 1)/2. For θ ≤ π/2 (c ≥ 0) the vector
    is s·θ/‖s‖ (θ/‖s‖ → 1 as θ → 0; zero for the identity); past π/2 the axis comes from the symmetric part
    (R + Rᵀ)/2 − c·I = (1 − c)·axis·axisᵀ (its largest diagonal's column), signed along s, where s alone loses
    the axis as θ → π."""
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    sx, sy, sz, s, c = _sin_cos(m)
    theta = math.atan2(s, c)
    if c >= 0.0:
        f = theta / s if s > 0.0 else 1.0
        return np.array([sx * f, sy * f, sz * f])
    B = 0.5 * (m + m.T) - c * np.eye(3)
    k = int(np.argmax(np.diag(B)))
    axis = B[:, k] / math.sqrt(float(B[k, k]))
    if float(axis @ np.array([sx, sy, sz])) < 0.0:
        axis = -axis
    return axis * (theta / float(np.linalg.norm(axis)))


def angle_between(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle (radians, in [0, π]) of the rotation R_a·R_bᵀ taking R_b to R_a (`rotation_angle`)."""
    return rotation_angle(np.asarray(R_a, dtype=np.float64) @ np.asarray(R_b, dtype=np.float64).T)
