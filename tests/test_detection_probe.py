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
from vantage.core.junctions import square_px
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
    # rejected before any SB probe (the junction lattice shows the cut; SB on that region, its RNG seeded,
    # finds a 4x7 part there that does not show it)
    det = detect_corners(img, board, name="cut")
    assert not det.found and "partly out of frame" in det.message and "SB" not in det.message, det.message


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


# --- the junction lattice: the cheapest proof of a cut ---------------------------------------------------------

def test_the_robust_fit_reaches_least_squares_soft_l1_minimum() -> None:
    """`frame_cut.robust_fit` (its own Levenberg–Marquardt) against scipy's `least_squares(loss="soft_l1")` on a
    curved 5x7 grid with noise and one point half a square off: the same model to 1e-3 px, past the part too."""
    from scipy.optimize import least_squares

    from vantage.core.frame_cut import FIT_LOSS_SCALE_PX, fit_grid

    rng = np.random.default_rng(3)
    p_true = np.array([41.0, 6.0, 420.0, -4.0, 39.0, 300.0, 4e-4, -6e-4, -0.2])
    centre, scale = np.array([639.5, 479.5]), 800.0
    jj, ii = np.mgrid[0:5, 0:7]
    ij = np.column_stack([ii.ravel(), jj.ravel()]).astype(np.float64)
    uv = _project(p_true, ij, centre, scale) + rng.normal(0, 0.05, (35, 2))
    uv[17] += (20.0, -8.0)  # half a square off
    model = fit_grid(uv.reshape(5, 7, 2), (1280, 960))
    x0 = np.append(p_true[:8] * (1 + 1e-3), 0.0)
    ref = least_squares(lambda p: (_project(p, ij, centre, scale) - uv).ravel(), x0,
                        jac=lambda p: _jacobian(p, ij, centre, scale), x_scale="jac", loss="soft_l1",
                        f_scale=FIT_LOSS_SCALE_PX, xtol=1e-14, ftol=1e-14, gtol=1e-14)
    far = np.column_stack([np.repeat(np.arange(-3.0, 10.0), 11), np.tile(np.arange(-3.0, 8.0), 13)])
    assert np.abs(model(far) - _project(ref.x, far, centre, scale)).max() < 1e-3
    # and robust: the point half a square off moves the fit of the others by a small fraction of a px
    assert np.abs(model(ij) - _project(p_true, ij, centre, scale)).max() < 0.1


@pytest.fixture(scope="module")
def bench_scene():
    """Benchmark 8's scene (1280×960, 16 stops along a line, a quarter of them pushed partly out of frame)."""
    d = with_overrides(Scenario(), locations=1, stops=16, path="linear").to_dict()
    d["render"]["partial_fraction"] = 0.25
    return build_scene(scenario_from_dict(d), 4)


def test_every_cut_view_of_benchmark_8_is_rejected_by_the_junction_lattice_alone(bench_scene) -> None:
    """Each of the four cut views: the lattice of the ≤ 800 px copy, checked and grown at full resolution,
    shows the cut — no SB probe and no SB pass runs; the part it names is made of the view's true corners."""
    scene = bench_scene
    cut_views = [v for v in scene.views[0] if v.partial]
    assert len(cut_views) == 4
    for view in cut_views:
        img = render_view(scene, 0, view.i)
        det = detect_corners(img, scene.board, name=f"cut-{view.i}")
        assert not det.found and "partly out of frame" in det.message, det.message
        assert chain.LATTICE_LABEL in det.message and "SB" not in det.message, det.message
        # shown cut from the textured region at the border before the second classic pass (10–20 ms to fail)
        assert f"blurred ≤ {chain.CLASSIC_SECOND_MAX_SIDE} px" not in det.message, det.message
        small, levels = chain._halved(img, chain.CLASSIC_MAX_SIDE)
        lattice = (chain.junction_lattice(small) + 0.5) * 2**levels - 0.5
        truth = project(scene.model, view.cam_from_board, scene.board.object_points())
        gap = np.linalg.norm(lattice.reshape(-1, 1, 2) - truth[None], axis=2).min(axis=1)
        # every lattice point a true corner: to the ≤ 800 px copy's pixel, far less than a quarter of a square
        assert gap.max() < 0.25 * square_px(truth.reshape(scene.board.rows, scene.board.cols, 2))


def test_a_whole_view_shows_no_cut_and_its_lattice_is_the_whole_board(bench_scene) -> None:
    """A whole view of the same scene: the lattice is the full 11x8 board (every true corner) and shows no cut."""
    scene = bench_scene
    view = next(v for v in scene.views[0] if not v.partial)
    img = render_view(scene, 0, view.i)
    small, levels = chain._halved(img, chain.CLASSIC_MAX_SIDE)
    lattice = chain.junction_lattice(small)
    assert lattice is not None and sorted(lattice.shape[:2]) == sorted(scene.board.pattern_size[::-1])
    truth = project(scene.model, view.cam_from_board, scene.board.object_points())
    full = (lattice.reshape(-1, 2) + 0.5) * 2**levels - 0.5
    gap = np.linalg.norm(full[:, None] - truth[None], axis=2).min(axis=0)
    assert gap.max() < 0.25 * square_px(truth.reshape(scene.board.rows, scene.board.cols, 2))
    assert chain._lattice_probe(img, scene.board) == (None, ())


