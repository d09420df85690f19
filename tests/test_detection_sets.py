"""Every fully visible board of the real sets is found, by both detectors; a probe never rejects a whole board.

The real sets: opencv-left (left*.jpg and right*.jpg, 13 + 13 views of 640×480, 9x6 inner corners) and rwhe-kuka-2
(28 views of 1920×1200, 24x17 inner corners, 15 mm squares). The rendered class is the one a small-copy probe
used to reject: a board without a white margin (its outer squares run to the board's edge), strong barrel
distortion (k1 = −0.25), tilted, every inner corner ≥ 19 px inside a 640×480 image.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.detection import Detector, detect_corners, detect_file
from vantage.core.simulate.geometry import board_of, project
from vantage.core.simulate.render import render_image
from vantage.core.simulate.scenario import BoardSpec, RenderSpec

SETS: dict[str, tuple[str, tuple[str, ...], Board]] = {
    "opencv-left": ("opencv-left", ("left*.jpg", "right*.jpg"), Board(9, 6, 25.0)),
    "rwhe-kuka-2": ("rwhe-kuka-2", ("im_*.png",), Board(24, 17, 15.0)),
}
COUNTS = {"opencv-left": 26, "rwhe-kuka-2": 28}


def _views(name: str) -> list[Path]:
    folder, patterns, _ = SETS[name]
    root = shared_path("datasets", folder)
    return sorted(p for pattern in patterns for p in root.glob(pattern))


@pytest.mark.parametrize("name, detector", [
    ("opencv-left", "classic"),
    pytest.param("opencv-left", "sb", marks=pytest.mark.slow),
    pytest.param("rwhe-kuka-2", "classic", marks=pytest.mark.slow),
    pytest.param("rwhe-kuka-2", "sb", marks=pytest.mark.slow),
])
def test_every_view_of_the_real_sets_is_found(name: str, detector: Detector) -> None:
    paths = _views(name)
    assert len(paths) == COUNTS[name]
    board = SETS[name][2]
    missed = [d.message for d in (detect_file(p, board, detector=detector) for p in paths) if not d.found]
    assert missed == []


# --- the rendered class: margin-less board, strong barrel distortion, close to the border ---------------------

SPEC = BoardSpec(cols=12, rows=13, square_mm=20.0, margin_mm=0.0)
BOARD = board_of(SPEC)
MODEL = CameraModel(fx=420.0, fy=420.0, cx=319.5, cy=239.5, dist=np.array([-0.25, 0.05, 0.0, 0.0, 0.0]),
                    dist_model="k1k2p1p2k3", image_size=(640, 480))
RENDER = RenderSpec(background=0.2, blur_sigma_px=0.8)


def _cam_from_board(rvec: tuple[float, float, float], z_mm: float, shift_mm: tuple[float, float] = (0.0, 0.0),
                    ) -> np.ndarray:
    """4×4 cam_from_board (mm): the board centre at (shift, z_mm) in the camera frame, turned by `rvec` (rad)."""
    R = cv2.Rodrigues(np.array(rvec, dtype=np.float64))[0]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([*shift_mm, z_mm]) - R @ BOARD.object_points().mean(axis=0)
    return T


def _render(T: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(image, true corners (n, 2) px, the smallest distance of a true corner to the image border, px)."""
    truth = project(MODEL, T, BOARD.object_points())
    w, h = MODEL.image_size
    clearance = float(min(truth[:, 0].min(), truth[:, 1].min(), w - 1 - truth[:, 0].max(), h - 1 - truth[:, 1].max()))
    return render_image(MODEL, T, SPEC, RENDER, np.random.default_rng(seed)), truth, clearance


@pytest.mark.parametrize("detector", ["classic", "sb"])
@pytest.mark.parametrize("rvec, z_mm, shift_mm", [
    ((0.3, -0.7, 0.3), 340.0, (0.0, 10.0)),  # rejected as "cut by the top edge" before
    ((0.75, 0.0, 0.2), 320.0, (0.0, -10.0)),  # rejected as "cut by the top edge" before
    ((0.1, 0.75, -0.1), 330.0, (0.0, 0.0)),
])
def test_a_margin_less_distorted_board_near_the_border_is_found(rvec: tuple[float, float, float], z_mm: float,
                                                                shift_mm: tuple[float, float],
                                                                detector: Detector) -> None:
    img, truth, clearance = _render(_cam_from_board(rvec, z_mm, shift_mm), seed=2)
    assert clearance >= 19.0  # the class of the issue: every corner well inside the image
    det = detect_corners(img, BOARD, name="margin-less", detector=detector)
    assert det.found, det.message
    # each true corner has a detected one within a fraction of a pixel (the labels are not the point here)
    gap = np.linalg.norm(truth[:, None, :] - det.corners_px[None, :, :], axis=2).min(axis=1)
    assert gap.max() < 0.3


def test_a_margin_less_distorted_board_cut_by_the_border_is_rejected_fast() -> None:
    img, _, clearance = _render(_cam_from_board((-0.4, -0.6, -0.4), 300.0, (5.0, 5.0)), seed=3)
    assert clearance < 0  # corners past the bottom edge
    det = detect_corners(img, BOARD, name="cut")
    assert not det.found and det.reason == "not_found"
    assert "cut by the image's bottom edge" in det.message and "partly out of frame" in det.message
    assert "SB (" not in det.message  # decided by the fitted grid, no full-resolution SB pass


def test_the_fitted_grid_bends_like_the_lens() -> None:
    """A 6x6 part of the distorted board, fitted with one radial term, predicts the whole board's corners to
    under 2 px (a homography alone, which barrel distortion defeats, is ≈ 19 px off at the far corners)."""
    from vantage.core.frame_cut import fit_grid

    T = _cam_from_board((0.3, -0.5, 0.2), 330.0)
    truth = project(MODEL, T, BOARD.object_points()).reshape(BOARD.rows, BOARD.cols, 2)
    part = truth[2:8, 3:9]  # rows 2..7, columns 3..8
    model = fit_grid(part, MODEL.image_size)
    jj, ii = np.mgrid[0:BOARD.rows, 0:BOARD.cols]
    ij = np.column_stack([ii.ravel() - 3, jj.ravel() - 2]).astype(np.float64)
    curved = np.linalg.norm(model(ij) - truth.reshape(-1, 2), axis=1).max()
    H, _ = cv2.findHomography(np.column_stack([ii[2:8, 3:9].ravel() - 3, jj[2:8, 3:9].ravel() - 2]).astype(float),
                              part.reshape(-1, 2), 0)
    flat = np.linalg.norm(cv2.perspectiveTransform(ij.reshape(-1, 1, 2), H).reshape(-1, 2) - truth.reshape(-1, 2),
                          axis=1).max()
    assert curved < 2.0 and flat > 5 * curved, (curved, flat)  # measured: 0.85 px against 19 px
