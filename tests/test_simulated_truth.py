"""Vantage's own core on simulated images recovers the ground truth the simulator wrote.

Tolerances: intrinsics to fx/fy 0.3 %, principal point 2 px; Δy per view from
the pose noise (see the test); registration against the injected tracker noise (σ 0.02 mm per axis).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from vantage.core import prediction as pred
from vantage.core.averaging import averaging_study
from vantage.core.board import Board, board_centres_cam, delta_y, labelled_corners_cam
from vantage.core.calibration import CalibrationOptions, calibrate_detections
from vantage.core.detection import detect_corners, detect_file, read_image
from vantage.core.registration import register
from vantage.core.rotation import angle_between
from vantage.core.simulate import build_scene, render, scenario_from_dict
from vantage.core.simulate.scene import burst_pose
from vantage.core.tables import read_points
from vantage.errors import DegenerateGeometryError

pytestmark = pytest.mark.slow


def _truth(folder: Path) -> dict:
    return json.loads((folder / "ground_truth.json").read_text())


def _board(folder: Path) -> Board:
    b = json.loads((folder / "session.json").read_text())["board"]
    return Board(cols=b["cols"], rows=b["rows"], square_mm=b["square_mm"])


def _calibrate(folder: Path, label: str, board: Board):
    detections = [detect_file(p, board) for p in sorted((folder / label).glob("*.png"))]
    assert all(d.found for d in detections), [d.message for d in detections if not d.found]
    # The simulated camera has square pixels and k1, k2 only: fit the model that generated the data.
    # (With fx, fy free the principal point of the rail-end location LOC1 misses by 2.6 px; with the
    # 5-coefficient model LOC5's cy by 2.4 px.)
    return calibrate_detections(detections, board, CalibrationOptions(dist_model="k1k2", fix_aspect_ratio=True))


@pytest.fixture(scope="module")
def demo(simulated):
    folder, _ = simulated(locations=6, stops=8)
    board = _board(folder)
    return folder, _truth(folder), board, {loc["label"]: _calibrate(folder, loc["label"], board)
                                            for loc in _truth(folder)["locations"]}


def test_intrinsics_recovered_at_every_location(demo) -> None:
    _, truth, _, results = demo
    k = truth["intrinsics"]
    for label, r in results.items():
        assert r.fx == pytest.approx(k["fx"], rel=0.003), label
        assert r.fy == pytest.approx(k["fy"], rel=0.003), label
        assert abs(r.cx - k["cx"]) < 2.0 and abs(r.cy - k["cy"]) < 2.0, (label, r.cx, r.cy)


def test_delta_y_per_view_within_the_pose_noise(demo) -> None:
    """Δy = −2W·R[1,0]: an orientation error δθ moves it by up to 2W·δθ. With the poses' 1σ rotation
    (from calibrateCameraExtended) δθ ≈ 1e-3 rad here, so 4σ·2W ≈ 1.2 mm bounds every view."""
    _, truth, board, results = demo
    for loc in truth["locations"]:
        r = results[loc["label"]]
        got = delta_y(labelled_corners_cam(board, [v.rvec for v in r.views], [v.tvec_mm for v in r.views]))
        sigma_rot = max(float(np.linalg.norm(v.std_rvec)) for v in r.views)
        bound = 4 * 2 * board.width_mm * sigma_rot
        true = np.array([loc["delta_y_mm"][v.name.removesuffix(".png")] for v in r.views])
        assert np.all(np.abs(got - true) < bound), (loc["label"], bound, np.abs(got - true).max())


def test_balanced_position_from_the_predictor(demo) -> None:
    folder, truth, board, results = demo
    rows = []
    for loc in truth["locations"]:
        r = results[loc["label"]]
        dys = delta_y(labelled_corners_cam(board, [v.rvec for v in r.views], [v.tvec_mm for v in r.views]))
        rows.append(pred.LocationDeltaY(loc["label"], loc["d_mm"], float(np.mean(dys))))
    true_d0 = truth["balanced_position"]["d_mm"]
    lstsq = pred.predict_locations(rows, "LOC1", lstsq=True)
    # The line through six locations of a sine-like ΔY(d): within a few cm of the truth.
    assert abs(lstsq.d0_mm - true_d0) < 50.0, (lstsq.d0_mm, true_d0)
    # Interpolating between the two locations that bracket the zero (the report's headline) is much closer.
    assert sum(a.delta_y_mm * b.delta_y_mm < 0 for a, b in zip(rows, rows[1:], strict=False)) == 1
    bracket = pred.zero_bracket(rows)
    assert bracket is not None
    assert abs(bracket.d_mm - true_d0) < 10.0, (bracket, true_d0)


def test_registration_recovers_tracker_from_cam(demo) -> None:
    folder, truth, board, results = demo
    tracker = read_points(folder / "tracker.csv")
    p = {s: tracker.points_mm[i] for i, s in enumerate(tracker.stops)}
    tracker_from_world = np.array(truth["tracker"]["tracker_from_world"]["matrix"])
    for loc in truth["locations"]:
        r = results[loc["label"]]
        stops = [v.name.removesuffix(".png") for v in r.views]
        c = board_centres_cam(board, [v.rvec for v in r.views], [v.tvec_mm for v in r.views])
        reg = register(c, np.array([p[s] for s in stops]), stops)
        true = tracker_from_world @ np.array(loc["world_from_cam"]["matrix"])
        assert np.degrees(angle_between(reg.R, true[:3, :3])) < 0.2, loc["label"]
        assert np.linalg.norm(reg.t_mm - true[:3, 3]) < 5.0, loc["label"]
        # Residuals: the board-centre error of the poses (~0.1–0.3 mm at 1.1–1.4 m) dominates the tracker's
        # 0.02 mm; both are far below a millimetre.
        assert reg.rms_mm < 1.0 and reg.overall_mm > 0.02, loc["label"]


def test_a_linear_path_is_flagged_degenerate(simulated) -> None:
    folder, _ = simulated(locations=2, stops=6, path="linear")
    board = _board(folder)
    r = _calibrate(folder, "LOC1", board)
    tracker = read_points(folder / "tracker.csv")
    p = {s: tracker.points_mm[i] for i, s in enumerate(tracker.stops)}
    stops = [v.name.removesuffix(".png") for v in r.views]
    c = board_centres_cam(board, [v.rvec for v in r.views], [v.tvec_mm for v in r.views])
    with pytest.raises(DegenerateGeometryError, match="collinear") as info:
        register(c, np.array([p[s] for s in stops]), stops)
    assert info.value.singular_values[1] / info.value.singular_values[0] < 0.01
    flagged = register(c, np.array([p[s] for s in stops]), stops, allow_degenerate=True)
    assert flagged.degenerate and flagged.reason


def _noise_free_frame0(truth: dict, stop_index: int) -> np.ndarray:
    """The noise-free float32 image of burst frame 0 (the pose the tracker read) of LOC1, stop `stop_index`."""
    scene = build_scene(scenario_from_dict(truth["scenario"]), truth["seed"])
    s = scene.scenario
    return render.expose(render.render_reflectance(scene.model, burst_pose(scene, scene.views[0][stop_index], 0),
                                                   s.board, s.render), scene.model, s.render)


def test_burst_study_finds_the_true_best_n(simulated) -> None:
    """Without a tracker the study's criterion (pose scatter) recovers the true best N.

    With the tracker, the truth's best N is NOT the expectation, and the test does not ask for it. The
    registration's overall error has an N-independent floor — the same registration on noise-free
    frame-0 images, ≈ 0.13 mm here: the corner detector's own bias on these 10–16 px oblique squares
    (0.02–0.05 px RMS, noise-free, which averaging cannot remove; up to 0.3 mm in depth), the
    calibration's error and the tracker's noise. Averaging only changes the noise on top of it, and a
    mean of distances moves with that noise to first order but with its variance only to second: over
    300 noise redraws of this scene the mean overall error falls 0.136 → 0.1325 mm from N = 1 to 32
    while one draw's sd is 0.026 mm at N = 1 (0.0065 at N = 16), so the least-error N of one burst is
    a lottery (N = 1 in 32 % of draws; this seed's draw: 0.082 mm at N = 1, 0.147 at N = 16).

    What the tracker errors must do: stay within the noise's reach of that floor. Residuals of a
    least-squares fit move by at most the data's change, so |overall(N) − floor| ≤ RMS over stops of
    the centre's noise ‖n_i‖, whose expectation is the pose scatter (N ≤ 16; N = 32 has one group, so
    scatter(16)/√2); 3× that bounds it (4 stops). A simulator or study bug that moves the N-averages
    (a drift, a walk in mm, a wrong frame) by more than the noise breaks it."""
    folder, _ = simulated(locations=1, stops=4, burst=32)
    truth = _truth(folder)
    board = _board(folder)
    r = _calibrate(folder, "LOC1", board)
    bursts = {d.name: [read_image(f) for f in sorted(d.glob("*.png"))]
              for d in sorted((folder / "LOC1" / "bursts").iterdir())}
    detect = lambda _u8, f32: detect_corners(f32, board).corners_px  # noqa: E731
    study = averaging_study(bursts, detect, r.K, r.dist, board)
    scatter = {lvl.n_frames: lvl.corner_scatter_px for lvl in study.levels}
    # Averaging helps: N = 16 scatters far less than one frame (noise ~1/√N until vibration dominates).
    assert scatter[16] < 0.5 * scatter[1]
    # 32 frames make one 32-average: no scatter, so without a tracker N = 32 cannot compete.
    assert scatter[32] is None and study.best_n in (8, 16)
    assert study.best_n == truth["bursts"]["best_n"]

    tracker = read_points(folder / "tracker.csv")
    p_tracker = {s: tracker.points_mm[i] for i, s in enumerate(tracker.stops)}
    with_tracker = averaging_study(bursts, detect, r.K, r.dist, board, p_tracker_mm=p_tracker)
    stops = list(bursts)
    centres = []
    for i, stop in enumerate(stops):
        assert truth["stops"][i]["stop"] == stop
        corners = detect(None, _noise_free_frame0(truth, i)).reshape(-1, 1, 2)
        _, rvec, tvec = cv2.solvePnP(board.object_points(), corners, r.K, r.dist, flags=cv2.SOLVEPNP_IPPE)
        centres.append(cv2.Rodrigues(rvec)[0] @ board.centre_board() + tvec.ravel())
    floor = register(np.array(centres), np.array([p_tracker[s] for s in stops]), stops).overall_mm
    pose_sd = {lvl.n_frames: lvl.pose_scatter_mm for lvl in with_tracker.levels}
    pose_sd[32] = pose_sd[16] / np.sqrt(2)
    errors = {lvl.n_frames: lvl.registration.overall_mm for lvl in with_tracker.levels if lvl.registration}
    print(f"\ntrue best N {truth['bursts']['best_n']}; without tracker best N {study.best_n} (corner scatter "
          f"{scatter}); with tracker best N {with_tracker.best_n}, overall error mm {errors}, noise-free floor "
          f"{floor:.4f} mm, pose noise mm {pose_sd}")
    assert set(errors) == {1, 2, 4, 8, 16, 32}
    for n, e in errors.items():
        assert abs(e - floor) <= 3 * pose_sd[n], (n, e, floor, pose_sd[n])
