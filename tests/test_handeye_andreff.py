"""Andreff's closed form solved in numpy (`handeye_solvers.andreff`): the same answer as OpenCV's
`calibrateHandEye(..., CALIB_HAND_EYE_ANDREFF)` on well-conditioned stops, and OpenCV's own call (its answer or
its error) where the system is ill-conditioned."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.test_handeye import _case
from vantage.core import handeye_solvers as hs
from vantage.core.handeye_refine import invert


def _opencv(G: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R, t = cv2.calibrateHandEye(list(G[:, :3, :3]), list(G[:, :3, 3:]), list(C[:, :3, :3]), list(C[:, :3, 3:]),
                                method=cv2.CALIB_HAND_EYE_ANDREFF)
    return R, t


@pytest.mark.parametrize("stops, noise", [(30, 0.05), (8, 0.05), (12, 0.0)])
def test_equals_opencv_on_well_conditioned_stops(stops: int, noise: float) -> None:
    _, truth, C, _, _ = _case(stops=stops, pixel_noise_px=noise)
    G = invert(truth.base_from_flange_reported)  # as `_run_solver` passes them: flange_from_base, cam_from_board
    found = hs.andreff(G, C)
    assert found is not None
    R_cv, t_cv = _opencv(G, C)
    assert np.abs(found[0] - R_cv).max() <= 1e-12
    assert np.linalg.norm(found[1] - t_cv) <= 1e-12 * np.linalg.norm(t_cv)


@pytest.mark.parametrize("robot", [{}, {"rotation_noise_deg": 0.0}])
def test_ill_conditioned_stops_go_to_opencv(robot: dict) -> None:
    """Pure translations (the flange turns by the repeatability noise only, or not at all): the rotation rows are
    rank-deficient, so numpy declines and OpenCV's call decides — its error, or its answer to the bit."""
    _, truth, C, _, _ = _case(stops=10, path={"kind": "linear", "tilt_min_deg": 0.0, "tilt_max_deg": 0.0},
                              robot=robot)
    G = invert(truth.base_from_flange_reported)
    assert hs.andreff(G, C) is None
    found = hs.closed_form(truth.base_from_flange_reported, C, np.zeros(3), ("andreff",))["andreff"]
    try:
        R_cv, t_cv = _opencv(G, C)
    except cv2.error:
        assert not found.ok and found.reason
        return
    if found.ok:
        assert found.base_from_cam is not None
        assert np.array_equal(found.base_from_cam, hs.rigid(R_cv, t_cv))


def test_non_finite_input_goes_to_opencv() -> None:
    _, truth, C, _, _ = _case(stops=8)
    G = invert(truth.base_from_flange_reported)
    G[3, 0, 3] = np.nan
    assert hs.andreff(G, C) is None
