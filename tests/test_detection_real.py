"""Detection on real images and on the cases the chain used to get wrong: boards only SB's accuracy
pass finds, boards cut by the image border (what the failure message says), boards declared with one
row or column too few, and corner labels close to flipping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from tests.synthetic_board import render_view
from vantage.core.board import Board
from vantage.core.detection import detect_corners, detect_file, read_image
from vantage.core.detection_chain import LATTICE_LABEL
from vantage.core.detection_notes import board_size_hint, low_margin_views, low_margin_warning
from vantage.core.junctions import grid_extension

K = np.array([[1100.0, 0, 639.5], [0, 1100.0, 479.5], [0, 0, 1]])
SIZE = (1280, 960)
BOARD = Board(9, 6, 25.0)


def _left(stems: tuple[str, ...] | None = None) -> list:
    paths = sorted(shared_path("datasets", "opencv-left").glob("left*.jpg"))
    return [p for p in paths if stems is None or p.stem in stems]


def test_a_blurred_whole_board_plain_opencv_finds_is_found() -> None:
    """left03 blurred by σ = 5 px: the classic passes and SB with NORMALIZE (the old fallback) and with
    EXHAUSTIVE all fail; OpenCV's default classic detector finds it, and so does SB's ACCURACY pass."""
    (path,) = _left(("left03",))
    img = cv2.GaussianBlur(read_image(path), (0, 0), 5)
    ok, _ = cv2.findChessboardCorners(img, BOARD.pattern_size)
    assert ok  # plain OpenCV finds it
    old, _ = cv2.findChessboardCornersSB(img, BOARD.pattern_size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    assert not old  # the old chain's last pass did not
    det = detect_corners(img, BOARD, name="left03-blurred")
    assert det.found and det.detector == "sb", det.message
    sharp = detect_file(path, BOARD)
    # same labels (a wrong one is a square, ≈ 36 px, off; a σ = 5 px blur moves a corner by ≈ 1 px)
    assert np.abs(det.corners_px - sharp.corners_px).max() < 3.0


def test_board_cut_by_the_border_fails_naming_what_was_tried_and_seen() -> None:
    board = Board(11, 8, 20.0)
    partial = render_view(board, K, np.array([0.2, -0.3, 0.1]), np.array([200.0, -70, 600]), SIZE,
                          noise_sigma=2, seed=6)
    det = detect_corners(partial, board, name="partial")
    assert not det.found and det.reason == "not_found"
    assert "classic" in det.message and "probe" in det.message
    assert "cut by the image's right edge" in det.message and "partly out of frame" in det.message
    assert "SB (exhaustive" not in det.message  # the expensive passes are skipped: nothing more to find
    assert det.grid_seen is not None and det.grid_seen[0] * det.grid_seen[1] < board.n_corners


def test_no_board_at_all_says_so() -> None:
    det = detect_corners(np.full((480, 640), 128, np.uint8), BOARD, name="grey")
    assert not det.found and "no chessboard grid of any size seen" in det.message
    assert "SB (exhaustive, accuracy)" in det.message  # everything was tried


def test_true_board_size_shows_no_extension_on_real_images() -> None:
    detections = [detect_file(p, BOARD) for p in _left()]
    assert all(d.found and d.extra_grid == (0, 0) for d in detections)
    assert board_size_hint(detections, BOARD) is None


@pytest.mark.parametrize("declared, missing", [  # 9x5: SB's exhaustive pass over every view, > 3 CPU-s
    ((8, 6), (1, 0)), pytest.param((9, 5), (0, 1), marks=pytest.mark.slow)])
def test_board_declared_one_short_is_named_with_its_likely_size(declared: tuple[int, int],
                                                                missing: tuple[int, int]) -> None:
    board = Board(*declared, 25.0)
    detections = [detect_file(p, board) for p in _left(("left01", "left02", "left05", "left07", "left12"))]
    for d in detections:  # a sub-grid that continues, or (SB finds no 9x5 in a 9x6) a larger grid seen
        assert (d.found and d.extra_grid == missing) or (not d.found and d.grid_seen in ((9, 6), (6, 9))), d
    hint = board_size_hint(detections, board)
    assert hint is not None and "likely has 9x6 inner corners" in hint and f"{declared[0]}x{declared[1]}" in hint


def test_grid_extension_counts_the_missing_rows_of_a_sub_grid() -> None:
    (path,) = _left(("left12",))
    img = read_image(path)
    det = detect_corners(img, BOARD)
    g = det.corners_px.reshape(6, 9, 2)
    assert grid_extension(g[1:5].reshape(-1, 2), Board(9, 4, 25.0), img) == (0, 2)
    assert grid_extension(g[:, 2:].reshape(-1, 2), Board(7, 6, 25.0), img) == (2, 0)


def test_square_board_near_the_45_degree_tie_is_listed() -> None:
    board = Board(7, 7, 20.0)

    def view(deg: float):
        R = cv2.Rodrigues(np.array([0.2, -0.15, 0.0]))[0] @ cv2.Rodrigues(np.array([0, 0, np.radians(deg)]))[0]
        t = np.array([0.0, 0.0, 600.0]) - R @ board.centre_board()
        img = render_view(board, K, cv2.Rodrigues(R)[0].ravel(), t, SIZE, noise_sigma=2.0, seed=7)
        return detect_corners(img, board, name=f"{deg:g}deg")

    near, far = view(43.0), view(10.0)
    assert near.order_rule == far.order_rule == "image"
    assert near.order_margin < 0.25 < far.order_margin
    assert [d.name for d in low_margin_views([far, near])] == ["43deg"]
    warning = low_margin_warning([far, near])
    assert warning is not None and "43deg" in warning and "10deg" not in warning and "flip" in warning


@pytest.mark.slow
def test_every_board_plain_opencv_finds_is_found() -> None:
    """On the 13 real views, sharp and degraded (blur, motion blur, noise), Vantage finds every board that
    OpenCV's default detector (`findChessboardCorners` with its default flags) finds."""
    rng = np.random.default_rng(1)
    missed, found_by_opencv = [], 0
    for path in _left():
        img = read_image(path)
        variants = {"sharp": img, "blur4": cv2.GaussianBlur(img, (0, 0), 4), "blur5": cv2.GaussianBlur(img, (0, 0), 5),
                    "motion17": cv2.filter2D(img, -1, np.ones((1, 17)) / 17),
                    "noise35": np.clip(img + rng.normal(0, 35, img.shape), 0, 255).astype(np.uint8)}
        for name, view in variants.items():
            if cv2.findChessboardCorners(view, BOARD.pattern_size)[0]:
                found_by_opencv += 1
                det = detect_corners(view, BOARD, name=f"{path.stem}-{name}")
                if not det.found:
                    missed.append(det.message)
    assert found_by_opencv >= 40  # else the degradations no longer test anything
    assert missed == []


