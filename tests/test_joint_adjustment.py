"""The joint adjustment (`vantage.core.joint_adjustment`) on simulated eye-to-hand and eye-in-hand cells with ground
truth."""

from __future__ import annotations

import numpy as np
import pytest

from vantage.core.calibration import CalibrationOptions, ViewCorrespondence, calibrate
from vantage.core.handeye import rotation_angle_deg
from vantage.core.joint_adjustment import Blocks, LocationData, adjust
from vantage.core.joint_handeye import hand_eye_joint
from vantage.core.projection import intrinsic_vector
from vantage.core.simulate import Scenario, build_scene, geometry, scenario_from_dict
from vantage.core.simulate.cells import eye_in_hand_close
from vantage.core.simulate.robot import robot_truth


def _cell(stops: int, locations: int, seed: int, sigma_px: float, robot_noise: bool = True, partial: bool = False,
          mount: str = "eye_to_hand", scenario: Scenario | None = None) -> tuple:
    """(scene, robot truth, views per label, reported flange poses per label) of the default cell with `stops`,
    `locations`, `mount`, or of `scenario`; corners projected with `sigma_px` noise per axis (px)."""
    sc = build_scene(scenario or scenario_from_dict({
        "path": {"stops": stops}, "rail": {"locations": locations},
        "robot": {"enabled": True, "mount": mount,
                  **({} if robot_noise else {"position_noise_mm": 0.0, "rotation_noise_deg": 0.0})}}),
        seed)
    truth = robot_truth(sc)
    rng = np.random.default_rng(seed)
    obj = sc.board.object_points()
    views, flange = {}, {}
    for k, label in enumerate(sc.labels):
        vs = []
        for v in sc.views[k]:
            img = geometry.project(sc.model, v.cam_from_board, obj) + rng.normal(0, sigma_px, (len(obj), 2))
            keep = np.arange(len(obj))
            if partial and v.i == 1:  # a partial view: only the board's first rows are seen
                keep = keep[: len(obj) // 2]
            vs.append(ViewCorrespondence(sc.stop_ids[v.i], img[keep], obj[keep]))
        views[label] = vs
        flange[label] = truth.base_from_flange_reported
    return sc, truth, views, flange


def test_noise_free_cell_with_partial_views_is_recovered_exactly() -> None:
    sc, truth, views, flange = _cell(stops=5, locations=2, seed=5, sigma_px=0.0, robot_noise=False, partial=True)
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size)
    assert res.joint.source == "joint", res.joint.warnings
    for k, loc in enumerate(res.joint.locations):
        assert loc.base_from_cam is not None
        assert np.linalg.norm(loc.base_from_cam[:3, 3] - truth.base_from_cam[k][:3, 3]) < 1e-6
        assert rotation_angle_deg(loc.base_from_cam[:3, :3], truth.base_from_cam[k][:3, :3]) < 1e-5  # arccos resolution
    fx = res.joint.locations[0].intrinsics[0]
    assert abs(fx - sc.model.fx) < 1e-6
    assert res.joint.rms_px < 1e-8


def test_blocks_off_are_held_at_their_start() -> None:
    sc, _, views, flange = _cell(stops=5, locations=2, seed=6, sigma_px=0.05)
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size,
                         blocks=Blocks(intrinsics=False, distortion=False))
    assert res.joint.source == "joint"
    assert not any(n.endswith((".fx", "fx", "k1")) for n in res.joint.parameter_names)
    assert np.all(np.isnan(res.joint.locations[0].std_intrinsics))


@pytest.mark.slow
def test_eight_stops_intrinsics_estimated_base_from_cam_near_truth() -> None:
    """6 locations × 8 stops, corners projected with 0.03 px noise per axis (cornerSubPix on the simulator's
    renders leaves ≈ 0.04 px RMS), the robot's default repeatability: base_from_cam within 0.3 mm, and its
    rotation error within 3σ of the adjustment's own covariance (the σ is checked, not only the value)."""
    sc, truth, views, flange = _cell(stops=8, locations=6, seed=3, sigma_px=0.03)
    spec = sc.scenario.robot
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size,
                         robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg))
    assert res.joint.source == "joint", res.joint.warnings
    joint_err_mm, seq_err_mm = [], []
    for k, loc in enumerate(res.joint.locations):
        T = truth.base_from_cam[k]
        assert loc.base_from_cam is not None and loc.sd_base_from_cam_rotation_deg is not None
        err_mm = float(np.linalg.norm(loc.base_from_cam[:3, 3] - T[:3, 3]))
        err_deg = rotation_angle_deg(loc.base_from_cam[:3, :3], T[:3, :3])
        joint_err_mm.append(err_mm)
        seq_err_mm.append(float(np.linalg.norm(res.sequential_base_from_cam[k][:3, 3] - T[:3, 3])))
        assert err_mm < 0.3, f"{loc.label}: base_from_cam {err_mm:.3f} mm from the truth"
        assert err_deg < 3 * float(np.linalg.norm(loc.sd_base_from_cam_rotation_deg)), f"{loc.label}: {err_deg:.4f}°"
    assert np.mean(joint_err_mm) < np.mean(seq_err_mm), f"joint {joint_err_mm}, sequential {seq_err_mm} mm"


