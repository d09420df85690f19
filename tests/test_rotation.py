"""The rotation log and angle (`vantage.core.rotation.rotation_log`, `rotation_angle`): exact to round-off for tiny
turns, where OpenCV's Rodrigues returns zero and acos of the trace loses half the digits; right near π; and equal to
OpenCV's Rodrigues where both are well conditioned."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from vantage.core.rotation import angle_between, matrix_from_rvec, rotation_angle, rotation_log, rvec_from_matrix


def _axes(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, 3))
    return a / np.linalg.norm(a, axis=1, keepdims=True)


def _exact_matrix(theta: float, axis: np.ndarray) -> np.ndarray:
    """R = I + sin θ·[a]× + (1 − cos θ)·a·aᵀ, with 1 − cos θ as 2·sin²(θ/2) (no cancellation for tiny θ)."""
    x, y, z = axis
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(theta) * K + 2.0 * math.sin(theta / 2) ** 2 * (K @ K)


TINY = [1e-12, 3e-11, 1e-10, 7e-9, 1e-8, 2e-7, 1e-6, 4e-6, 9.9e-6]


@pytest.mark.parametrize("theta", TINY)
def test_tiny_turns_give_back_their_vector(theta: float) -> None:
    for axis in _axes(20, 1):
        R = _exact_matrix(theta, axis)
        r = rotation_log(R)
        assert np.linalg.norm(r - theta * axis) <= 1e-12 * theta
        assert abs(rotation_angle(R) - theta) <= 1e-12 * theta
        # OpenCV's route, what the jackknife σ used: zero for every one of these turns
        assert not np.any(cv2.Rodrigues(R)[0])


@pytest.mark.parametrize("theta", [1e-9, 1e-7, 1e-5])
def test_small_angle_between_is_exact_where_acos_is_not(theta: float) -> None:
    errs = []
    for axis in _axes(20, 2):
        R_b = matrix_from_rvec(np.array([0.3, -1.1, 0.7]))
        R_a = _exact_matrix(theta, axis) @ R_b
        # R_a·R_bᵀ re-rounds entries of size 1: a few ulp of absolute error in the composed turn itself
        assert abs(angle_between(R_a, R_b) - theta) <= 1e-15 + 1e-12 * theta
        d = R_a @ R_b.T
        errs.append(abs(math.acos(min(1.0, (np.trace(d) - 1.0) / 2.0)) - theta) / theta)
    assert max(errs) > 1e-6  # main's acos route: far off at these angles


def test_identity_is_zero() -> None:
    assert np.array_equal(rotation_log(np.eye(3)), np.zeros(3))
    assert rotation_angle(np.eye(3)) == 0.0


@pytest.mark.parametrize("gap", [0.5, 1e-2, 1e-4, 1e-6, 1e-8, 1e-10, 1e-12, 0.0])
def test_near_pi(gap: float) -> None:
    theta = math.pi - gap
    for axis in _axes(20, 3):
        R = _exact_matrix(theta, axis)
        r = rotation_log(R)
        want = theta * axis
        if gap == 0.0:  # a half turn's axis has no sign
            want = want if r @ want >= 0 else -want
        assert np.linalg.norm(r - want) <= 1e-12 * theta
        assert abs(rotation_angle(R) - theta) <= 1e-12 * theta
        np.testing.assert_allclose(matrix_from_rvec(r), R, rtol=0, atol=1e-14)


def test_equals_opencv_where_well_conditioned() -> None:
    """Within 1e-12 relative of cv2.Rodrigues from 0.02 rad to 3.1 rad. Below that OpenCV's own acos of the trace
    is off by ≈ 4e-16/θ² relative (4.5e-10 at 1e-3 rad), so there the two differ by that bound and this one is the
    exact vector."""
    rng = np.random.default_rng(4)
    thetas = np.concatenate([[1e-3, 3e-3, 0.01, 0.02, 0.1, 1.0, 2.0, 3.0, 3.1], rng.uniform(1e-3, 3.1, 300)])
    for theta, axis in zip(thetas, _axes(len(thetas), 5), strict=True):
        R = _exact_matrix(theta, axis)
        cv = cv2.Rodrigues(R)[0].ravel()
        r = rotation_log(R)
        assert np.linalg.norm(r - theta * axis) <= 1e-13 * theta
        bound = 1e-12 if theta >= 0.02 else max(1e-12, 1e-15 / theta**2)
        assert np.linalg.norm(r - cv) <= bound * theta


def test_rvec_from_matrix_keeps_opencv_bits_and_fills_in_its_zeros() -> None:
    """Stored poses keep OpenCV's Rodrigues bits wherever it sees the turn; where it zeroes a tiny one, the log."""
    for theta, axis in zip([1e-11, 1e-8, 9e-6, 2e-5, 1e-3, 0.5, 3.0], _axes(7, 6), strict=True):
        R = _exact_matrix(theta, axis)
        cv = cv2.Rodrigues(R)[0].ravel()
        if cv.any():
            assert np.array_equal(rvec_from_matrix(R), cv)
        else:
            assert np.linalg.norm(rvec_from_matrix(R) - theta * axis) <= 1e-12 * theta
    assert np.array_equal(rvec_from_matrix(np.eye(3)), np.zeros(3))


@pytest.mark.parametrize("rotation", ["axis_angle_rad", "axis_angle_deg"])
def test_a_robot_pose_a_hair_from_the_base_is_exported_with_its_turn(rotation: str) -> None:
    """robot.csv's axis-angle cells of a flange turned 2e-7 rad from the base's orientation: the turn is written
    (OpenCV's Rodrigues alone wrote 0, 0, 0), and reading the cells back gives the same matrix."""
    from vantage.core.robot_pose import rotation_matrix, rotation_values

    r = np.array([1.2e-7, -0.9e-7, 1.5e-7])
    R = matrix_from_rvec(r)
    assert not cv2.Rodrigues(R)[0].any()  # the route before
    cells = np.array(rotation_values(rotation, R))
    back = np.radians(cells) if rotation == "axis_angle_deg" else cells
    assert np.allclose(back, r, rtol=1e-9, atol=0.0)
    assert np.abs(rotation_matrix(rotation, cells) - R).max() <= 1e-15