def _left_x2(stem: str) -> np.ndarray:
    """A real view at twice its size (1280×960): where the probe has a smaller copy to try first."""
    (path,) = _left((stem,))
    return cv2.resize(read_image(path), None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)


def test_a_board_cut_by_the_border_is_rejected_by_the_small_probe() -> None:
    """A real board pushed a third of the frame out to the right: the ≤ 800 px copy's junction lattice, checked
    and grown at full resolution, ends at the right edge — no SB probe and no SB pass runs."""
    img = _left_x2("left08")
    h, w = img.shape
    shifted = cv2.warpAffine(img, np.float32([[1, 0, 0.35 * w], [0, 1, 0]]), (w, h), borderValue=128)
    det = detect_corners(shifted, BOARD, name="left08-shifted")
    assert not det.found and "cut by the image's right edge" in det.message, det.message
    assert LATTICE_LABEL in det.message and "SB" not in det.message, det.message
    assert det.grid_seen is not None and det.grid_seen[0] * det.grid_seen[1] < BOARD.n_corners


@pytest.mark.parametrize("stem", ["left06", "left09"])
def test_a_blurred_whole_board_at_1280_passes_both_probes_and_is_found_by_sb(stem: str) -> None:
    """Blurred by σ = 5 px at 1280×960 the classic passes fail; the small probe must not call the whole board
    cut, so SB still finds it, with the labels of the sharp view."""
    img = _left_x2(stem)
    det = detect_corners(cv2.GaussianBlur(img, (0, 0), 5), BOARD, name=f"{stem}-blurred")
    assert det.found and det.detector == "sb", det.message
    sharp = detect_corners(img, BOARD, name=stem)
    assert np.abs(det.corners_px - sharp.corners_px).max() < 3.0
