"""The intrinsics drift check's calibration of a third of the stops (`vantage.core.handeye_intrinsics`): solved
from the views' poses under the location's model (`warm_third`), it lands where OpenCV's
``calibrateCameraExtended`` with the distortion fixed does (`opencv_third`) — fx, fy, cx, cy to 1e-9 and their σ
to 1e-5, relative — on whole and on partial views; the check reads the same either way; where the warm solve
does not converge, OpenCV's solve gives the answer; and a skewed K, which OpenCV's solve refuses, is solved with
its skew held. The corners are the true
camera's projections of tilted boards with 0.05 px noise (px; board points mm; poses cam_from_board)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vantage.core import handeye as he
from vantage.core import handeye_intrinsics as hi
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel

BOARD = Board(cols=12, rows=9, square_mm=20.0)
MODEL = CameraModel(fx=1650.0, fy=1652.0, cx=641.0, cy=479.0, dist=np.array([-0.12, 0.09, 4e-4, -3e-4, 0.0]),
                    dist_model="k1k2p1p2k3", image_size=(1280, 960))


def _views(n: int, seed: int, K: np.ndarray = MODEL.K) -> tuple[np.ndarray, np.ndarray]:
    """(cam_from_board (n, 4, 4) mm, corners (n, N, 2) px): the board 500–700 mm ahead, tilted up to ±30°."""
    P = BOARD.object_points()
    rng = np.random.default_rng(seed)
    C = []
    for _ in range(n):
        R = cv2.Rodrigues(np.radians([rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-10, 10)]))[0]
        C.append(he.rigid(R, np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(500, 700)])
                          - R @ P.mean(axis=0)))
    C_arr = np.array(C)
    return C_arr, he.project_corners(C_arr, P, K, MODEL.dist) + 0.05 * rng.standard_normal((n, len(P), 2))


def _location_poses(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each view's pose under the camera's model, as the location's calibration gives it (rvecs rad, tvecs mm)."""
    P = BOARD.object_points()
    rvecs, tvecs = [], []
    for c in corners:
        seen = np.isfinite(c).all(axis=1)
        ok, r, t = cv2.solvePnP(P[seen], c[seen], MODEL.K, MODEL.dist, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        rvecs.append(r.ravel())
        tvecs.append(t.ravel())
    return np.array(rvecs), np.array(tvecs)


def _assert_same(warm: tuple[np.ndarray, np.ndarray], cv: tuple[np.ndarray, np.ndarray]) -> None:
    np.testing.assert_allclose(warm[0], cv[0], rtol=1e-9, atol=0)
    np.testing.assert_allclose(warm[1], cv[1], rtol=1e-5, atol=0)
    assert [f"{s:.3g}" for s in warm[1]] == [f"{s:.3g}" for s in cv[1]]


@pytest.mark.parametrize("partial", [False, True])
def test_warm_third_lands_on_opencvs_calibration(partial: bool) -> None:
    _, corners = _views(10, 3)
    if partial:  # a board cut by the image border: the corners it does not see are NaN rows
        corners[2, :30] = np.nan
        corners[7, -25:] = np.nan
    # the start: the location's K, off this third's minimum (a camera that drifted by 0.3 %)
    K = MODEL.K.copy()
    K[0, 0] *= 1.003
    K[1, 1] *= 1.003
    warm = hi.warm_third(BOARD.object_points(), corners, K, MODEL.dist, *_location_poses(corners))
    assert warm is not None
    _assert_same(warm, hi.opencv_third(BOARD.object_points(), corners, K, MODEL.dist, MODEL.image_size))


def test_drift_check_reads_the_same_from_either_solve() -> None:
    """The drift check of 30 stops whose last third saw a focal length 0.7 % longer (the camera warming up):
    with the poses (warm solves) and without (OpenCV's), the same check to the last character."""
    C, steady = _views(30, 5)
    warm_K = MODEL.K.copy()
    warm_K[0, 0] *= 1.007
    warm_K[1, 1] *= 1.007
    drifted = steady.copy()
    drifted[20:] = _views(30, 5, warm_K)[1][20:]
    stops = tuple(f"{i + 1:02d}" for i in range(30))
    P, K, dist, size = BOARD.object_points(), MODEL.K, MODEL.dist, MODEL.image_size
    for corners, status in ((steady, "ok"), (drifted, "warn")):
        with_poses = hi.intrinsics_drift_check(stops, P, corners, K, dist, size, _location_poses(corners))
        opencv = hi.intrinsics_drift_check(stops, P, corners, K, dist, size)
        print(with_poses.value)
        assert with_poses == opencv and with_poses.status == status
    assert "fx +0.7" in with_poses.value


def test_opencv_solves_where_the_warm_solve_does_not(monkeypatch: pytest.MonkeyPatch) -> None:
    _, corners = _views(10, 4)
    P, dist, poses = BOARD.object_points(), MODEL.dist, _location_poses(corners)
    cv = hi.opencv_third(P, corners, MODEL.K, dist, MODEL.image_size)
    # not converged in the steps allowed: None, and the check's solve is OpenCV's to the bit
    monkeypatch.setattr(hi, "WARM_MAX_STEPS", 1)
    assert hi.warm_third(P, corners, MODEL.K, dist, *poses) is None
    got = hi._third_intrinsics(P, corners, MODEL.K, dist, MODEL.image_size, poses)
    assert all(np.array_equal(a, b) for a, b in zip(got, cv, strict=True))
    monkeypatch.undo()
    # a skewed K (`analysis.skew`): OpenCV's solve refuses it; the warm solve holds the skew and finds the
    # intrinsics the corners were projected with
    skewed = MODEL.K.copy()
    skewed[0, 1] = 0.8
    C, seen_skewed = _views(10, 4, skewed)
    with pytest.raises(cv2.error, match="skew"):
        hi.opencv_third(P, seen_skewed, skewed, dist, MODEL.image_size)
    start = (np.array([cv2.Rodrigues(T[:3, :3])[0].ravel() for T in C]), C[:, :3, 3])
    got = hi._third_intrinsics(P, seen_skewed, skewed * np.array([[1.002], [1.002], [1.0]]), dist, MODEL.image_size,
                               start)
    truth = np.array([skewed[0, 0], skewed[1, 1], skewed[0, 2], skewed[1, 2]])
    assert np.all(np.abs(got[0] - truth) < 3 * got[1]) and np.all(got[1] < 2.0), got
    # a pose behind the camera: no finite cost, None
    behind = (poses[0], poses[1] * np.array([1.0, 1.0, -1.0]))
    assert hi.warm_third(P, corners, MODEL.K, dist, *behind) is None