def test_per_location_intrinsics_and_free_view_poses() -> None:
    """One intrinsics set per location, one location chained to the robot and one with free view poses: a
    noise-free cell started off the truth comes back to it."""
    sc, truth, views, flange = _cell(stops=5, locations=2, seed=8, sigma_px=0.0, robot_noise=False)
    P = sc.board.object_points()
    m = sc.model
    true_intr = intrinsic_vector(m.fx, m.fy, m.cx, m.cy, 0.0, m.dist)
    start = true_intr.copy()
    start[:4] += (4.0, -3.0, 2.0, -1.5)
    locs = []
    for k, lab in enumerate(sc.labels):
        poses = np.array([v.cam_from_board for v in sc.views[k]])
        shifted = poses.copy()
        shifted[:, :3, 3] += 1.0
        B = truth.base_from_cam[k].copy()
        B[:3, 3] += 2.0
        locs.append(LocationData(lab, tuple(v.name for v in views[lab]), [v.image_points_px for v in views[lab]],
                                 [np.arange(len(P))] * len(views[lab]), shifted,
                                 base_from_flange=flange[lab] if k == 0 else None, base_from_cam=B if k == 0 else None))
    res = adjust(locs, P, [start, start], m.dist_model, shared=False, flange_from_board0=truth.flange_from_board)
    assert res.source == "joint", res.warnings
    for loc in res.locations:
        assert np.allclose(loc.intrinsics[:4], true_intr[:4], atol=1e-5), loc.intrinsics[:4]
    B = res.locations[0].base_from_cam
    assert B is not None and np.linalg.norm(B[:3, 3] - truth.base_from_cam[0][:3, 3]) < 1e-5
    assert np.allclose(res.locations[1].cam_from_board, [v.cam_from_board for v in sc.views[1]], atol=1e-5)
    assert res.locations[1].base_from_cam is None


def _eye_in_hand_errors(res, truth) -> tuple[float, float]:
    loc = res.joint.locations[0]
    assert loc.base_from_cam is not None  # the camera slot holds flange_from_cam eye-in-hand
    Y = truth.flange_from_cam
    return (float(np.linalg.norm(loc.base_from_cam[:3, 3] - Y[:3, 3])),
            rotation_angle_deg(loc.base_from_cam[:3, :3], Y[:3, :3]))


def test_eye_in_hand_noise_free_cell_is_recovered_exactly() -> None:
    """The dual chain: flange_from_cam and base_from_board from a noise-free eye-in-hand cell, intrinsics free."""
    sc, truth, views, flange = _cell(stops=6, locations=1, seed=5, sigma_px=0.0, robot_noise=False,
                                     mount="eye_in_hand")
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size, mount="eye_in_hand")
    assert res.joint.source == "joint" and res.joint.mount == "eye_in_hand", res.joint.warnings
    assert any("flange_from_cam" in n for n in res.joint.parameter_names)
    err_mm, err_deg = _eye_in_hand_errors(res, truth)
    assert err_mm < 1e-6 and err_deg < 1e-5, (err_mm, err_deg)
    assert res.joint.flange_from_board is not None  # the board slot holds base_from_board
    assert np.linalg.norm(res.joint.flange_from_board[:3, 3] - truth.base_from_board[:3, 3]) < 1e-6


