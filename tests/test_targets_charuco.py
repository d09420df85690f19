"""Calibration targets: ChArUco geometry against OpenCV's board, its detection against rendered truth
(OpenCV's own corners vs Vantage's masked re-refinement), and bad targets and images refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from vantage.core.board import Board
from vantage.core.simulate import build_scene, render_view, scenario_from_dict
from vantage.core.simulate.geometry import project
from vantage.core.targets import (
    AprilGrid,
    Charuco,
    detect,
    detect_charuco,
    kind_of,
    register_detector,
    target_from_fields,
    view_points,
)
from vantage.errors import InvalidInputError

BOARD = {"target": "charuco", "cols": 9, "rows": 6, "square_mm": 25, "marker_mm": 18, "dictionary": "DICT_4X4_50"}


def _scene(k1: float = -0.1, seed: int = 1, **board: object):
    sc = scenario_from_dict({"board": {**BOARD, **board}, "camera": {"dist": [k1, 0.05, 0, 0, 0]},
                             "rail": {"locations": 1}, "path": {"stops": 5}})
    return build_scene(sc, seed)


@pytest.fixture(scope="module")
def strong():
    """Five rendered ChArUco views under strong barrel distortion (k1 = −0.35), default render noise."""
    scene = _scene(k1=-0.35)
    return scene, [render_view(scene, 0, v.i) for v in scene.views[0]]


def _rms(obs, scene, view) -> float:
    truth = project(scene.model, view.cam_from_board, scene.board.object_points())
    e = obs.corners_px - truth[obs.ids]
    return float(np.sqrt((e ** 2).sum(axis=1).mean()))


def test_object_points_and_ids_are_opencvs_board_moved_to_the_first_inner_corner() -> None:
    b = Charuco(cols=5, rows=4, square_mm=15.0, marker_mm=11.0, dictionary="DICT_4X4_50")
    np.testing.assert_allclose(b.cv_board().getChessboardCorners() - [15.0, 15.0, 0.0], b.object_points())
    np.testing.assert_allclose(b.labelled_corners_board()[0], [0, 0, 0])  # p1 is corner id 0
    assert kind_of(b) == "charuco" and kind_of(Board(5, 4, 15.0)) == "chessboard"


def test_aprilgrid_points_are_the_tag_corners_with_kalibr_spacing() -> None:
    g = AprilGrid.of(6, 6, 88.0, 0.3)
    assert (g.cols, g.rows) == (12, 12)
    np.testing.assert_allclose(g.object_points()[:4, 0], [0.0, 88.0, 114.4, 202.4])
    assert g.width_mm == pytest.approx(6 * 88 + 5 * 0.3 * 88)


def test_refined_corners_meet_the_truth_where_opencvs_drift(strong) -> None:
    """Vantage's refinement ≤ 0.05 px RMS on every view; OpenCV's own corners are worse on the same views
    (measured: raw 0.05–0.27 px, refined 0.028–0.051 px at k1 = −0.35; ≈ 0.03 px at k1 = −0.1)."""
    scene, images = strong
    raw, refined = [], []
    for view, img in zip(scene.views[0], images, strict=True):
        r, o = detect_charuco(img, scene.board, refine=False), detect_charuco(img, scene.board)
        assert o.found and r.found, o.message
        np.testing.assert_array_equal(o.ids, r.ids)
        raw.append(_rms(r, scene, view))
        refined.append(_rms(o, scene, view))
    all_refined = float(np.sqrt(np.mean(np.square(refined))))
    all_raw = float(np.sqrt(np.mean(np.square(raw))))
    assert all_refined <= 0.05, refined
    assert all_refined < 0.7 * all_raw, (raw, refined)


def test_partial_view_keeps_its_true_corners_and_their_object_points() -> None:
    scene = build_scene(scenario_from_dict({"board": BOARD, "rail": {"locations": 1}, "path": {"stops": 4},
                                            "render": {"partial_fraction": 0.5}}), 3)
    partial = [v for v in scene.views[0] if v.partial]
    assert partial
    for view in partial:
        o = detect_charuco(render_view(scene, 0, view.i), scene.board)
        if not o.found:
            assert "at least 6" in o.message or "one line" in o.message
            continue
        assert len(o.ids) < scene.board.n_corners
        assert _rms(o, scene, view) < 0.1
        px, obj = view_points(scene.board, o.as_detection(scene.board).corners_px)
        np.testing.assert_allclose(obj, scene.board.object_points()[o.ids])
        np.testing.assert_allclose(px, o.corners_px)


def test_a_square_board_is_labelled_by_its_markers_not_the_image() -> None:
    """Square ChArUco, board turned 90° in the image: id 0 (p1) is still the same printed corner."""
    scene = _scene(cols=7, rows=7, seed=2)
    view = scene.views[0][0]
    turn = np.eye(4)
    turn[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    c = scene.board.object_points()[:, :2].mean(axis=0)
    turn[:3, 3] = [c[0] + c[1], c[1] - c[0], 0.0]  # about the board centre
    view.cam_from_board = view.cam_from_board @ turn
    o = detect_charuco(render_view(scene, 0, view.i), scene.board)
    assert o.found and 0 in o.ids
    assert _rms(o, scene, view) < 0.1


@pytest.mark.parametrize(("fields", "field", "found"), [
    ({"type": "charuco_v2"}, "board.type", "charuco_v2"),
    ({"type": "charuco", "dictionary": "DICT_9X9_1", "marker_mm": 11}, "board.dictionary", "DICT_9X9_1"),
    ({"type": "charuco", "dictionary": "DICT_4X4_50", "marker_mm": 16}, "board.marker_mm", "16"),
    ({"type": "charuco", "dictionary": "DICT_4X4_50"}, "board.marker_mm", "missing"),
    ({"type": "charuco", "cols": 11, "rows": 8, "dictionary": "DICT_4X4_50", "marker_mm": 11}, "board.dictionary",
     "holds 50"),
    ({"type": "chessboard", "marker_mm": 11}, "board.marker_mm", "11"),
    ({"type": "charuco", "dictionary": "DICT_4X4_50", "marker_mm": "eleven"}, "board.marker_mm", "'eleven'"),
    ({"type": "charuco", "dictionary": "DICT_4X4_50", "marker_mm": 11, "legacy_pattern": "yes"},
     "board.legacy_pattern", "'yes'"),
    ({"type": "charuco", "dictionary": "DICT_4X4_50", "marker_mm": 11, "first_marker": -1}, "board.first_marker",
     "-1"),
    ({"type": "charuco", "dictionary": "DICT_4X4_50", "marker_mm": 11, "first_marker": 1.5}, "board.first_marker",
     "1.5"),
])
def test_bad_target_fields_are_named(fields: dict, field: str, found: str) -> None:
    with pytest.raises(InvalidInputError) as exc:
        target_from_fields({"cols": 5, "rows": 4, "square_mm": 15.0, **fields})
    assert field in str(exc.value) and found in str(exc.value)


def test_markers_of_another_dictionary_are_named(strong) -> None:
    scene, images = strong
    other = Charuco(cols=9, rows=6, square_mm=25, marker_mm=18, dictionary="DICT_6X6_250")
    o = detect_charuco(images[0], other)
    assert not o.found and "DICT_6X6_250" in o.message and "DICT_4X4" in o.message


def test_ids_outside_the_declared_board_are_named(strong) -> None:
    scene, images = strong
    shifted = Charuco(cols=9, rows=6, square_mm=25, marker_mm=18, dictionary="DICT_4X4_100", first_marker=50)
    o = detect_charuco(images[0], shifted)
    assert not o.found and "not on the declared board" in o.message and "50…" in o.message


def test_legacy_pattern_mismatch_says_which_flag_finds_the_corners() -> None:
    scene = _scene(rows=5, legacy_pattern=True)  # 7 square rows is odd: use an even count (rows + 1 = 6)
    img = render_view(scene, 0, scene.views[0][0].i)
    modern = Charuco(cols=9, rows=5, square_mm=25, marker_mm=18, dictionary="DICT_4X4_50")
    o = detect_charuco(img, modern)
    assert not o.found and "legacy_pattern true" in o.message
    assert detect_charuco(img, scene.board).found


def test_detectors_register_once_and_dispatch_by_kind(strong) -> None:
    scene, images = strong
    with pytest.raises(ValueError, match="registered already"):
        register_detector("charuco", lambda image, target, name: detect_charuco(image, target, name=name))
    assert detect(images[0], scene.board, name="a").found
    with pytest.raises(InvalidInputError, match="board.type: no detector for 'aprilgrid'"):
        detect(images[0], AprilGrid.of(2, 2, 20.0, 0.3))


def test_a_cut_charuco_burst_feeds_both_studies_by_corner_id(tmp_path) -> None:
    """A burst of 4 frames at a stop whose ChArUco board is cut by the border: each N-average keeps the corners
    it shows by id, so the averaging and the filter studies use that stop (they refused it before: a frame
    counted only with every corner seen). The scatter is over the ids every group shows, and small."""
    import cv2

    from vantage.core.filters import FilterSpec
    from vantage.core.simulate import render_burst_frame
    from vantage.services import analysis

    sc = scenario_from_dict({"board": BOARD, "camera": {"dist": [-0.1, 0.05, 0, 0, 0]}, "rail": {"locations": 1},
                             "path": {"stops": 4}, "burst": {"frames": 4},
                             "render": {"partial_fraction": 0.5}})
    scene = build_scene(sc, 3)
    bursts: dict[str, list] = {}
    for view in scene.views[0]:
        if not view.partial:
            continue
        paths = []
        for f in range(4):
            p = tmp_path / f"{view.i}-{f}.png"
            cv2.imwrite(str(p), render_burst_frame(scene, 0, view.i, f))
            paths.append(p)
        o = detect_charuco(cv2.imread(str(paths[0]), cv2.IMREAD_GRAYSCALE), scene.board)
        if o.found and 6 <= len(o.ids) < scene.board.n_corners:
            bursts[str(view.i)] = paths
    assert bursts  # else the scene no longer has a usable cut view
    study = analysis.averaging_study(scene.board, scene.model, bursts, None, levels=(1, 2))
    for level in study.levels:
        assert level.detected == sum(4 // level.n_frames for _ in bursts), level
        assert level.corner_scatter_px is not None and 0 < level.corner_scatter_px < 0.2, level
        assert level.reproj_rms_px is not None and level.reproj_rms_px < 0.5, level
    filt = analysis.filter_study(scene.board, scene.model, bursts, None, candidates=(FilterSpec("mean", 2),))
    (row,) = filt.results
    assert row.detected == 2 * len(bursts) and row.corner_scatter_px is not None, row
    assert row.corner_shift_px is not None and np.isfinite(row.corner_shift_px) and row.corner_shift_px < 0.2, row
