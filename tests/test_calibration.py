"""Zhang calibration against OpenCV's published opencv-left result and against seeded ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from tests.synthetic_board import render_view, true_corners
from vantage.core.board import Board
from vantage.core.calibration import (
    CalibrationOptions,
    ViewCorrespondence,
    calibrate,
    calibrate_detections,
    recalibrate,
    undistort_image,
)
from vantage.core.detection import Detection, detect_corners, detect_file
from vantage.core.quality import assess, coverage_counts
from vantage.errors import CalibrationError, InvalidInputError

BOARD = Board(9, 6, 25.0)
K_TRUE = np.array([[800.0, 0, 322.0], [0, 805.0, 245.0], [0, 0, 1]])
D_TRUE = np.array([-0.21, 0.06, 0.0008, -0.0005, 0.0])
SIZE = (640, 480)


def _poses(n: int, rng: np.random.Generator):
    out = []
    for _ in range(n):
        rvec = rng.normal(0, 0.35, 3)
        R = cv2.Rodrigues(rvec)[0]
        centre = np.array([rng.uniform(-120, 120), rng.uniform(-90, 90), rng.uniform(450, 650)])
        out.append((rvec, centre - R @ BOARD.centre_board()))
    return out


def _synthetic(n: int, sigma: float, seed: int = 0, bad: dict[int, float] | None = None):
    rng = np.random.default_rng(seed)
    views, poses = [], _poses(n, rng)
    for i, (rvec, tvec) in enumerate(poses):
        p = cv2.projectPoints(BOARD.object_points(), rvec, tvec, K_TRUE, D_TRUE)[0].reshape(-1, 2)
        s = (bad or {}).get(i, sigma)
        views.append(ViewCorrespondence(f"{i:02d}", p + rng.normal(0, s, p.shape), BOARD.object_points()))
    return views, poses


def _angle(r1, r2) -> float:
    R = cv2.Rodrigues(np.asarray(r1, float))[0].T @ cv2.Rodrigues(np.asarray(r2, float))[0]
    return float(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def test_synthetic_ground_truth_is_recovered_within_the_noise() -> None:
    sigma = 0.1
    views, poses = _synthetic(15, sigma)
    res = calibrate(views, SIZE, board=BOARD)
    for key, truth in (("fx", 800.0), ("fy", 805.0), ("cx", 322.0), ("cy", 245.0)):
        assert abs(getattr(res, key) - truth) < 4 * res.std[key], key  # error consistent with the reported σ
    assert abs(res.fx - 800) < 0.005 * 800 and abs(res.cx - 322) < 2 and abs(res.cy - 245) < 2
    assert res.std["fx"] < 2.0
    # RMS of 2-D residuals of N points with P parameters: σ·sqrt(2·(1 − P/(2N)))
    n_pts, n_par = 15 * BOARD.n_corners, 9 + 6 * 15
    assert res.rms_px == pytest.approx(sigma * np.sqrt(2 * (1 - n_par / (2 * n_pts))), rel=0.1)
    for v, (rvec, tvec) in zip(res.views, poses, strict=True):
        assert _angle(v.rvec, rvec) < 4 * np.linalg.norm(v.std_rvec) < 0.02  # within the reported σ
        assert np.linalg.norm(v.tvec_mm - tvec) < 4 * np.linalg.norm(v.std_tvec_mm) < 0.01 * np.linalg.norm(tvec)
        assert v.rms_px == pytest.approx(sigma * np.sqrt(2), rel=0.35)
        assert v.residuals_px.shape == (BOARD.n_corners, 2)
    model = res.camera_model()
    assert model.fx == res.fx and [p.name for p in model.views] == [v.name for v in views]
    assert np.allclose(model.views[3].tvec_mm, res.views[3].tvec_mm)
    assert res.seconds > 0.0  # the solve's own duration is reported (its size is the benchmarks' business)


def test_models_and_options_constrain_the_solve() -> None:
    views, _ = _synthetic(12, 0.1, seed=1)
    k1k2 = calibrate(views, SIZE, CalibrationOptions("k1k2"))
    assert k1k2.dist.size == 5 and np.all(k1k2.dist[2:] == 0) and k1k2.std["p1"] is None
    assert calibrate(views, SIZE, CalibrationOptions("rational")).dist.size == 8
    zt = calibrate(views, SIZE, CalibrationOptions("k1k2p1p2", zero_tangential=True))
    assert np.all(zt.dist[2:4] == 0)
    fpp = calibrate(views, SIZE, CalibrationOptions(fix_principal_point=True))
    assert (fpp.cx, fpp.cy) == (319.5, 239.5) and fpp.std["cx"] is None
    far = calibrate(views, SIZE, CalibrationOptions(fix_aspect_ratio=True))
    assert far.fx == pytest.approx(far.fy) and far.std["fx"] > 0


def test_exclusion_resolves_and_a_noisy_view_flips_the_verdict() -> None:
    views, _ = _synthetic(12, 0.1, seed=2, bad={3: 2.0})
    res = calibrate(views, SIZE)
    verdict = assess(res)
    assert verdict.worst_views[0][0] == "03"
    assert verdict.check("rms_px").status == "bad"
    assert any("'03'" in w for w in verdict.warnings)
    again = recalibrate(res, exclude=["03"])
    assert [v.name for v in again.views] == [v.name for v in res.views if v.name != "03"]
    assert again.excluded == ["03"] and again.fx != res.fx
    assert assess(again).check("rms_px").status == "good"
    assert len(recalibrate(again).views) == 12  # the list replaces: nothing excluded
    with pytest.raises(InvalidInputError, match="no such view"):
        recalibrate(res, exclude=["99"])


def test_coverage_counts_cells() -> None:
    counts = coverage_counts(np.array([[0, 0], [639, 479], [320, 240], [321, 241]]), SIZE)
    assert counts.shape == (10, 10) and counts.sum() == 4 and counts[5, 5] == 2 and counts[9, 9] == 1


def test_edge_cases_raise_typed_errors() -> None:
    views, _ = _synthetic(3, 0.1, seed=3)
    with pytest.raises(CalibrationError, match="at least 2 usable views, got 1"):
        calibrate(views[:1], SIZE)
    nan = views[1].image_points_px.copy()
    nan[5, 0] = np.nan
    with pytest.raises(InvalidInputError, match="'01'.*NaN"):
        calibrate([views[0], ViewCorrespondence("01", nan, BOARD.object_points())], SIZE)
    with pytest.raises(InvalidInputError, match="'02' has 40 image points.*54"):
        calibrate([views[0], ViewCorrespondence("02", views[2].image_points_px[:40], BOARD.object_points())], SIZE)
    dets = [Detection(v.name, s, corners_px=v.image_points_px) for v, s in zip(views, [SIZE, SIZE, (800, 600)],
                                                                                strict=True)]
    with pytest.raises(InvalidInputError, match="different image sizes"):
        calibrate_detections(dets, BOARD)
    with pytest.raises(CalibrationError, match="got 0"):
        calibrate_detections([Detection("a", SIZE, reason="not_found")], BOARD)


def test_two_views_solve_with_large_sigma_and_a_verdict_that_says_so() -> None:
    views, _ = _synthetic(15, 0.1, seed=4)
    two, many = calibrate(views[:2], SIZE), calibrate(views, SIZE)
    assert two.std["fx"] > 3 * many.std["fx"]
    v = assess(two)
    assert not v.ok and v.check("n_views").status == "bad" and "σ" in v.check("n_views").message


def test_board_seen_nearly_edge_on_converges_and_is_flagged() -> None:
    views, _ = _synthetic(10, 0.1, seed=5)
    R = cv2.Rodrigues(np.array([np.radians(88.0), 0, 0]))[0]
    tvec = np.array([0, 0, 600.0]) - R @ BOARD.centre_board()
    p = cv2.projectPoints(BOARD.object_points(), cv2.Rodrigues(R)[0], tvec, K_TRUE, D_TRUE)[0].reshape(-1, 2)
    edge = ViewCorrespondence("edge", p + np.random.default_rng(6).normal(0, 0.1, p.shape), BOARD.object_points())
    res = calibrate([*views, edge], SIZE)  # OpenCV converges; the other views pin the intrinsics
    assert abs(res.fx - 800) < 5
    assert np.degrees(res.view("edge").tilt_rad) > 85
    assert any("'edge'" in w and "ill-conditioned" in w for w in assess(res).warnings)


def test_undistortion_straightens_a_distorted_render() -> None:
    board = Board(9, 6, 20.0)
    rvec, tvec = np.array([0.15, -0.2, 0.05]), np.array([-80.0, -50, 420])
    clean = render_view(board, K_TRUE, rvec, tvec, SIZE, noise_sigma=0, seed=0)
    u, v = np.meshgrid(np.arange(SIZE[0], dtype=np.float32), np.arange(SIZE[1], dtype=np.float32))
    und = cv2.undistortPoints(np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2), K_TRUE, D_TRUE, P=K_TRUE)
    mx, my = und.reshape(SIZE[1], SIZE[0], 2).transpose(2, 0, 1)
    distorted = cv2.remap(clean, mx, my, cv2.INTER_LINEAR, borderValue=128)
    views, _ = _synthetic(12, 0.05, seed=7)
    model = calibrate(views, SIZE).camera_model()
    straight = undistort_image(distorted, model)
    truth = true_corners(board, K_TRUE, rvec, tvec)
    before = detect_corners(distorted, board)
    after = detect_corners(straight, board)
    assert after.found and before.found
    err_after = np.sqrt(np.mean(np.sum((after.corners_px - truth) ** 2, 1)))
    err_before = np.sqrt(np.mean(np.sum((before.corners_px - truth) ** 2, 1)))
    assert err_after < 0.3 < err_before
    with pytest.raises(InvalidInputError, match="camera model is 640×480"):
        undistort_image(np.zeros((10, 10), np.uint8), model)


def _published():
    folder = shared_path("datasets", "opencv-left")
    fs = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    ref = {"K": fs.getNode("camera_matrix").mat(), "ext": fs.getNode("extrinsic_parameters").mat(),
           "rms": fs.getNode("avg_reprojection_error").real(), "square": fs.getNode("square_size").real(),
           "per_view": fs.getNode("per_view_reprojection_errors").mat().ravel()}
    fs.release()
    return folder, ref


def test_opencv_left_reproduces_the_published_calibration() -> None:
    folder, ref = _published()
    paths = sorted(folder.glob("left*.jpg"))
    # OpenCV's sample refines with an 11-px half-window; reproduce its procedure to compare like with like.
    dets = [detect_file(p, BOARD, half_window=11) for p in paths]
    res = calibrate_detections(dets, BOARD, CalibrationOptions(fix_aspect_ratio=True))
    f_ref = ref["K"][0, 0]
    assert abs(res.fx - f_ref) < 0.002 * f_ref and res.fx == pytest.approx(res.fy)
    assert res.rms_px == pytest.approx(ref["rms"], abs=0.03)
    mm_per_unit = BOARD.square_mm / ref["square"]
    for i, v in enumerate(res.views):
        assert np.abs(v.rvec - ref["ext"][i, :3]).max() < 1e-3, v.name
        assert np.abs(v.tvec_mm - ref["ext"][i, 3:] * mm_per_unit).max() < 0.5, v.name


def test_opencv_left_square_sized_window_removes_the_left02_outlier() -> None:
    folder, ref = _published()
    dets = [detect_file(p, BOARD) for p in sorted(folder.glob("left*.jpg"))]
    res = calibrate_detections(dets, BOARD, CalibrationOptions(fix_aspect_ratio=True))
    assert ref["per_view"][1] > 1.0  # published: left02 is the outlier at 1.18 px
    assert res.view("left02.jpg").rms_px < 0.4
    assert res.rms_px < ref["rms"]
    assert abs(res.fx - ref["K"][0, 0]) < 0.01 * ref["K"][0, 0]


@pytest.mark.parametrize("options", [CalibrationOptions(), CalibrationOptions(fix_aspect_ratio=True),
                                     CalibrationOptions(dist_model="k1k2", fix_principal_point=True),
                                     CalibrationOptions(zero_tangential=True)],
                         ids=["default", "aspect", "k1k2-fixed-centre", "no-tangential"])
def test_sigmas_equal_opencvs_dense_covariance_on_real_corners(options: CalibrationOptions) -> None:
    """The σ `calibrate` computes through the Schur complement of the pose blocks are those of
    `calibrateCameraExtended` (the inverse of the dense normal matrix) on the same corners: every intrinsic and
    every view's pose, on OpenCV's 13 real left*.jpg views."""
    folder, _ = _published()
    dets = [detect_file(p, BOARD) for p in sorted(folder.glob("left*.jpg"))]
    res = calibrate_detections(dets, BOARD, options)
    obj = [v.object_points_mm.astype(np.float32) for v in res.correspondences]
    img = [v.image_points_px.astype(np.float32).reshape(-1, 1, 2) for v in res.correspondences]
    out = cv2.calibrateCameraExtended(obj, img, res.image_size, np.eye(3), None, flags=options.cv_flags(),
                                      criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    std_in, std_ex = out[5].ravel(), out[6].reshape(-1, 6)
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    for i, key in enumerate(names):
        ours = res.std[key]
        if key in options.fixed():
            assert ours is None, key
            continue
        ref = std_in[1] * res.fx / res.fy if (key == "fx" and options.fix_aspect_ratio) else std_in[i]
        assert ours == pytest.approx(ref, rel=1e-3), key
    for j, view in enumerate(res.views):
        np.testing.assert_allclose(np.r_[view.std_rvec, view.std_tvec_mm], std_ex[j], rtol=1e-3)