def test_a_whole_board_whose_texture_reaches_the_border_is_found_with_the_same_corners(bench_scene) -> None:
    """A whole view of the scene whose first classic pass fails, moved 410 px left (the background's own right
    strip fills the gap): its outer squares reach the image border, its leftmost corner 23 px inside. The
    lattice of its textured region runs before the second pass and shows no cut; the board is found, every
    corner where the unmoved view's is, moved."""
    scene = bench_scene
    img = render_view(scene, 0, 3)
    shift = 410
    moved = np.ascontiguousarray(np.hstack([img[:, shift:], img[:, img.shape[1] - shift:]]))
    first, levels = chain._halved(moved, chain.CLASSIC_MAX_SIDE)
    box = chain._region_at_border(first)
    assert box is not None and box[0] == 0
    assert chain._classic_pass(first, scene.board, levels) is None  # so the region's lattice runs first
    assert chain._lattice_probe(moved, scene.board, first, box) == (None, ())
    det, ref = detect_corners(moved, scene.board), detect_corners(img, scene.board)
    assert det.found and ref.found and det.detector == "classic", det.message
    np.testing.assert_allclose(det.corners_px, ref.corners_px - [shift, 0], atol=1e-3)
    assert det.corners_px[:, 0].min() < 25


def test_a_probe_part_with_a_point_off_the_image_is_no_evidence(bench_scene) -> None:
    """SB on a halved copy can place an edge corner just off the image (opencv-left03 doubled and moved a third
    of the frame down: cornerSubPix raised "initial corner is outside the image" and the detection with it).
    Such a part proves nothing: `_cut_of` says () and the chain goes on."""
    scene = bench_scene
    view = next(v for v in scene.views[0] if v.partial)
    img = render_view(scene, 0, view.i)
    small, levels = chain._halved(img, chain.CLASSIC_MAX_SIDE)
    part = (chain.junction_lattice(small) + 0.5) * 2**levels - 0.5
    assert chain._cut_of(part, img, scene.board) != ()  # as found: the cut is shown
    left = np.unravel_index(np.argmin(part[..., 0]), part.shape[:2])
    part[left + (0,)] = -0.4  # the leftmost point half a pixel off the image
    assert chain._cut_of(part, img, scene.board) == ()


def test_the_cut_test_blurs_only_round_what_it_looks_at_and_decides_the_same(bench_scene) -> None:
    """`frame_cut.BlurredRegions`: for each cut view of benchmark 8, the cut test with the image blurred only
    round the points it can sample names the same edges as with the whole image blurred; the region holds the
    whole-image blur's values (to float32 rounding) and is a small share of the image."""
    from vantage.core.frame_cut import BlurredRegions, cut_edges
    from vantage.core.junctions import junction_blur_px

    scene = bench_scene
    for view in (v for v in scene.views[0] if v.partial):
        img = render_view(scene, 0, view.i)
        small, levels = chain._halved(img, chain.CLASSIC_MAX_SIDE)
        part = (chain.junction_lattice(small) + 0.5) * 2**levels - 0.5
        sigma = junction_blur_px(part)
        full = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma)
        regions = BlurredRegions(img, sigma)
        edges = cut_edges(part, img, scene.board.pattern_size, blurred=regions)
        assert edges and edges == cut_edges(part, img, scene.board.pattern_size, blurred=full)
        assert regions.done is not None
        x0, y0, x1, y1 = regions.done
        assert (x1 - x0) * (y1 - y0) < 0.25 * img.size
        np.testing.assert_allclose(regions.image[y0:y1, x0:x1], full[y0:y1, x0:x1], rtol=0, atol=1e-4)


def test_on_real_views_the_lattice_is_the_board_and_never_a_cut() -> None:
    """opencv-left's 26 views (640×480, cluttered, every board whole): no lattice is taken for a cut, and on
    nearly every view the lattice is the whole 9x6 board (each point within a quarter of a square of a detected
    corner); elsewhere it is a smaller pattern of the background."""
    folder = shared_path("datasets", "opencv-left")
    board = Board(9, 6, 25.0)
    whole = 0
    paths = sorted(folder.glob("left*.jpg")) + sorted(folder.glob("right*.jpg"))
    assert len(paths) == 26
    for path in paths:
        img = read_image(path)
        det = detect_corners(img, board, name=path.name)
        assert det.found and det.corners_px is not None, det.message
        lattice = chain.junction_lattice(img)
        assert chain._lattice_probe(img, board) == (None, ()), path.name
        if lattice is None:
            continue
        assert chain._cut_of(lattice, img, board) == (), path.name
        gap = np.linalg.norm(lattice.reshape(-1, 1, 2) - det.corners_px[None], axis=2).min(axis=1)
        whole += int(lattice.shape[0] * lattice.shape[1] == board.n_corners and gap.max() < 0.25 * det.square_px)
    assert whole >= 24


def test_sb_on_a_view_does_not_depend_on_the_calls_before_it(cut_view) -> None:
    """SB draws from OpenCV's random generator: unseeded, the same textured region gave a 4x7, 4x4 or 4x8 grid
    by the order of earlier SB calls. Seeded before every call (`_sb`), it gives one answer whatever ran before."""
    img, _, _ = cut_view
    small, _ = chain._halved(img, chain.CLASSIC_MAX_SIDE)
    x0, y0, x1, y1 = chain._board_roi(small)
    crop = np.ascontiguousarray(small[y0:y1, x0:x1])
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_LARGER
    answers = []
    for _ in range(4):
        grid = chain._sb(crop, (4, 4), flags)
        answers.append(None if grid is None else grid.round(3).tobytes())
        chain._sb(small, (3, 3), flags)  # another SB call in between, as the chain makes them
    assert answers[0] is not None and len(set(answers)) == 1
