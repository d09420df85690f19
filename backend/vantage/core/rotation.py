"""Rotations: Rodrigues vectors, the paper's angles R = Rz(α)·Ry(β)·Rx(γ), and comparisons.

All angles are radians; matrices are 3×3 float64 proper rotations.
"""

from __future__ import annotations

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
    """Rodrigues vector (3,), radians, of the 3×3 rotation `R`."""
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64).reshape(3, 3))[0].reshape(3).astype(np.float64, copy=False)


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


def angle_between(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle (radians, in [0, π]) of the rotation R_a·R_bᵀ taking R_b to R_a."""
    d = np.asarray(R_a, dtype=np.float64) @ np.asarray(R_b, dtype=np.float64).T
    return float(np.arccos(np.clip((np.trace(d) - 1.0) / 2.0, -1.0, 1.0)))
