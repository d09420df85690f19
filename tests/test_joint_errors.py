"""The joint adjustment's board-centre error and its interval (`vantage.core.joint_errors`): hand-computed
corrections, the identity with the paper's error formula over the chain's poses, the truth inside the interval on
a simulated cell, and the refusals without a robot prior."""

from __future__ import annotations

import numpy as np
import pytest

from vantage.core.calibration import ViewCorrespondence
from vantage.core.handeye import centre_errors
from vantage.core.joint_adjustment import LocationData, invert_rigid
from vantage.core.joint_errors import chain_errors, overall_error
from vantage.core.joint_handeye import hand_eye_joint
from vantage.core.rotation import matrix_from_rvec
from vantage.core.simulate import build_scene, geometry, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.errors import InvalidInputError


def _pose(rvec: tuple[float, float, float], t: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = matrix_from_rvec(np.array(rvec)), t
    return T


def test_a_translated_flange_moves_the_centre_by_the_translation_in_the_base_frame() -> None:
    F = np.array([_pose((0.3, -0.2, 1.0), (400.0, 50.0, 300.0)), _pose((0.0, 0.5, 0.1), (-100.0, 20.0, 500.0))])
    dt = np.array([[0.01, -0.02, 0.005], [0.0, 0.03, -0.01]])
    moved = F.copy()
    moved[:, :3, 3] += dt
    X = _pose((0.1, 0.2, 0.3), (10.0, 0.0, 80.0))
    c = np.array([75.0, 52.5, 0.0])
    np.testing.assert_allclose(chain_errors("eye_to_hand", F, moved, X, c), dt, atol=1e-12)
    # eye-in-hand: F̃⁻¹ = (Rᵀ, −Rᵀ(t + δt)), so the flange-frame error is −Rᵀδt and, turned into the base, −δt
    np.testing.assert_allclose(chain_errors("eye_in_hand", F, moved, X, c), -dt, atol=1e-12)
    assert np.all(chain_errors("eye_to_hand", F, F, X, c) == 0.0)
    # a rotation about the flange origin moves the centre by ω × (R_F·X·c) to first order
    w = np.array([1e-6, -2e-6, 3e-6])
    turned = F.copy()
    turned[0, :3, :3] = matrix_from_rvec(w) @ F[0, :3, :3]
    lever = F[0, :3, :3] @ (X[:3, :3] @ c + X[:3, 3])
    np.testing.assert_allclose(chain_errors("eye_to_hand", F, turned, X, c)[0], np.cross(w, lever), atol=1e-9)


def _cell(mount: str, seed: int, locations: int = 2, stops: int = 6) -> tuple:
    sc = build_scene(scenario_from_dict({"path": {"stops": stops}, "rail": {"locations": locations},
                                         "robot": {"enabled": True, "mount": mount}}), seed)
    truth = robot_truth(sc)
    rng = np.random.default_rng([seed, 7])
    obj = sc.board.object_points()
    views = {lab: [ViewCorrespondence(sc.stop_ids[v.i], geometry.project(sc.model, v.cam_from_board, obj)
                                      + rng.normal(0, 0.03, (len(obj), 2)), obj) for v in sc.views[k]]
             for k, lab in enumerate(sc.labels)}
    flange = {lab: truth.base_from_flange_reported for lab in sc.labels}
    return sc, truth, views, flange


@pytest.mark.parametrize("mount, locations", [("eye_to_hand", 2), ("eye_in_hand", 1)])
def test_the_overall_error_is_the_papers_formula_and_its_interval_holds_the_truth(mount: str,
                                                                                  locations: int) -> None:
    sc, truth, views, flange = _cell(mount, seed=11, locations=locations)
    spec = sc.scenario.robot
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size, mount=mount,
                         robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg))
    j = res.joint
    assert j.source == "joint" and j.robot_correction is not None, j.warnings
    F = truth.base_from_flange_reported
    c = sc.board.centre_board()
    stops = tuple(sc.stop_ids[v.i] for v in sc.views[0])
    ov = overall_error(j, LocationData(sc.labels[0], stops, [], [], np.zeros((0, 4, 4)), base_from_flange=F), c)
    la = j.locations[0]
    assert la.base_from_cam is not None and j.flange_from_board is not None
    # the chain's error is the paper's, camera-seen minus robot-predicted centre, over the chain's own poses
    if mount == "eye_to_hand":
        paper = centre_errors(la.base_from_cam, j.flange_from_board, F, la.cam_from_board, c)
    else:
        paper = np.einsum("nij,nj->ni", F[:, :3, :3], centre_errors(la.base_from_cam, j.flange_from_board,
                                                                     invert_rigid(F), la.cam_from_board, c))
    np.testing.assert_allclose(ov.errors_mm, paper, atol=1e-9)
    board_true = truth.flange_from_board if mount == "eye_to_hand" else truth.base_from_board
    true_overall = float(np.linalg.norm(chain_errors(mount, F, truth.base_from_flange_true, board_true, c),
                                        axis=1).mean())
    print(f"{mount}: overall {ov.overall_mm:.4f} mm, σ {ov.sd_mm:.4f}, 95 % {ov.interval_mm}, truth {true_overall:.4f}")
    assert ov.interval_mm[0] <= true_overall <= ov.interval_mm[1], (ov, true_overall)
    assert 0 < ov.sd_mm < ov.interval_mm[1] - ov.interval_mm[0]
    # the interval is the robot's error at the centre, not the camera's: far below the sequential overall error
    assert ov.interval_mm[1] < 10 * spec.position_noise_mm


def test_without_a_robot_prior_there_is_no_overall_error_to_give() -> None:
    sc, truth, views, flange = _cell("eye_to_hand", seed=12, locations=1, stops=5)
    res = hand_eye_joint(views, flange, sc.board, sc.model.image_size)
    data = LocationData(sc.labels[0], tuple(sc.stop_ids), [], [], np.zeros((0, 4, 4)),
                        base_from_flange=truth.base_from_flange_reported)
    with pytest.raises(InvalidInputError, match="corrected no flange pose"):
        overall_error(res.joint, data, sc.board.centre_board())
