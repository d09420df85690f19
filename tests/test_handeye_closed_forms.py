"""The closed forms solved in numpy — Andreff's (`handeye_solvers.andreff`), Park's, Horaud's and Daniilidis'
(`handeye_closed_forms`): OpenCV's answer on well-conditioned stops (its `calibrateHandEye` with that method, on
the poses `_run_solver` passes), and OpenCV's own call — its answer, or its error — where the system is
ill-conditioned or not finite. Units: mm, rad."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.test_handeye import _case
from vantage.core import handeye_closed_forms as cf
from vantage.core import handeye_solvers as hs
from vantage.core.handeye_refine import invert

METHODS = {"andreff": cv2.CALIB_HAND_EYE_ANDREFF, "park": cv2.CALIB_HAND_EYE_PARK,
           "horaud": cv2.CALIB_HAND_EYE_HORAUD, "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}
NUMPY = {"andreff": hs.andreff, **cf.METHODS}


def _opencv(G: np.ndarray, C: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    R, t = cv2.calibrateHandEye(list(G[:, :3, :3]), list(G[:, :3, 3:]), list(C[:, :3, :3]), list(C[:, :3, 3:]),
                                method=METHODS[name])
    return R, t


@pytest.mark.parametrize("name", list(METHODS))
@pytest.mark.parametrize("stops, noise", [(30, 0.05), (8, 0.05), (12, 0.0)])
def test_equals_opencv_on_well_conditioned_stops(name: str, stops: int, noise: float) -> None:
    _, truth, C, _, _ = _case(stops=stops, pixel_noise_px=noise)
    G = invert(truth.base_from_flange_reported)  # as `_run_solver` passes them: flange_from_base, cam_from_board
    found = NUMPY[name](G, C)
    assert found is not None
    R_cv, t_cv = _opencv(G, C, name)
    assert np.abs(found[0] - R_cv).max() <= 1e-12
    assert np.linalg.norm(found[1] - t_cv) <= 1e-12 * np.linalg.norm(t_cv)


@pytest.mark.parametrize("name", list(METHODS))
@pytest.mark.parametrize("robot", [{}, {"rotation_noise_deg": 0.0}])
def test_ill_conditioned_stops_go_to_opencv(name: str, robot: dict) -> None:
    """Pure translations (the flange turns by the repeatability noise only, or not at all): numpy declines and
    OpenCV's call decides — its error, or its answer to the bit."""
    _, truth, C, _, _ = _case(stops=10, path={"kind": "linear", "tilt_min_deg": 0.0, "tilt_max_deg": 0.0},
                              robot=robot)
    G = invert(truth.base_from_flange_reported)
    assert NUMPY[name](G, C) is None
    found = hs.closed_form(truth.base_from_flange_reported, C, np.zeros(3), (name,))[name]
    try:
        R_cv, t_cv = _opencv(G, C, name)
    except cv2.error:
        assert not found.ok and found.reason
        return
    if found.ok:
        assert found.base_from_cam is not None
        assert np.array_equal(found.base_from_cam, hs.rigid(R_cv, t_cv))


@pytest.mark.parametrize("name", list(METHODS))
def test_non_finite_or_too_few_poses_go_to_opencv(name: str) -> None:
    _, truth, C, _, _ = _case(stops=8)
    G = invert(truth.base_from_flange_reported)
    bad = G.copy()
    bad[3, 0, 3] = np.nan
    assert NUMPY[name](bad, C) is None
    assert NUMPY[name](G[:2], C[:2]) is None  # OpenCV wants 3


def test_the_quaternions_take_opencvs_branches() -> None:
    """Rotations by 0°, 90° and 180° about each axis and a general one: `rot2quat`'s four branches (the trace's,
    then the largest diagonal entry's), each the unit quaternion of its rotation up to sign, and the branch's sign."""
    Rs = [np.eye(3)] + [cv2.Rodrigues(np.pi * 0.5 * e)[0] for e in np.eye(3)] + \
         [cv2.Rodrigues(np.pi * e)[0] for e in np.eye(3)] + [cv2.Rodrigues(np.array([0.3, -1.2, 2.0]))[0]]
    q = cf._rot2quat(np.array(Rs))
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    for R, qi in zip(Rs, q, strict=True):
        assert np.abs(cf._quat2rot(qi) - R).max() <= 1e-15
    assert q[4, 1] == pytest.approx(1.0) and q[5, 2] == pytest.approx(1.0) and q[6, 3] == pytest.approx(1.0)
