"""The simulator against its own ground truth, and OpenCV against the simulator (seeded, tolerances in px/mm)."""

from __future__ import annotations

import copy
import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from vantage.cli.main import cli
from vantage.core.simulate import (
    Scenario,
    build_scene,
    bursts,
    geometry,
    ground_truth,
    render_burst_frame,
    render_view,
    scenario_from_dict,
    simulate_session,
    with_overrides,
)
from vantage.core.simulate.scene import burst_pose
from vantage.errors import InvalidInputError

DEMO_SEED = 4
CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)


def small(**overrides: object) -> Scenario:
    """3 locations × 6 stops at 640×480 (same field of view as the default camera)."""
    return with_overrides(Scenario(), locations=3, stops=6, image_size=(640, 480), **overrides)


def detect(image: np.ndarray, scene) -> np.ndarray | None:
    """(n, 2) corners by findChessboardCorners + cornerSubPix, window a third of the smallest square, ordered
    like the board's object points (the 11×8 pattern is found in one of two orders)."""
    ok, c = cv2.findChessboardCorners(image, scene.board.pattern_size,
                                      cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    grid = c.reshape(scene.board.rows, scene.board.cols, 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
    win = int(max(2, min(10, round(0.4 * spacing))))
    return cv2.cornerSubPix(image, c, (win, win), (-1, -1), CRITERIA).reshape(-1, 2).astype(np.float64)


def truth_uv(scene, k: int, i: int) -> np.ndarray:
    return geometry.project(scene.model, scene.views[k][i].cam_from_board, scene.board.object_points())


def matched(found: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return found if np.linalg.norm(found - uv, axis=1).mean() <= np.linalg.norm(found[::-1] - uv, axis=1).mean() \
        else found[::-1]


@pytest.fixture(scope="module")
def demo_scene():
    return build_scene(Scenario(), DEMO_SEED)


@pytest.fixture(scope="module")
def demo_truth(demo_scene):
    """`ground_truth(demo_scene)`, computed once for the module (its burst model and balanced position cost
    ≈ 1.5 CPU-s); each test gets its own copy."""
    truth = ground_truth(demo_scene)
    return lambda: copy.deepcopy(truth)


@pytest.fixture(scope="module")
def demo_corners(demo_scene):
    """Detected corners of every default-scene image: {(k, i): (n, 2)} (None where not found)."""
    return {(k, i): detect(render_view(demo_scene, k, i), demo_scene)
            for k in range(len(demo_scene.labels)) for i in range(len(demo_scene.stop_ids))}


# --- determinism and layout -----------------------------------------------------------------------

def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow  # set-up > 3 CPU-s (the edit loop's budget); `make test` and CI run it
def test_same_seed_gives_identical_bytes_other_seed_differs(tmp_path: Path) -> None:
    scenario = with_overrides(Scenario(), locations=2, stops=3, image_size=(640, 480), burst=2)
    a = simulate_session(scenario, tmp_path / "a", seed=11, zip_output=True, workers=1)
    b = simulate_session(scenario, tmp_path / "b", seed=11, zip_output=True, workers=2)
    c = simulate_session(scenario, tmp_path / "c", seed=12, workers=1)
    files_a, files_b, files_c = _files(a.out_dir), _files(b.out_dir), _files(c.out_dir)
    assert sorted(files_a) == sorted(files_b) == sorted(files_c)
    assert "LOC2/bursts/03/001.png" in files_a and "LOC1/01.png" in files_a
    assert files_a == files_b  # a pool of 2 writes what a loop writes
    assert a.zip_path.read_bytes() == b.zip_path.read_bytes()
    pngs = [name for name in files_a if name.endswith(".png")]
    assert all(files_a[n] != files_c[n] for n in pngs)


@pytest.fixture(scope="module")
def small_session(tmp_path_factory: pytest.TempPathFactory):
    """`small()` simulated once for the module (seed 1): tests only read its folder and ground truth."""
    return simulate_session(small(), tmp_path_factory.mktemp("small") / "s", seed=1)


def test_session_folder_follows_the_import_layout(small_session) -> None:
    gt = small_session
    session = json.loads((gt.out_dir / "session.json").read_text())
    assert session["format"] == "vantage-session/1"
    assert session["board"] == {"cols": 11, "rows": 8, "square_mm": 15.0, "pairing": "x_edges", "use_outline": False,
                                "outline_width_mm": 180.0, "outline_height_mm": 135.0}
    assert [loc["label"] for loc in session["locations"]] == ["LOC1", "LOC2", "LOC3"]
    assert [loc["reference"] for loc in session["locations"]] == [True, False, False]
    image = cv2.imread(str(gt.out_dir / "LOC3" / "06.png"), cv2.IMREAD_UNCHANGED)
    assert image.dtype == np.uint8 and image.shape == (480, 640)
    truth = json.loads((gt.out_dir / "ground_truth.json").read_text())
    assert truth["intrinsics"]["image_size"] == [640, 480] and len(truth["locations"][2]["views"]) == 6


# --- geometry ------------------------------------------------------------------------------------

def test_delta_y_reproduces_the_design_check() -> None:
    """DESIGN.md 'What ΔY measures': 150×105 mm, camera 1.5 m away, 0.55 m above, rail ±1 m, no tilts."""
    s = scenario_from_dict({"rail": {"start_mm": [-1000, -1500, 550], "length_mm": 2000, "locations": 5},
                            "path": {"tilt_min_deg": 0, "tilt_max_deg": 0}})
    board = geometry.board_of(s.board)
    assert (board.width_mm, board.height_mm) == (150.0, 105.0)
    boards = geometry.world_from_boards(board, s.path, np.zeros((s.path.stops, 2)))
    means = [geometry.location_delta_y(board, geometry.invert(geometry.world_from_cam_at(s.rail, d)), boards).mean()
             for d in geometry.rail_distances(s.rail)]
    np.testing.assert_allclose(means, [48.6, 31.2, 0.0, -31.2, -48.6], atol=0.051)  # the brief rounds to 0.1 mm


def test_camera_at_path_height_gives_zero_delta_y() -> None:
    s = scenario_from_dict({"rail": {"start_mm": [-1000, -1500, 0], "aim_point_mm": [0, 0, 0]},
                            "path": {"tilt_min_deg": 0, "tilt_max_deg": 0, "base_pitch_deg": 0}})
    board = geometry.board_of(s.board)
    boards = geometry.world_from_boards(board, s.path, np.zeros((s.path.stops, 2)))
    dy = geometry.location_delta_y(board, geometry.invert(geometry.world_from_cam_at(s.rail, 300.0)), boards)
    assert np.abs(dy).max() < 1e-9


def test_tilts_keep_the_board_x_axis_horizontal_and_vary(demo_scene) -> None:
    x_world = np.array([T[:3, 0] for T in demo_scene.world_from_board])
    assert np.abs(x_world[:, 2]).max() < 1e-12
    tilts_deg = np.degrees(np.linalg.norm(demo_scene.tilts_rad / [1.0, 0.6], axis=1))
    assert tilts_deg.min() >= 25 - 1e-9 and tilts_deg.max() <= 45 + 1e-9
    normals = np.array([T[:3, 2] for T in demo_scene.world_from_board])
    angles = np.degrees(np.arccos(np.clip(normals @ normals.T, -1, 1)))
    assert angles[np.triu_indices(len(normals), 1)].min() > 5  # no two board planes near parallel


def test_balanced_position_lies_inside_the_default_rail(demo_scene, demo_truth) -> None:
    truth = demo_truth()
    d0 = truth["balanced_position"]["d_mm"]
    assert d0 is not None and 0 < d0 < demo_scene.d_mm[-1]
    delta_y = [loc["delta_y_sum_mm"] for loc in truth["locations"]]
    assert delta_y[0] > 0 > delta_y[-1]
    at_d0 = geometry.delta_y_sum_at(demo_scene.board, demo_scene.scenario.rail, demo_scene.world_from_board, d0)
    assert abs(at_d0) < 1e-6
    # sum = Σ Δy over views and mean = sum / n, from vantage.core.board
    assert truth["locations"][0]["delta_y_mean_mm"] == pytest.approx(delta_y[0] / len(demo_scene.stop_ids))


def test_every_default_view_keeps_the_board_in_frame_with_margin(demo_scene) -> None:
    margin = demo_scene.scenario.render.frame_margin_px
    for row in demo_scene.views:
        for v in row:
            assert geometry.frame_clearance_px(demo_scene.model, v.cam_from_board, demo_scene.scenario.board) >= margin
            assert not v.partial and v.corners_in_frame == demo_scene.board.n_corners


def test_board_out_of_frame_is_an_error_naming_the_stop() -> None:
    s = scenario_from_dict({"path": {"start_mm": [-900, 0, 0], "end_mm": [900, 0, 0]}})
    with pytest.raises(InvalidInputError, match=r"LOC\d stop '\d\d'.*px from the image border"):
        build_scene(s, 1)


def test_partial_fraction_pushes_that_fraction_of_views_partly_out() -> None:
    s = with_overrides(scenario_from_dict({"render": {"partial_fraction": 0.5}}), locations=3, stops=6,
                       image_size=(640, 480))
    scene = build_scene(s, 3)
    n = scene.board.n_corners
    w, h = scene.model.image_size
    for k, row in enumerate(scene.views):
        assert sum(v.partial for v in row) == 3
        for v in row:
            uv = truth_uv(scene, k, v.i)
            inside = ((uv >= 0) & (uv <= [w - 1, h - 1])).all(axis=1).sum()
            assert inside == v.corners_in_frame
            assert (0 < inside < n) if v.partial else (inside == n)
    image = render_view(scene, 0, next(v.i for v in scene.views[0] if v.partial))
    assert cv2.findChessboardCornersSB(image, scene.board.pattern_size)[0] is False


def test_linear_stops_are_collinear_pickplace_are_not() -> None:
    for kind, expect_collinear in (("linear", True), ("pickplace", False)):
        scene = build_scene(with_overrides(Scenario(), path=kind), 2)
        centres = np.array([T[:3, :3] @ scene.board.centre_board() + T[:3, 3] for T in scene.world_from_board])
        sv = np.linalg.svd(centres - centres.mean(axis=0), compute_uv=False)
        if expect_collinear:
            assert sv[1] < 1e-9 * sv[0]
        else:
            assert sv[1] > 50 and sv[2] > 20  # mm: a 3-D path


def test_pickplace_changes_orientation_a_little_along_the_path() -> None:
    s = scenario_from_dict({"path": {"kind": "pickplace", "tilt_min_deg": 0, "tilt_max_deg": 0}})
    scene = build_scene(s, 2)
    R0, R1 = scene.world_from_board[0][:3, :3], scene.world_from_board[-1][:3, :3]
    assert np.degrees(np.arccos((np.trace(R0 @ R1.T) - 1) / 2)) == pytest.approx(s.path.yaw_span_deg, abs=1e-6)


# --- rendering vs OpenCV -------------------------------------------------------------------------

def test_rendered_corners_match_the_true_projection(demo_scene, demo_corners) -> None:
    """Default camera size and noise: OpenCV finds every board and its corners sit on the truth."""
    errors = []
    for (k, i), found in demo_corners.items():
        assert found is not None, f"{demo_scene.labels[k]} stop {demo_scene.stop_ids[i]} not detected"
        uv = truth_uv(demo_scene, k, i)
        errors.append(np.linalg.norm(matched(found, uv) - uv, axis=1))
    errors = np.concatenate(errors)
    assert errors.mean() < 0.08  # px; measured ≈ 0.026 (noise ≈ 0.01 px/axis plus detector bias)
    assert errors.max() < 0.3


def test_calibration_recovers_the_intrinsics_at_every_default_location(demo_scene, demo_corners) -> None:
    m = demo_scene.model
    obj = demo_scene.board.object_points().astype(np.float32)
    flags = cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_ASPECT_RATIO  # the true model: k1 k2
    for k, label in enumerate(demo_scene.labels):
        img_pts = [matched(demo_corners[(k, i)], truth_uv(demo_scene, k, i)).astype(np.float32).reshape(-1, 1, 2)
                   for i in range(len(demo_scene.stop_ids))]
        rms, K, dist, _, _ = cv2.calibrateCamera([obj] * len(img_pts), img_pts, m.image_size, np.eye(3), None,
                                                 flags=flags)
        assert rms < 0.1, label
        assert abs(K[0, 0] / m.fx - 1) < 0.003 and abs(K[1, 1] / m.fy - 1) < 0.003, (label, K[0, 0], m.fx)
        assert max(abs(K[0, 2] - m.cx), abs(K[1, 2] - m.cy)) < 2.0, (label, K[0, 2] - m.cx, K[1, 2] - m.cy)
        assert dist.ravel()[0] == pytest.approx(m.dist[0], abs=0.02)


def test_noise_and_blur_follow_the_noise_model() -> None:
    s = small()
    scene = build_scene(s, 5)
    image = render_view(scene, 1, 2).astype(np.float64)
    patch = image[:40, -80:-40]  # background far from the board
    r = s.render
    flat = patch - cv2.blur(patch, (9, 9))  # remove the illumination gradient
    sigma_expected = np.sqrt(r.gain_dn_per_e * patch.mean() + r.read_noise_dn ** 2)
    assert flat[5:-5, 5:-5].std() == pytest.approx(sigma_expected * np.sqrt(1 - 1 / 81), rel=0.2)


# --- tracker -------------------------------------------------------------------------------------

def test_tracker_csv_is_the_true_smr_plus_noise(small_session) -> None:
    gt = small_session
    with open(gt.out_dir / "tracker.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["stop"] for r in rows] == gt.scene.stop_ids
    measured = np.array([[float(r[c]) for c in ("x_mm", "y_mm", "z_mm")] for r in rows])
    T = np.array(gt.data["tracker"]["tracker_from_world"]["matrix"])
    smr_world = np.array([T_wb[:3, :3] @ gt.scene.board.centre_board() + T_wb[:3, 3]
                          for T_wb in gt.scene.world_from_board])  # default offset: the board centre
    residual = measured - (smr_world @ T[:3, :3].T + T[:3, 3])
    assert np.abs(residual).max() < 5 * 0.02


def test_tracker_noise_has_the_stated_sigma() -> None:
    s = scenario_from_dict({"path": {"stops": 400}, "rail": {"locations": 1}})
    scene = build_scene(s, 9)
    residual = scene.smr_tracker - scene.smr_tracker_true
    assert residual.std() == pytest.approx(0.02, rel=0.08)  # 1200 samples: σ of the std ≈ 2 %
    assert np.abs(residual.mean(axis=0)).max() < 4 * 0.02 / np.sqrt(400)
    offset = scenario_from_dict({"tracker": {"smr_offset_mm": [10, -5, 20]}})
    moved = build_scene(offset, 9)
    T = moved.world_from_board[0]
    np.testing.assert_allclose(moved.smr_world[0], T[:3, :3] @ (moved.board.centre_board() + [10, -5, 20]) + T[:3, 3])


# --- bursts --------------------------------------------------------------------------------------

def test_burst_frames_differ_by_noise_and_averaging_lowers_it() -> None:
    s = with_overrides(scenario_from_dict({"burst": {"vibration_step_px": 0.0}}), locations=1, stops=1,
                       image_size=(640, 480), burst=16)
    scene = build_scene(s, 6)
    frames = np.array([render_burst_frame(scene, 0, 0, f) for f in range(16)], dtype=np.float64)
    assert not np.array_equal(frames[0], frames[1])
    clean = frames.mean(axis=0)
    patch = (slice(10, 60), slice(10, 60))
    single = (frames[0] - clean)[patch].std()
    for n in (4, 16):
        averaged = frames[:n].mean(axis=0) if n < 16 else frames[:8].mean(axis=0)
        other = frames[8:16].mean(axis=0) if n == 16 else frames[4:8].mean(axis=0)
        # the difference of two independent n-averages has σ·√(2/n)
        n_eff = 8 if n == 16 else 4
        assert (averaged - other)[patch].std() == pytest.approx(single * np.sqrt(2 / n_eff) * np.sqrt(16 / 15),
                                                                 rel=0.15)


def test_vibration_walk_has_the_configured_step_and_moves_the_board() -> None:
    step = 0.3
    s = with_overrides(scenario_from_dict({"burst": {"vibration_step_px": step}}), locations=3, stops=6,
                       image_size=(640, 480), burst=8)
    scene = build_scene(s, 7)
    walks = np.array([v.burst_shifts_px for row in scene.views for v in row])
    assert np.all(walks[:, 0] == 0)
    steps = np.diff(walks, axis=1).reshape(-1)
    assert steps.std() == pytest.approx(step, rel=0.2)  # 252 steps
    view = scene.views[1][3]
    first, last = (detect(render_burst_frame(scene, 1, 3, f), scene) for f in (0, 7))
    uv = truth_uv(scene, 1, 3)
    moved = (matched(last, uv) - matched(first, uv)).mean(axis=0)
    np.testing.assert_allclose(moved, view.burst_shifts_px[7], atol=0.1)


def test_burst_frame_k_shows_the_board_centre_moved_by_exactly_w_k() -> None:
    """The stated walk is the board centre's image shift: frame k's true centre = frame 0's + w_k (to
    1e-6 px, with the default k1 k2 distortion and every stop's own depth). Corners at depth Z move by
    about w_k · Z_centre / Z: their mean shift is within max |Z_centre / Z − 1| · |w_k| of w_k.
    (Translating by w · Z / f at the depth of the board origin instead moved the centre 3–5 % short.)"""
    s = with_overrides(scenario_from_dict({"burst": {"vibration_step_px": 0.3}}), locations=2, stops=6, burst=8)
    scene = build_scene(s, 7)
    obj, centre = scene.board.object_points(), scene.board.centre_board()[None, :]
    for row in scene.views:
        for view in row:
            c0 = geometry.project(scene.model, view.cam_from_board, centre)[0]
            uv0 = geometry.project(scene.model, view.cam_from_board, obj)
            z = obj @ view.cam_from_board[2, :3] + view.cam_from_board[2, 3]
            z_centre = float((view.cam_from_board[:3, :3] @ centre[0] + view.cam_from_board[:3, 3])[2])
            for k in range(1, 8):
                pose = burst_pose(scene, view, k)
                w = view.burst_shifts_px[k]
                np.testing.assert_allclose(geometry.project(scene.model, pose, centre)[0] - c0, w, atol=1e-6)
                np.testing.assert_allclose(pose[:3, :3], view.cam_from_board[:3, :3], atol=0)
                spread = np.abs(z_centre / z - 1).max() * np.linalg.norm(w)
                mean_shift = (geometry.project(scene.model, pose, obj) - uv0).mean(axis=0)
                assert np.linalg.norm(mean_shift - w) <= spread + 1e-6, (view.k, view.i, k)


def test_expected_error_model_matches_a_monte_carlo_of_the_walk() -> None:
    rng = np.random.default_rng(0)
    sigma_c, step, trials = 0.01, 0.001, 20000
    for n in (1, 4, 16, 32):
        walk = np.concatenate([np.zeros((trials, 1, 2)), np.cumsum(step * rng.standard_normal((trials, n - 1, 2)),
                                                                   axis=1)], axis=1)
        noise = sigma_c * rng.standard_normal((trials, n, 2))
        err = (walk + noise).mean(axis=1)
        rms = np.sqrt((err ** 2).sum(axis=1).mean())
        assert rms == pytest.approx(bursts.expected_error_px(n, sigma_c, step), rel=0.03)
    assert bursts.best_n(sigma_c, step, [1, 2, 4, 8, 16, 32]) == 16
    assert bursts.best_n(sigma_c, 10 * step, [1, 2, 4, 8, 16, 32]) < 16  # more vibration: average less


def test_ground_truth_states_the_burst_model(demo_truth) -> None:
    model = demo_truth()["bursts"]
    assert 0.002 < model["corner_noise_px"] < 0.05
    errors = {int(n): e for n, e in model["expected_error_px"].items()}
    assert model["best_n"] == min(errors, key=errors.get)
    assert errors[1] > errors[model["best_n"]] < errors[32]


# --- scenario validation and CLI -----------------------------------------------------------------

@pytest.mark.parametrize(("data", "field"), [
    ({"rail": {"locatons": 3}}, "rail.locatons"),
    ({"colour": "red"}, "colour"),
    ({"camera": {"width_px": -640}}, "camera.width_px"),
    ({"board": {"square_mm": -15}}, "board.square_mm"),
    ({"render": {"partial_fraction": 1.5}}, "render.partial_fraction"),
    ({"tracker": {"smr_offset_mm": [0, 0]}}, "tracker.smr_offset_mm"),
    ({"path": {"kind": "spiral"}}, "path.kind"),
])
def test_bad_scenario_fields_are_named(data: dict, field: str) -> None:
    with pytest.raises(InvalidInputError, match=field.replace(".", r"\.")):
        scenario_from_dict(data)


def test_scenario_file_round_trips_and_cli_runs(tmp_path: Path) -> None:
    (tmp_path / "scene.json").write_text(json.dumps({"name": "two", "rail": {"locations": 2}, "path": {"stops": 3}}))
    result = CliRunner().invoke(cli, ["simulate", str(tmp_path / "out"), "--scenario", str(tmp_path / "scene.json"),
                                      "--image-size", "640x480", "--seed", "3", "--zip", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert [loc["label"] for loc in summary["locations"]] == ["LOC1", "LOC2"]
    assert (tmp_path / "out.zip").exists() and (tmp_path / "out" / "LOC2" / "03.png").exists()
    assert json.loads((tmp_path / "out" / "session.json").read_text())["name"] == "two"
    (tmp_path / "bad.json").write_text(json.dumps({"board": {"square_mm": -1}}))
    bad = CliRunner().invoke(cli, ["simulate", str(tmp_path / "b"), "--scenario", str(tmp_path / "bad.json")])
    assert bad.exit_code != 0 and "board.square_mm" in bad.output