def test_eye_in_hand_eight_stops_intrinsics_estimated() -> None:
    """Eye-in-hand, 8 stops, corners with 0.03 px noise per axis, the robot's default repeatability adjusted as a
    measurement: flange_from_cam within 3σ of the truth by its own covariance, and far nearer than the sequential
    path (seed 3: 0.58 mm / 0.066° against 5.7 mm, σ 0.83 mm / 0.051°). One camera's 8 views bound it: with
    noise-free corners the same cell gives 0.05 mm / 0.015°, so the corner noise, not the robot, is what
    keeps it above 0.3 mm / 0.02°."""
    sc, truth, views, flange = _cell(stops=8, locations=1, seed=3, sigma_px=0.03, mount="eye_in_hand")
    spec = sc.scenario.robot
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size, mount="eye_in_hand",
                         robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg))
    assert res.joint.source == "joint", res.joint.warnings
    err_mm, err_deg = _eye_in_hand_errors(res, truth)
    loc = res.joint.locations[0]
    assert loc.sd_base_from_cam_rotation_deg is not None and loc.sd_base_from_cam_translation_mm is not None
    seq_mm = float(np.linalg.norm(res.sequential_base_from_cam[0][:3, 3] - truth.flange_from_cam[:3, 3]))
    print(f"eye-in-hand flange_from_cam: joint {err_mm:.4f} mm {err_deg:.5f}°, sequential {seq_mm:.4f} mm; "
          f"σ {np.linalg.norm(loc.sd_base_from_cam_translation_mm):.4f} mm "
          f"{np.linalg.norm(loc.sd_base_from_cam_rotation_deg):.5f}°")
    assert err_mm < seq_mm / 4, (err_mm, seq_mm)
    assert err_mm < 3 * float(np.linalg.norm(loc.sd_base_from_cam_translation_mm)), err_mm
    assert err_deg < 3 * float(np.linalg.norm(loc.sd_base_from_cam_rotation_deg)), err_deg


def test_eye_in_hand_close_cell_meets_the_mark() -> None:
    """A real eye-in-hand cell's geometry (`cells.EYE_IN_HAND_CLOSE`: a 24×17 board of 15 mm about 420 mm from a
    1920×1200 camera on the flange), 8 stops, corners projected with 0.03 px noise per axis (the cell's renders
    leave 0.02 px), intrinsics estimated, the robot's repeatability adjusted: flange_from_cam and base_from_board
    within 0.3 mm / 0.02° of the truth and within 3σ of their own covariance (seed 2: 0.037 mm / 0.0026° and
    0.043 mm / 0.0018°, σ norms 0.057 mm / 0.0059° and 0.038 mm / 0.0054°). The default cell above, whose board
    is 1.6 m away, misses the mark by its own σ."""
    sc, truth, views, flange = _cell(8, 1, 2, 0.03, scenario=eye_in_hand_close())
    spec = sc.scenario.robot
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size, mount="eye_in_hand",
                         robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg))
    assert res.joint.source == "joint", res.joint.warnings
    j, loc = res.joint, res.joint.locations[0]
    err_mm, err_deg = _eye_in_hand_errors(res, truth)
    assert j.flange_from_board is not None and j.sd_flange_from_board_translation_mm is not None
    board_mm = float(np.linalg.norm(j.flange_from_board[:3, 3] - truth.base_from_board[:3, 3]))
    board_deg = rotation_angle_deg(j.flange_from_board[:3, :3], truth.base_from_board[:3, :3])
    assert loc.sd_base_from_cam_translation_mm is not None and loc.sd_base_from_cam_rotation_deg is not None
    sd_mm, sd_deg = (float(np.linalg.norm(loc.sd_base_from_cam_translation_mm)),
                     float(np.linalg.norm(loc.sd_base_from_cam_rotation_deg)))
    assert j.sd_flange_from_board_rotation_deg is not None
    sd_board_mm, sd_board_deg = (float(np.linalg.norm(j.sd_flange_from_board_translation_mm)),
                                 float(np.linalg.norm(j.sd_flange_from_board_rotation_deg)))
    print(f"close cell: flange_from_cam {err_mm:.4f} mm {err_deg:.5f}° (σ {sd_mm:.4f} mm {sd_deg:.5f}°), "
          f"base_from_board {board_mm:.4f} mm {board_deg:.5f}° (σ {sd_board_mm:.4f} mm {sd_board_deg:.5f}°)")
    assert err_mm < 0.3 and err_deg < 0.02 and board_mm < 0.3 and board_deg < 0.02, (err_mm, err_deg, board_mm,
                                                                                   board_deg)
    assert err_mm < 3 * sd_mm and err_deg < 3 * sd_deg, (err_mm, sd_mm, err_deg, sd_deg)
    assert board_mm < 3 * sd_board_mm and board_deg < 3 * sd_board_deg
    # the σ itself is under the mark: the cell can meet it, not only this seed
    assert 3 * sd_mm < 0.3 and 3 * sd_deg < 0.02, (sd_mm, sd_deg)


