"""Both mounts against the simulator's truth: eye-to-hand (base_from_cam, flange_from_board) and eye-in-hand
(flange_from_cam, base_from_board, the dual problem), 8 and 30 stops, true intrinsics, the simulator's robot
repeatability and 0.05 px corner noise: the camera's transform within 1 mm and 0.05° of the truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vantage.core import handeye as he
from vantage.core.simulate import build_scene, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.errors import InvalidInputError


def _scene(mount: str, stops: int, seed: int = 4):
    sc = scenario_from_dict({"path": {"kind": "pickplace", "stops": stops},
                             "rail": {"locations": 1 if mount == "eye_in_hand" else 3},
                             "robot": {"enabled": True, "mount": mount}})
    scene = build_scene(sc, seed)
    return scene, robot_truth(scene)


def _observed(scene, location: int, noise_px: float, seed: int = 1):
    """(cam_from_board (n, 4, 4) by PnP from noisy corners, the corners (n, N, 2) px)."""
    K, dist, P = scene.model.K, scene.model.dist, scene.board.object_points()
    C_true = np.array([v.cam_from_board for v in scene.views[location]])
    corners = he.project_corners(C_true, P, K, dist)
    corners = corners + noise_px * np.random.default_rng(seed).standard_normal(corners.shape)
    C = []
    for c in corners:
        ok, rvec, tvec = cv2.solvePnP(P, c, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        C.append(T)
    return np.array(C), corners


@pytest.mark.parametrize("stops", [8, 30])
@pytest.mark.parametrize("mount", ["eye_to_hand", "eye_in_hand"])
def test_camera_pose_within_1_mm_and_0_05_deg_of_the_truth(mount: str, stops: int) -> None:
    scene, truth = _scene(mount, stops)
    location = 0
    C, corners = _observed(scene, location, 0.05)
    r = he.solve_hand_eye(scene.stop_ids, truth.base_from_flange_reported, C, scene.board.object_points(),
                          scene.model.K, scene.model.dist, scene.board.centre_board(), corners, mount=mount)
    assert r.mount == mount and r.method == "refined"
    if mount == "eye_to_hand":
        cam_true, board_true = truth.base_from_cam[location], truth.flange_from_board
        cam, board = r.base_from_cam, r.flange_from_board
    else:
        cam_true, board_true = truth.flange_from_cam, truth.base_from_board
        cam, board = r.flange_from_cam, r.base_from_board
    print(f"{mount} {stops}: {np.linalg.norm(cam[:3, 3] - cam_true[:3, 3]):.4f} mm, "
          f"{he.rotation_angle_deg(cam[:3, :3], cam_true[:3, :3]):.5f} deg, overall {r.overall_mm:.4f} mm")
    assert he.rotation_angle_deg(cam[:3, :3], cam_true[:3, :3]) < 0.05
    assert np.linalg.norm(cam[:3, 3] - cam_true[:3, 3]) < 1.0
    assert he.rotation_angle_deg(board[:3, :3], board_true[:3, :3]) < 0.05
    assert np.linalg.norm(board[:3, 3] - board_true[:3, 3]) < 1.0
    d = r.to_dict()
    cam_key, board_key = he.FRAMES[mount]
    assert d["mount"] == mount and d["camera_transform"] == cam_key and d["board_transform"] == board_key
    np.testing.assert_allclose(np.asarray(d[cam_key]), cam)
    assert d[f"{cam_key}_sd"] is not None
    # the robot-based error is in the base frame and of the size the noise implies (sub-mm)
    assert r.overall_mm < 0.5
    # split-half cross-validation: the two half-fits differ by about what the σ predicts (within ×4 either way)
    sh = d["split_half"]
    assert sh is not None and sh["cross_prediction_mm"] < 1.0
    assert sh["predicted_difference_mm"] / 4 < sh["difference_mm"] + 0.02 < 4 * sh["predicted_difference_mm"] + 0.05


def test_the_wrong_mount_does_not_fit() -> None:
    """An eye-in-hand set solved as eye-to-hand leaves a large error: the mount is not a formality."""
    scene, truth = _scene("eye_in_hand", 12)
    C, corners = _observed(scene, 0, 0.05)
    args = (scene.stop_ids, truth.base_from_flange_reported, C, scene.board.object_points(), scene.model.K,
            scene.model.dist, scene.board.centre_board(), corners)
    right = he.solve_hand_eye(*args, mount="eye_in_hand")
    try:
        wrong = he.solve_hand_eye(*args, mount="eye_to_hand")
    except InvalidInputError:
        return  # every solver failing is also a refusal
    assert wrong.overall_mm > 20 * right.overall_mm


def test_simulator_eye_in_hand_truth_closes_the_chain() -> None:
    scene, truth = _scene("eye_in_hand", 8)
    assert truth.flange_from_cam is not None and truth.base_from_board is not None
    for F, v in zip(truth.base_from_flange_true, scene.views[0], strict=True):
        np.testing.assert_allclose(F @ truth.flange_from_cam @ v.cam_from_board, truth.base_from_board, atol=1e-6)


def test_eye_in_hand_needs_one_location_and_a_known_mount() -> None:
    with pytest.raises(InvalidInputError, match="rail.locations must be 1"):
        scenario_from_dict({"robot": {"enabled": True, "mount": "eye_in_hand"}, "rail": {"locations": 3}})
    with pytest.raises(InvalidInputError, match="robot.mount"):
        scenario_from_dict({"robot": {"enabled": True, "mount": "eye_on_base"}})
    with pytest.raises(InvalidInputError, match="eye_to_hand, eye_in_hand"):
        he.check_mount("hand_in_eye")
