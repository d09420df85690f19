"""The laser tracker in the joint adjustment (`vantage.core.joint_tracker`): tracker_from_base and the SMR point as
unknowns beside the eye-to-hand chain, on simulated cells (projected corners with noise, tracker σ 0.02 mm), against
the truth; the straight-line path that cannot determine the rotation; the Jacobian's sparsity; the refusals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vantage.core.calibration import ViewCorrespondence
from vantage.core.joint_adjustment import Blocks, LocationData, RobotSigma, _Problem
from vantage.core.joint_errors import registration_error
from vantage.core.joint_handeye import corner_ids, hand_eye_joint
from vantage.core.joint_tracker import TrackerData
from vantage.core.registration import kabsch
from vantage.core.simulate import build_scene, geometry, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.errors import InvalidInputError


def _cell(path: str, seed: int, px: float, smr_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
          locations: int = 3, stops: int = 8, mount: str = "eye_to_hand") -> tuple:
    sc = build_scene(scenario_from_dict({"path": {"stops": stops, "kind": path}, "rail": {"locations": locations},
                                         "robot": {"enabled": True, "mount": mount},
                                         "tracker": {"smr_offset_mm": list(smr_offset_mm)}}), seed)
    truth = robot_truth(sc)
    rng = np.random.default_rng([seed, 7])
    obj = sc.board.object_points()
    views = {lab: [ViewCorrespondence(sc.stop_ids[v.i], geometry.project(sc.model, v.cam_from_board, obj)
                                      + rng.normal(0, px, (len(obj), 2)), obj) for v in sc.views[k]]
             for k, lab in enumerate(sc.labels)}
    return sc, truth, views, {lab: truth.base_from_flange_reported for lab in sc.labels}


def _joint(sc, truth, views, flange):
    return hand_eye_joint(views, flange, sc.board, sc.model.image_size,
                          tracker=dict(zip(sc.stop_ids, sc.smr_tracker, strict=True)),
                          robot_repeatability=(truth.spec.position_noise_mm, truth.spec.rotation_noise_deg))


def _truth_at_smr(sc, truth, T: np.ndarray) -> np.ndarray:
    """‖T·q − T_true·q‖ (n,) mm at the true SMR points q (robot base frame)."""
    T_true = sc.tracker_from_world @ truth.world_from_base
    q = (np.linalg.inv(truth.world_from_base) @ np.c_[sc.smr_world, np.ones(len(sc.smr_world))].T)[:3].T
    return np.linalg.norm(q @ T[:3, :3].T + T[:3, 3] - (q @ T_true[:3, :3].T + T_true[:3, 3]), axis=1)


def _readings(sc, truth, stops: list[str]) -> TrackerData:
    idx = [sc.stop_ids.index(s) for s in stops]
    return TrackerData(tuple(stops), sc.smr_tracker[idx], truth.base_from_flange_reported[idx], 0.02, 0.03,
                       sc.board.centre_board())


@pytest.mark.parametrize("seed, px", [(0, 0.01), (2, 0.03), (4, 0.05)])
def test_pick_and_place_determines_tracker_from_base_and_the_smr_point(seed: int, px: float) -> None:
    """3 locations × 8 stops, corners σ `px`: tracker_from_base within 0.06 mm of the truth at the SMR points and
    within 2σ of its own covariance, the SMR point within 0.06 mm, the misfit the tracker's own noise (mean ‖e‖ of
    N(0, 0.02² I) is 0.032 mm; fitted 0.02–0.04), and the registration error's 95 % interval holds the true chain's
    error (seen: 0.020–0.062, 0.025–0.055, 0.021–0.032 mm over seeds 0–5)."""
    sc, truth, views, flange = _cell("pickplace", seed, px)
    res = _joint(sc, truth, views, flange).joint
    tr = res.tracker
    assert res.source == "joint" and tr is not None and tr.source == "joint", (res.warnings, tr)
    assert tr.message is None and tr.singular_ratios[-1] > 0.05, tr.singular_ratios
    at_smr = _truth_at_smr(sc, truth, tr.tracker_from_base)
    smr_err = float(np.linalg.norm(tr.smr_board_mm - sc.board.centre_board()))
    misfit = float(np.linalg.norm(tr.residuals_mm, axis=1).mean())
    print(f"seed {seed}, {px} px: tracker_from_base at the SMR points {at_smr.mean():.4f} mm (σ "
          f"{tr.sd_at_points_mm:.4f}), SMR {smr_err:.4f} mm (σ {np.linalg.norm(tr.sd_smr_mm):.4f}), misfit "
          f"{misfit:.4f} mm")
    assert at_smr.mean() < 0.06 and at_smr.mean() < 2 * tr.sd_at_points_mm, (at_smr, tr.sd_at_points_mm)
    assert smr_err < 0.06 and smr_err < 3 * float(np.linalg.norm(tr.sd_smr_mm)), (smr_err, tr.sd_smr_mm)
    assert 0.02 < misfit < 0.04, misfit
    reg = registration_error(res, _readings(sc, truth, tr.stops))
    idx = [sc.stop_ids.index(s) for s in tr.stops]
    true_mm = float(np.linalg.norm(sc.smr_tracker[idx] - sc.smr_tracker_true[idx], axis=1).mean())
    assert reg.overall_mm == pytest.approx(misfit)
    assert reg.interval_mm[0] <= true_mm <= reg.interval_mm[1], (reg, true_mm)


def test_an_smr_off_the_board_centre_is_found_where_the_sequential_registration_assumes_the_centre() -> None:
    """An SMR nest 12, −8, 20 mm from the board centre: the sequential registration (robot-predicted board centres
    onto the readings) misfits by ≈ 9 mm; the joint adjustment finds the point within 0.06 mm and fits the readings
    to their noise."""
    offset = (12.0, -8.0, 20.0)
    sc, truth, views, flange = _cell("pickplace", 1, 0.02, smr_offset_mm=offset)
    he = _joint(sc, truth, views, flange)
    tr = he.joint.tracker
    assert tr is not None and tr.source == "joint"
    found = tr.smr_board_mm - sc.board.centre_board()
    np.testing.assert_allclose(found, offset, atol=0.06)
    idx = [sc.stop_ids.index(s) for s in tr.stops]
    c = np.append(sc.board.centre_board(), 1.0)
    q = np.array([(truth.base_from_flange_reported[i] @ he.sequential_flange_from_board @ c)[:3] for i in idx])
    R, t = kabsch(q, sc.smr_tracker[idx])
    sequential = float(np.linalg.norm(q @ R.T + t - sc.smr_tracker[idx], axis=1).mean())
    joint = float(np.linalg.norm(tr.residuals_mm, axis=1).mean())
    print(f"SMR found at {np.round(found, 4).tolist()} mm; misfit joint {joint:.4f} mm, sequential {sequential:.3f} mm")
    assert sequential > 5.0 and joint < 0.04, (sequential, joint)
    assert _truth_at_smr(sc, truth, tr.tracker_from_base).mean() < 0.06


def test_the_straight_line_path_leaves_the_tracker_out_with_a_warning() -> None:
    """The simulator's default path is a straight line: no reading moves under a rotation of tracker_from_base
    about it, so the readings are left out (the hand-eye chain is still adjusted) and the warning says why."""
    sc, truth, views, flange = _cell("linear", 0, 0.03)
    res = _joint(sc, truth, views, flange).joint
    tr = res.tracker
    assert res.source == "joint" and res.covariance is not None
    assert tr is not None and tr.source == "sequential" and tr.tracker_from_base is None
    assert tr.singular_ratios[-1] < 1e-3, tr.singular_ratios
    assert tr.message is not None and "rotation of tracker_from_base" in tr.message and "collinear" in tr.message
    assert tr.message in res.warnings
    assert not any(n.startswith(("tracker_from_base", "smr")) for n in res.parameter_names)
    with pytest.raises(InvalidInputError, match="registration error"):
        registration_error(res, _readings(sc, truth, tr.stops))


def test_the_sparsity_pattern_holds_every_dependency_of_a_reading() -> None:
    """Finite differences by colour group are only right when the pattern names every column a row depends on:
    the dense Jacobian of the residuals (corners, the robot's priors, the readings) has no entry outside it."""
    sc, truth, views, flange = _cell("pickplace", 3, 0.03, locations=2, stops=6)
    j = _joint(sc, truth, views, flange).joint
    assert j.tracker is not None and j.tracker.tracker_from_base is not None
    locs = [LocationData(lab, tuple(v.name for v in views[lab]), [v.image_points_px for v in views[lab]],
                         [corner_ids(v.object_points_mm, sc.board) for v in views[lab]], loc.cam_from_board,
                         base_from_flange=flange[lab], base_from_cam=loc.base_from_cam)
            for lab, loc in zip(sc.labels, j.locations, strict=True)]
    readings = dataclasses.replace(_readings(sc, truth, j.tracker.stops),
                                   tracker_from_base0=j.tracker.tracker_from_base)
    pb = _Problem(locs, sc.board.object_points(), [j.locations[0].intrinsics], True, sc.model.dist_model, Blocks(),
                  j.flange_from_board, RobotSigma(0.01, 0.002, 0.03), "eye_to_hand", readings)
    x = pb.start() + np.random.default_rng(5).normal(0, 1e-4, pb.n)
    r0 = pb.residuals(x)
    pattern = pb.sparsity().toarray().astype(bool)
    outside = 0.0
    for c in range(pb.n):
        e = np.zeros(pb.n)
        e[c] = 1e-6
        col = (pb.residuals(x + e) - r0) / 1e-6
        outside = max(outside, float(np.max(np.abs(col[~pattern[:, c]]), initial=0.0)))
    assert pattern.shape == (len(r0), pb.n) and outside == 0.0, outside
    tracker_rows = slice(pb.m_reprojection + pb.m_prior, pb.m)
    assert pattern[tracker_rows, pb.slices["smr"]].all() and pattern[tracker_rows, pb.slices["tracker_from_base"]].all()


def test_tracker_readings_are_refused_eye_in_hand_and_without_enough_readings() -> None:
    sc, truth, views, flange = _cell("pickplace", 0, 0.03, locations=1, stops=6, mount="eye_in_hand")
    with pytest.raises(InvalidInputError, match="eye_in_hand chain"):
        hand_eye_joint(views, flange, sc.board, sc.model.image_size, mount="eye_in_hand",
                       tracker=dict(zip(sc.stop_ids, sc.smr_tracker, strict=True)))
    with pytest.raises(InvalidInputError, match="at least 4 readings"):
        TrackerData(("a", "b", "c"), np.zeros((3, 3)), np.tile(np.eye(4), (3, 1, 1)), 0.02, 0.03, np.zeros(3))
    with pytest.raises(InvalidInputError, match="must be positive"):
        TrackerData(tuple("abcd"), np.zeros((4, 3)), np.tile(np.eye(4), (4, 1, 1)), 0.0, 0.03, np.zeros(3))
