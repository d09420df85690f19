"""The motions of a hand-eye data set, stop pair by stop pair: each pair's screw (rotation angle, axis and the
translation along it) for the robot's and for the camera's poses, and how well the two agree — what the checks
before solving (`vantage.core.handeye_checks`) score the robot file's readings and the pairing on.

Frames and units as in `vantage.core.handeye_checks`: F_i the robot's poses as read (4×4, mm), G_i the solver's
reading of them (F_i or F_i⁻¹, translations scaled), C_i = cam_from_board_i (OpenCV camera frame, mm); a pair's
motion is G_i⁻¹·G_j (and C_i⁻¹·C_j), i < j; angles rad inside, deg where a name says so.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vantage.core.handeye_refine import invert

#: Motions turning less than this (deg) carry no usable screw axis.
MIN_MOTION_DEG = 5.0


def screw(T: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(angle rad (n,), unit axis (n, 3), translation along the axis mm (n,)) of (n, 4, 4) motions, mm."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    angle = np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    norm = np.linalg.norm(axis, axis=1, keepdims=True)
    axis = axis / np.where(norm > 1e-12, norm, 1.0)
    return angle, axis, np.einsum("ni,ni->n", axis, t)


def pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """(i, j) of every stop pair i < j of n stops, in the order `pair_screws` lists their motions."""
    i, j = np.triu_indices(n, 1)
    return i, j


#: The screws (`screw`) of the motions G_i⁻¹·G_j of every stop pair i < j of one pose set.
Screws = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def pair_screws(G: NDArray[np.float64]) -> Screws:
    """`screw` of the motion G_i⁻¹·G_j of every pair i < j of the (n, 4, 4) poses `G`, mm: (angle rad, unit
    axis, translation along the axis mm), each (n(n−1)/2, …)."""
    i, j = pairs(len(G))
    return screw(invert(G[i]) @ G[j])


def motion_residuals(G: NDArray[np.float64], C: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[
        np.float64], NDArray[np.float64]]:
    """(|Δθ| deg, |Δd| mm, camera motion angle deg) over the stop pairs whose camera motion turns more than
    `MIN_MOTION_DEG`: G (n, 4, 4) the solver's robot poses, C (n, 4, 4) cam_from_board, mm."""
    return screw_residuals(pair_screws(G), pair_screws(C))


def screw_residuals(robot: Screws, camera: Screws) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[
        np.float64]]:
    """`motion_residuals` of the robot's and the camera's pair screws (`pair_screws`)."""
    (ta, _, da), (tm, _, dm) = robot, camera
    keep = np.degrees(tm) > MIN_MOTION_DEG
    # the axis of a 180° turn, and so the sign of d, is only defined up to sign: compare |d| there
    sign_free = tm > math.pi - 1e-2
    dd = np.where(sign_free, np.abs(np.abs(da) - np.abs(dm)), np.abs(da - dm))
    return np.degrees(np.abs(ta - tm))[keep], dd[keep], np.degrees(tm)[keep]


def axis_residual_deg(G: NDArray[np.float64], C: NDArray[np.float64]) -> float:
    """Median angle (deg) between the robot motions' screw axes and the camera motions' axes turned by the one
    rotation that aligns them best (Kabsch over the axes of the pairs turning > `MIN_MOTION_DEG`): A = X·M·X⁻¹
    means axis_A = R_X·axis_M for every pair — true for the right direction of G only (the wrong one
    conjugates each pair by a different pose). inf when no pair turns enough."""
    return screw_axis_residual(pair_screws(G), pair_screws(C))


def screw_axis_residual(robot: Screws, camera: Screws) -> float:
    """`axis_residual_deg` of the robot's and the camera's pair screws (`pair_screws`)."""
    (ta, axa, _), (tm, axm, _) = robot, camera
    keep = (np.degrees(tm) > MIN_MOTION_DEG) & (tm < math.pi - 1e-2) & (ta < math.pi - 1e-2)
    if np.count_nonzero(keep) < 2:
        return math.inf
    a, m = axa[keep], axm[keep]
    U, _, Vt = np.linalg.svd(m.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = (U @ D @ Vt).T  # R·m ≈ a
    cos = np.clip(np.einsum("ni,ni->n", m @ R.T, a), -1.0, 1.0)
    return float(np.degrees(np.median(np.arccos(cos))))


def apply_reading(F: NDArray[np.float64], scale: float, inverted: bool) -> NDArray[np.float64]:
    """The solver's poses G (n, 4, 4) of one reading of the robot's F (n, 4, 4) mm: translations × `scale`,
    then inverted when `inverted` (a `handeye_checks.Reading`)."""
    G = F.copy()
    G[:, :3, 3] *= scale
    return invert(G) if inverted else G


class Motions:
    """The pair screws (`pair_screws`) of the camera poses C (n, 4, 4) cam_from_board mm, and of the robot poses
    F (n, 4, 4) mm under each reading (direction, scale), each computed once: the checks before solving score
    six readings and the pairing against the same camera motions."""

    def __init__(self, F: NDArray[np.float64], C: NDArray[np.float64]) -> None:
        self.F = F
        self.camera = pair_screws(C)
        self._robot: dict[tuple[bool, float], Screws] = {}

    def robot(self, inverted: bool, scale: float) -> Screws:
        """The pair screws of the robot poses read `inverted` (G = F⁻¹) with translations × `scale`."""
        key = (inverted, scale)
        if key not in self._robot:
            self._robot[key] = pair_screws(apply_reading(self.F, scale, inverted))
        return self._robot[key]


def pair_rows(screws: Screws, rows: NDArray[np.bool_]) -> Screws:
    """The pair screws of the pairs `rows` selects."""
    angle, axis, d = screws
    return angle[rows], axis[rows], d[rows]