def _independent_eye_in_hand(sc, truth, views, free_dist: list[int], corner_px: float) -> tuple:
    """The eye-in-hand problem written again, apart from `joint_adjustment`: OpenCV's projectPoints, rotation
    vectors, scipy's least_squares (soft-L1 of 1 px, the flange corrections' prior at the simulator's σ weighed by
    `corner_px`), started from the truth. Returns (flange_from_cam, base_from_board (4, 4) mm, fx px)."""
    import cv2
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    obj, img = sc.board.object_points(), np.array([v.image_points_px for v in views[sc.labels[0]]])
    F, m, spec = truth.base_from_flange_reported, sc.model, sc.scenario.robot
    prior = corner_px / np.array([np.radians(spec.rotation_noise_deg)] * 3 + [spec.position_noise_mm] * 3)

    def T(p: np.ndarray) -> np.ndarray:
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = Rotation.from_rotvec(p[:3]).as_matrix(), p[3:]
        return out

    def unpack(x: np.ndarray) -> tuple:
        dist = np.zeros(5)
        dist[free_dist] = x[4:4 + len(free_dist)]
        k = 4 + len(free_dist)
        return x[:4], dist, T(x[k:k + 6]), T(x[k + 6:k + 12]), x[k + 12:].reshape(len(F), 6)

    def residuals(x: np.ndarray) -> np.ndarray:
        (fx, fy, cx, cy), dist, Y, Z, corr = unpack(x)
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        out = []
        for i in range(len(F)):
            Fi = F[i].copy()
            Fi[:3, :3] = Rotation.from_rotvec(corr[i, :3]).as_matrix() @ Fi[:3, :3]
            Fi[:3, 3] += corr[i, 3:]
            C = np.linalg.inv(Y) @ np.linalg.inv(Fi) @ Z
            p, _ = cv2.projectPoints(obj, cv2.Rodrigues(C[:3, :3])[0], C[:3, 3], K, dist)
            out.append((p.reshape(-1, 2) - img[i]).ravel())
        return np.concatenate([*out, (corr * prior).ravel()])

    def vec(M: np.ndarray) -> list[float]:
        return [*Rotation.from_matrix(M[:3, :3]).as_rotvec(), *M[:3, 3]]

    x0 = np.array([m.fx, m.fy, m.cx, m.cy, *np.asarray(m.dist)[free_dist], *vec(truth.flange_from_cam),
                   *vec(truth.base_from_board), *np.zeros(6 * len(F))])
    sol = least_squares(residuals, x0, loss="soft_l1", f_scale=1.0, x_scale="jac", xtol=1e-12, ftol=1e-12,
                        gtol=1e-12)
    (fx, *_), _, Y, Z, _ = unpack(sol.x)
    return Y, Z, fx


def test_the_eye_in_hand_solution_is_the_optimum_of_an_independent_solve() -> None:
    """Is the eye-in-hand adjustment right and efficient? The same unknowns (fx fy cx cy and the free distortion,
    flange_from_cam, base_from_board, one flange correction per stop), the same corners, prior weights and loss,
    solved by an independent code from the truth: it lands on the joint adjustment's solution (seed 3, 8 stops,
    0.03 px: flange_from_cam 0.32 mm from the truth in both, 0.3 µm apart), so the distance to the truth is the
    problem's own, not the solver's."""
    sc, truth, views, flange = _cell(8, 1, 3, 0.03, scenario=scenario_from_dict({
        "path": {"stops": 8, "kind": "pickplace"}, "rail": {"locations": 1},
        "robot": {"enabled": True, "mount": "eye_in_hand"}}))
    spec = sc.scenario.robot
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size, mount="eye_in_hand",
                         robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg))
    j = res.joint
    assert j.source == "joint", j.warnings
    flat = [ViewCorrespondence(f"{sc.labels[0]}/{v.name}", v.image_points_px, v.object_points_mm)
            for v in views[sc.labels[0]]]
    corner_px = max(calibrate(flat, sc.model.image_size, CalibrationOptions(), board=sc.board).rms_px / np.sqrt(2),
                    0.01)  # the weight hand_eye_joint gives the priors
    free = [i - 5 for i in j.free_intrinsics if i >= 5]
    Y, Z, fx = _independent_eye_in_hand(sc, truth, views, free, corner_px)
    loc = j.locations[0]
    assert loc.base_from_cam is not None and j.flange_from_board is not None
    gap_mm = float(np.linalg.norm(Y[:3, 3] - loc.base_from_cam[:3, 3]))
    print(f"independent solve vs joint: flange_from_cam {gap_mm * 1000:.2f} µm apart, fx {fx:.4f} vs "
          f"{loc.intrinsics[0]:.4f} px; truth {_eye_in_hand_errors(res, truth)[0]:.4f} mm away")
    assert gap_mm < 0.005 and rotation_angle_deg(Y[:3, :3], loc.base_from_cam[:3, :3]) < 1e-4, gap_mm
    assert np.linalg.norm(Z[:3, 3] - j.flange_from_board[:3, 3]) < 0.005
    assert abs(fx - loc.intrinsics[0]) < 0.01, (fx, loc.intrinsics[0])
