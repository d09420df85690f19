"""A view with too few corners, or with its corners on one line, cannot carry a stable pose: it is refused
with that reason (core `observations`, applied where `calibration` validates its views)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vantage.core.board import Board
from vantage.core.calibration import ViewCorrespondence, calibrate
from vantage.core.observations import MIN_POSE_CORNERS, pose_support_problem
from vantage.errors import InvalidInputError

BOARD = Board(9, 6, 25.0)
K = np.array([[800.0, 0, 319.5], [0, 800.0, 239.5], [0, 0, 1]])


def _view(name: str, rvec: tuple[float, float, float], keep: np.ndarray | None = None) -> ViewCorrespondence:
    obj = BOARD.object_points()
    t = np.array([-100.0, -60.0, 600.0])
    img, _ = cv2.projectPoints(obj, np.array(rvec), t, K, None)
    img = img.reshape(-1, 2)
    if keep is not None:
        obj, img = obj[keep], img[keep]
    return ViewCorrespondence(name, img, obj)


def test_a_full_board_has_pose_support() -> None:
    assert pose_support_problem(BOARD.object_points()) is None
    assert pose_support_problem(BOARD.object_points()[:, :2]) is None  # (n, 2) board points too


def test_too_few_corners_are_refused_with_the_count() -> None:
    pts = BOARD.object_points()[[0, 1, 9, 10, 20]]  # 5 corners, not collinear
    problem = pose_support_problem(pts)
    assert problem is not None and "5 corners" in problem and f"at least {MIN_POSE_CORNERS}" in problem
    assert pose_support_problem(BOARD.object_points()[[0, 1, 2, 9, 10, 20]]) is None  # 6 are enough


def test_collinear_corners_are_refused_however_many() -> None:
    row = BOARD.object_points()[:9]  # the whole first row: 9 corners on y = 0
    problem = pose_support_problem(row)
    assert problem is not None and "one line" in problem
    # one corner off the row is a plane (weak, but not degenerate): accepted
    assert pose_support_problem(BOARD.object_points()[list(range(9)) + [13]]) is None
    # a line that is not along a board axis: the diagonal
    diagonal = BOARD.object_points()[[0, 10, 20, 30, 40, 50]]
    assert "one line" in (pose_support_problem(diagonal) or "")


def test_bad_shapes_are_named() -> None:
    assert "(n, 2) or (n, 3)" in (pose_support_problem(np.zeros((7, 4))) or "")


@pytest.mark.parametrize("keep, reason", [
    (np.array([0, 1, 9, 10, 20]), "5 corners"),
    (np.arange(9), "one line"),
])
def test_calibration_refuses_the_view_naming_it_and_the_reason(keep: np.ndarray, reason: str) -> None:
    views = [_view("01", (0.3, 0.1, 0.0)), _view("02", (-0.2, 0.3, 0.1)), _view("03", (0.1, -0.3, 0.2)),
             _view("04", (0.2, 0.2, -0.1), keep)]
    with pytest.raises(InvalidInputError, match=rf"view '04' refused: .*{reason}"):
        calibrate(views, (640, 480))
    result = calibrate(views[:3], (640, 480))  # the same views without it solve
    assert abs(result.fx - 800.0) < 1.0
