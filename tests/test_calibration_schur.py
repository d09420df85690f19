"""The sparse Levenberg–Marquardt (`vantage.core.calibration_schur`, `calibrate(..., sparse=True)`) reaches the
minimum `cv2.calibrateCamera` reaches on the same corners: real views (opencv-left, rwhe-kuka-2) and the demo
scene's joint views (whole and partial boards), every option set; the joint model is solved by it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from bench import corner_sim

from tests.conftest import shared_path
from vantage.core import calibration_schur
from vantage.core import intrinsics as intr
from vantage.core.board import Board
from vantage.core.calibration import (
    CalibrationOptions,
    CalibrationResult,
    ViewCorrespondence,
    calibrate,
    correspondences_from_detections,
)
from vantage.core.detection import detect_file

OPTIONS = [CalibrationOptions(), CalibrationOptions(dist_model="k1k2p1p2"), CalibrationOptions(fix_aspect_ratio=True),
           CalibrationOptions(dist_model="k1k2", fix_principal_point=True), CalibrationOptions(zero_tangential=True),
           CalibrationOptions(drop_undetermined_k3=True)]
IDS = ["default", "k1k2p1p2", "aspect", "k1k2-fixed-centre", "no-tangential", "k3-by-the-data"]


def _real_views(name: str, pattern: str, board: Board):
    folder = shared_path("datasets", name)
    found = [d for d in (detect_file(p, board) for p in sorted(folder.glob(pattern))) if d.found]
    return correspondences_from_detections(found, board), found[0].image_size


def _same_minimum(sparse: CalibrationResult, dense: CalibrationResult) -> None:
    """K within 1e-8 relative, every distortion coefficient within 1e-5 of its σ, every pose within 1e-8 of its
    translation's length, RMS within 1e-12 relative, σ within 1e-6 relative: the minimum is flat below that (the
    two solvers' stopping rules and rounding; measured ≤ 4e-10, 3e-7 σ, 2e-10, 5e-14, 5e-9)."""
    assert sparse.dist_model == dense.dist_model and (sparse.k3_dropped is None) == (dense.k3_dropped is None)
    for key in ("fx", "fy", "cx", "cy"):
        assert getattr(sparse, key) == pytest.approx(getattr(dense, key), rel=1e-8), key
    names = ("k1", "k2", "p1", "p2", "k3")
    for i, key in enumerate(names):
        sigma = dense.std.get(key)
        if sigma is None:  # fixed: both hold it where it started (0)
            assert sparse.dist[i] == dense.dist[i] == 0.0, key
            continue
        assert abs(sparse.dist[i] - dense.dist[i]) <= 1e-5 * sigma, key
        assert sparse.std[key] == pytest.approx(sigma, rel=1e-6), key
    for key in ("fx", "fy", "cx", "cy"):
        if dense.std[key] is not None:
            assert sparse.std[key] == pytest.approx(dense.std[key], rel=1e-6), key
    assert sparse.rms_px == pytest.approx(dense.rms_px, rel=1e-12)
    for a, b in zip(sparse.views, dense.views, strict=True):
        assert a.name == b.name
        assert np.abs(a.tvec_mm - b.tvec_mm).max() <= 1e-8 * np.linalg.norm(b.tvec_mm)
        assert np.abs(a.rvec - b.rvec).max() <= 1e-8


@pytest.mark.parametrize("options", OPTIONS, ids=IDS)
def test_the_sparse_solve_reaches_opencvs_minimum_on_real_views(options: CalibrationOptions) -> None:
    views, size = _real_views("opencv-left", "left*.jpg", Board(9, 6, 25.0))
    _same_minimum(calibrate(views, size, options, sparse=True), calibrate(views, size, options))


@pytest.mark.slow
def test_the_sparse_solve_reaches_opencvs_minimum_on_rwhe_kuka_2() -> None:
    views, size = _real_views("rwhe-kuka-2", "im_*.png", Board(24, 17, 15.0))
    for options in OPTIONS[:2] + OPTIONS[4:5]:
        _same_minimum(calibrate(views, size, options, sparse=True), calibrate(views, size, options))


@pytest.mark.parametrize("partial", [False, True], ids=["whole", "partial"])
def test_the_sparse_solve_reaches_opencvs_minimum_on_the_demos_joint_views(partial: bool) -> None:
    """6 locations × 8 stops of the demo's scene (seed 4), projected with noise; `partial`: views of unequal
    corner counts. The k3 the data do not determine is dropped by both, the sparse path's k1k2p1p2 solve started
    from the same start as its k1k2p1p2k3 one."""
    views = corner_sim.joint_views(corner_sim.scene(4), 11, partial)
    size = corner_sim.scene(4).model.image_size
    for options in (OPTIONS[0], OPTIONS[5], OPTIONS[2]):
        _same_minimum(calibrate(views, size, options, sparse=True), calibrate(views, size, options))


def test_the_joint_model_is_the_sparse_solve_and_opencvs_is_its_fallback(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = corner_sim.scene(4)
    by_location = {str(k): corner_sim.draw_views(sc, k, 3) for k in range(3)}
    size = sc.model.image_size
    options = CalibrationOptions(drop_undetermined_k3=True)
    real_calibrate_camera = cv2.calibrateCamera

    def refused(*args: object, **kwargs: object) -> object:
        raise AssertionError("the joint model called cv2.calibrateCamera")

    monkeypatch.setattr(cv2, "calibrateCamera", refused)
    sparse = intr.joint_calibrate(by_location, size, options)  # no calibrateCamera: the sparse solve
    monkeypatch.setattr(cv2, "calibrateCamera", real_calibrate_camera)
    joined = [ViewCorrespondence(f"{label}{intr.SEP}{v.name}", v.image_points_px, v.object_points_mm)
              for label, vs in by_location.items() for v in vs]
    assert [v.name for v in sparse.views] == [v.name for v in joined]
    _same_minimum(sparse, calibrate(joined, size, options))
    # where it does not converge, OpenCV's solve decides: the same result as calibrate without `sparse`, to the bit
    monkeypatch.setattr(calibration_schur, "schur_lm", lambda *args, **kwargs: None)
    fallback = calibrate(joined, size, options, sparse=True)
    opencv = calibrate(joined, size, options)
    assert (fallback.fx, fallback.fy, fallback.cx, fallback.cy, fallback.rms_px) == \
        (opencv.fx, opencv.fy, opencv.cx, opencv.cy, opencv.rms_px)
    np.testing.assert_array_equal(fallback.dist, opencv.dist)


def test_the_sparse_solve_leaves_the_rational_model_and_a_singular_start_to_opencv() -> None:
    views = corner_sim.draw_views(corner_sim.scene(4), 0, 2)
    size = corner_sim.scene(4).model.image_size
    rational = CalibrationOptions(dist_model="rational")
    a, b = calibrate(views, size, rational, sparse=True), calibrate(views, size, rational)
    assert (a.fx, a.rms_px) == (b.fx, b.rms_px)
    np.testing.assert_array_equal(a.dist, b.dist)
    start = calibration_schur.zhang_start(views, size, CalibrationOptions())
    assert start is not None
    K, dist, rvecs, tvecs = start
    # every corner at one pixel: no pose block is invertible
    collapsed = [ViewCorrespondence(v.name, np.repeat(v.image_points_px[:1], len(v.image_points_px), axis=0),
                                    v.object_points_mm) for v in views]
    assert calibration_schur.schur_lm(collapsed, CalibrationOptions(), K, dist, rvecs, tvecs) is None
    assert calibration_schur.schur_lm(views, CalibrationOptions(), K, dist, rvecs, tvecs, max_iterations=1) is None
