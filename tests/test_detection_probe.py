"""The probe's speed-ups on views cut by the border: the fitted grid's analytic Jacobian against finite
differences, and the textured region the small probe searches first — it holds every visible corner of a
rendered cut board (which is then rejected from it), and on a cluttered real view it holds the board or is
not used."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from vantage.core import detection_chain as chain
from vantage.core.board import Board
from vantage.core.detection import detect_corners, read_image
from vantage.core.frame_cut import _jacobian, _project
from vantage.core.simulate import Scenario, build_scene, render_view, scenario_from_dict, with_overrides
from vantage.core.simulate.geometry import project


@pytest.mark.parametrize("k", [-0.3, 0.0, 0.2])
def test_the_grid_fits_jacobian_is_the_derivative_of_its_projection(k: float) -> None:
    """Grid indices past the part too (−3…12), as the growth predicts them; central differences, step 1e-6
    relative."""
    ij = np.random.default_rng(0).uniform(-3, 12, (30, 2))
    centre, scale = np.array([639.5, 479.5]), 800.0
    p = np.array([40.0, 3.0, 300.0, -2.0, 38.0, 200.0, 1e-3, -2e-3, k])
    numeric = np.empty((60, 9))
    for m in range(9):
        step = 1e-6 * max(abs(p[m]), 1e-3)
        hi, lo = p.copy(), p.copy()
        hi[m] += step
        lo[m] -= step
        numeric[:, m] = (_project(hi, ij, centre, scale) - _project(lo, ij, centre, scale)).ravel() / (2 * step)
    analytic = _jacobian(p, ij, centre, scale)
    assert np.isfinite(analytic).all()
    np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-6 * np.abs(numeric).max())


@pytest.fixture(scope="module")
def cut_view():
    """Benchmark 8's scene (1280×960, 16 stops along a line, a quarter of them pushed partly out of frame):
    its first cut view, with the true px of every corner."""
    d = with_overrides(Scenario(), locations=1, stops=16, path="linear").to_dict()
    d["render"]["partial_fraction"] = 0.25
    scene = build_scene(scenario_from_dict(d), 4)
    view = next(v for v in scene.views[0] if v.partial)
    truth = project(scene.model, view.cam_from_board, scene.board.object_points())
    return render_view(scene, 0, view.i), scene.board, truth


def test_the_textured_region_holds_every_visible_corner_of_a_cut_board(cut_view) -> None:
    img, board, truth = cut_view
    h, w = img.shape
    small, levels = chain._halved(img, chain.CLASSIC_MAX_SIDE)
    box = chain._board_roi(small)
    assert box is not None  # a board on a plain background: a region much smaller than the image
    x0, y0, x1, y1 = box
    assert (x1 - x0) * (y1 - y0) < 0.6 * small.shape[0] * small.shape[1]
    inside = (truth[:, 0] >= 0) & (truth[:, 0] <= w - 1) & (truth[:, 1] >= 0) & (truth[:, 1] <= h - 1)
    assert 0 < inside.sum() < board.n_corners
    uv = (truth[inside] + 0.5) / 2**levels - 0.5
    assert (uv[:, 0] >= x0).all() and (uv[:, 0] < x1).all() and (uv[:, 1] >= y0).all() and (uv[:, 1] < y1).all()
    # rejected from that region alone: its probe's part, checked and grown at full resolution, reaches the edge
    cuts = [chain._probe(img, board, chain.CLASSIC_MAX_SIDE, p, roi=True)[1]
            for p in chain.QUICK_PROBE_PATTERNS]
    assert any(cuts), cuts
    det = detect_corners(img, board, name="cut")
    assert not det.found and "partly out of frame" in det.message and "SB (" not in det.message, det.message
    assert "(SB, ≤ 1600 px)" not in det.message


def test_on_a_cluttered_real_view_the_region_holds_the_board_or_is_not_used() -> None:
    """opencv-left views at twice their size (a ≤ 800 px copy exists): where a region is returned it holds
    every detected corner, so the probe's first search never misses the board for want of the area."""
    folder = shared_path("datasets", "opencv-left")
    board = Board(9, 6, 25.0)
    for path in sorted(folder.glob("left0[1-6].jpg")):
        img = cv2.resize(read_image(path), None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
        det = detect_corners(img, board, name=path.name)
        assert det.found and det.corners_px is not None, det.message
        small, levels = chain._halved(img, chain.CLASSIC_MAX_SIDE)
        box = chain._board_roi(small)
        if box is None:
            continue
        uv = (det.corners_px + 0.5) / 2**levels - 0.5
        x0, y0, x1, y1 = box
        assert (uv[:, 0] >= x0).all() and (uv[:, 0] < x1).all() and (uv[:, 1] >= y0).all() and \
            (uv[:, 1] < y1).all(), (path.name, box)
