"""Corner detection: accuracy against rendered ground truth, canonical order, bounded failure, bad input."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from tests.synthetic_board import render_view, true_corners
from vantage.core.board import Board
from vantage.core.detection import (
    _candidates,
    canonical_order,
    decode_image,
    detect_bytes,
    detect_corners,
    detect_file,
    subpix_half_window,
)
from vantage.errors import InvalidInputError

K = np.array([[1100.0, 0, 639.5], [0, 1100.0, 479.5], [0, 0, 1]])
SIZE = (1280, 960)
BOARD = Board(9, 6, 20.0)  # cols + rows odd: the colour rule applies


def _pose(inplane: float, tilt=(0.25, -0.2), centre_mm=(0.0, 0.0, 650.0), board: Board = BOARD):
    """rvec, tvec (mm) of a board rotated `inplane` rad about its own normal, centred at `centre_mm` (camera)."""
    R = cv2.Rodrigues(np.array([tilt[0], tilt[1], 0.0]))[0] @ cv2.Rodrigues(np.array([0, 0, inplane]))[0]
    t = np.asarray(centre_mm) - R @ board.centre_board()
    return cv2.Rodrigues(R)[0].ravel(), t


def _err_px(a, b) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(a) - np.asarray(b)) ** 2, axis=1))))


def test_rendered_board_corners_match_truth() -> None:
    rvec, tvec = _pose(0.3)
    img = render_view(BOARD, K, rvec, tvec, SIZE, noise_sigma=2.0, seed=1)
    det = detect_corners(img, BOARD, name="synthetic")
    assert det.found and det.detector == "classic" and det.reason is None
    assert _err_px(det.corners_px, true_corners(BOARD, K, rvec, tvec)) < 0.15
    sb = detect_corners(img, BOARD, detector="sb")
    assert sb.found and sb.detector == "sb"
    assert _err_px(sb.corners_px, true_corners(BOARD, K, rvec, tvec)) < 0.15


@pytest.mark.parametrize("inplane_deg", [0, 45, 85, 95, 135, 180, 225, 270, 315])
def test_colour_rule_labels_the_physical_corners_at_any_inplane_angle(inplane_deg: float) -> None:
    # Near 90° the board x axis is vertical in the image: an image-based rule would flip there.
    rvec, tvec = _pose(np.radians(inplane_deg))
    det = detect_corners(render_view(BOARD, K, rvec, tvec, SIZE, noise_sigma=2.0, seed=2), BOARD)
    assert det.found and det.order_rule == "colour"
    assert _err_px(det.corners_px, true_corners(BOARD, K, rvec, tvec)) < 1.0  # a wrong label is ≥ 1 square off


def test_image_rotated_180_keeps_physical_corners_and_flips_delta_y_as_physics_says() -> None:
    rvec, tvec = _pose(0.2)
    img = render_view(BOARD, K, rvec, tvec, SIZE, noise_sigma=2.0, seed=3)
    a = detect_corners(img, BOARD)
    b = detect_corners(np.ascontiguousarray(img[::-1, ::-1]), BOARD)
    w, h = SIZE
    mapped = np.column_stack([w - 1 - a.corners_px[:, 0], h - 1 - a.corners_px[:, 1]])
    assert _err_px(b.corners_px, mapped) < 0.05  # same physical corner at every index
    # The rotated image is a camera rolled by 180°: camera y flips, so Δy of the same corners flips.
    from vantage.core.board import delta_y, labelled_corners_cam

    def dy(corners):
        ok, rv, tv = cv2.solvePnP(BOARD.object_points(), corners, K, None)
        return float(delta_y(labelled_corners_cam(BOARD, rv.ravel(), tv.ravel()))[0])

    assert dy(a.corners_px) == pytest.approx(-dy(b.corners_px), abs=0.5)
    assert abs(dy(a.corners_px)) > 10


def test_symmetric_board_uses_the_image_rule_and_keeps_delta_y_on_a_180_turn() -> None:
    board = Board(8, 6, 20.0)  # cols + rows even: a half turn maps the printed pattern onto itself
    rvec, tvec = _pose(0.2, board=board)
    img = render_view(board, K, rvec, tvec, SIZE, noise_sigma=2.0, seed=4)
    a = detect_corners(img, board)
    b = detect_corners(np.ascontiguousarray(img[::-1, ::-1]), board)
    assert a.order_rule == b.order_rule == "image"
    w, h = SIZE
    mapped = np.column_stack([w - 1 - a.corners_px[::-1, 0], h - 1 - a.corners_px[::-1, 1]])
    assert _err_px(b.corners_px, mapped) < 0.05  # labels follow the image: same image place, same label


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_square_board_quarter_turns_give_a_proper_grid_with_x_towards_plus_u(k: int) -> None:
    board = Board(7, 7, 20.0)
    rvec, tvec = _pose(0.35, board=board)
    img = np.ascontiguousarray(np.rot90(render_view(board, K, rvec, tvec, SIZE, noise_sigma=2.0, seed=5), k))
    h, w = img.shape
    Kr = np.array([[1100.0, 0, (w - 1) / 2], [0, 1100.0, (h - 1) / 2], [0, 0, 1]])
    det = detect_corners(img, board)
    assert det.found and det.order_rule == "image"
    g = det.corners_px.reshape(7, 7, 2)
    x_axis = (g[:, -1] - g[:, 0]).mean(axis=0)
    assert x_axis[0] / np.linalg.norm(x_axis) > np.cos(np.radians(45))
    ok, rv, tv = cv2.solvePnP(board.object_points(), det.corners_px, Kr, None)
    assert cv2.Rodrigues(rv)[0][2, 2] > 0  # board z away from the camera: never a mirrored grid
    for cand in _candidates(g, board) + [g[::-1], g.transpose(1, 0, 2)]:  # every re-ordering, mirrors too
        again, _, _ = canonical_order(np.ascontiguousarray(cand).reshape(-1, 2), board)
        assert np.array_equal(again, det.corners_px)


def test_partly_out_of_frame_view_fails_fast_and_a_framed_one_is_found() -> None:
    board = Board(11, 8, 20.0)
    rvec = np.array([0.2, -0.3, 0.1])
    partial = render_view(board, K, rvec, np.array([200.0, -70, 600]), SIZE, noise_sigma=2, seed=6)
    det = detect_corners(partial, board, name="partial")
    assert not det.found and det.reason == "not_found" and "partial" in det.message
    # Bounded by construction, not by a clock: the probe sees the cut and the full-resolution SB passes
    # (seconds to fail here with EXHAUSTIVE) and the adaptive classic search (≈ 5 s) never run.
    assert "cut by the image's" in det.message and "SB (exhaustive" not in det.message and "adaptive" not in det.message
    framed = render_view(board, K, rvec, np.array([50.0, -70, 600]), SIZE, noise_sigma=2, seed=6)
    assert detect_corners(framed, board).found


def test_float32_average_refines_better_than_one_frame() -> None:
    rvec, tvec = _pose(0.1)
    truth = true_corners(BOARD, K, rvec, tvec)
    frames = [render_view(BOARD, K, rvec, tvec, SIZE, noise_sigma=12.0, seed=s).astype(np.float32) for s in range(16)]
    one = detect_corners(frames[0].astype(np.uint8), BOARD)
    avg = detect_corners(np.mean(frames, axis=0, dtype=np.float32), BOARD)
    assert one.found and avg.found
    assert _err_px(avg.corners_px, truth) < _err_px(one.corners_px, truth)


def test_subpix_window_follows_square_size() -> None:
    assert subpix_half_window(12) == 4 and subpix_half_window(100) == 11 and subpix_half_window(4) == 2
    rvec, tvec = _pose(0.2, centre_mm=(0, 0, 1700))  # ≈ 13 px squares
    img = render_view(BOARD, K, rvec, tvec, SIZE, noise_sigma=1.0, seed=7)
    truth = true_corners(BOARD, K, rvec, tvec)
    sized = detect_corners(img, BOARD)
    fixed = detect_corners(img, BOARD, half_window=11)
    assert sized.found and sized.square_px < 16
    assert _err_px(sized.corners_px, truth) < 0.2
    # A 23 px window on 13 px squares pulls corners onto their neighbours; the grid check refuses that.
    assert not fixed.found and fixed.reason == "inconsistent_grid"


def test_a_corner_a_square_away_is_flagged_and_repaired() -> None:
    from vantage.core.detection import _repair, grid_outliers, subpix_half_window

    rvec, tvec = _pose(0.3)
    img = render_view(BOARD, K, rvec, tvec, SIZE, noise_sigma=1.0, seed=11)
    good = detect_corners(img, BOARD)
    assert good.found and not grid_outliers(good.corners_px, BOARD, good.square_px).any()
    broken = good.corners_px.copy()
    broken[BOARD.cols + 3] += (0.7 * good.square_px, 0.2 * good.square_px)  # one interior corner off
    flags = grid_outliers(broken, BOARD, good.square_px)
    assert flags.sum() == 1 and flags[BOARD.cols + 3]
    fixed = _repair(broken, BOARD, good.square_px, img.astype(np.float32), subpix_half_window(good.square_px))
    assert fixed is not None
    assert _err_px(fixed, true_corners(BOARD, K, rvec, tvec)) < 0.2


def test_bytes_decode_and_bad_input_are_data() -> None:
    rvec, tvec = _pose(0.0)
    img = render_view(BOARD, K, rvec, tvec, SIZE, seed=8)
    for ext in (".png", ".jpg", ".tif"):
        ok, buf = cv2.imencode(ext, img)
        det = detect_bytes(buf.tobytes(), BOARD, name=f"view{ext}")
        assert det.found, ext
    ok, buf16 = cv2.imencode(".tif", img.astype(np.uint16) * 257)
    assert decode_image(buf16.tobytes()).dtype == np.float32
    with pytest.raises(InvalidInputError, match="notes.jpg: not an image"):
        decode_image(b"just some text", "notes.jpg")
    assert detect_bytes(b"", BOARD, name="empty.png").reason == "unreadable"
    assert detect_corners(np.full((40, 40), 128, np.uint8), BOARD).reason == "too_small"
    blank = detect_corners(np.full((960, 1280), 128, np.uint8), BOARD, name="blank")
    assert blank.reason == "not_found" and not blank.found
    with pytest.raises(InvalidInputError, match="NaN"):
        detect_corners(np.full((100, 100), np.nan, np.float32), BOARD)


def test_opencv_left_all_found_in_opencv_order() -> None:
    folder = shared_path("datasets", "opencv-left")
    board = Board(9, 6, 25.0)
    paths = sorted(folder.glob("left*.jpg"))
    assert len(paths) == 13
    for p in paths:
        det = detect_file(p, board)
        assert det.found and det.order_rule == "colour", p.name
        ok, raw = cv2.findChessboardCorners(cv2.imread(str(p), 0), (9, 6))
        assert ok
        # OpenCV's sample board has its dark corner square at OpenCV's first corner: same order
        assert np.abs(raw.reshape(-1, 2) - det.corners_px).max() < 2.0, p.name


def test_second_classic_pass_finds_what_the_halved_copy_misses_without_sb() -> None:
    """On the simulator's 1280×960 views the ≤ 800 px copy shrinks the squares below what the plain
    threshold resolves; the blurred full-size pass finds every whole view, so SB (≈ 0.1 s each) is not
    needed, and the corners are as accurate as ever (cornerSubPix runs on the unblurred image)."""
    from vantage.core import detection_chain as detection
    from vantage.core.simulate import Scenario, build_scene, geometry, render_view

    scene = build_scene(Scenario(), 4)
    whole = [v.i for v in scene.views[0] if not v.partial]
    first_pass_misses = 0
    for i in whole:
        image = render_view(scene, 0, i)
        first, levels = detection._halved(image, detection.CLASSIC_MAX_SIDE)
        first_pass_misses += detection._classic_pass(first, scene.board, levels) is None
        det = detect_corners(image, scene.board)
        assert det.found and det.detector == "classic", f"view {i}: {det.detector or det.message}"
        uv = geometry.project(scene.model, scene.views[0][i].cam_from_board, scene.board.object_points())
        err = min(_err_px(det.corners_px, uv), _err_px(det.corners_px[::-1], uv))
        assert err < 0.15, f"view {i}: corners {err:.3f} px from the truth"
    assert first_pass_misses > 0  # else this test no longer exercises the second pass
