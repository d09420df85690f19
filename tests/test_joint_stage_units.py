"""The joint stage (`vantage.services.joint_stage.adjust_measured`) on a pose file whose detected unit the motions
rescaled (`pose_units.rescaled_by`, `services.handeye.solve`): the same cell read in mm and read in metres (rescaled
×1000 by the sequential hand-eye) gives the same joint numbers, the tracker's included. Projected corners of a
simulated eye-to-hand pick-and-place cell (2 locations × 6 stops), no rendering."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest

from tests.factories import BOARD, add_robot_poses, flanges_seeing, make_synthetic_session
from vantage.core.calibration_types import CalibrationOptions
from vantage.core.handeye_solvers import rotation_angle_deg
from vantage.core.robot_pose import FlangePoses
from vantage.core.simulate import build_scene, geometry, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.services import handeye as handeye_svc
from vantage.services.analysis import solve_location
from vantage.services.joint_stage import adjust_measured
from vantage.services.pipeline.measure import hand_eye
from vantage.services.resolve import resolve_session
from vantage.store.models import Session as SessionRow
from vantage.store.results import location_result


@pytest.fixture(scope="module")
def cell() -> tuple:
    """(board, per-location results, stop → base_from_flange mm, stop → SMR reading, tracker frame mm)."""
    sc = build_scene(scenario_from_dict({"path": {"stops": 6, "kind": "pickplace"}, "rail": {"locations": 2},
                                         "robot": {"enabled": True, "mount": "eye_to_hand"}}), 3)
    truth = robot_truth(sc)
    rng = np.random.default_rng(3)
    obj = sc.board.object_points()
    results = []
    for k, label in enumerate(sc.labels):
        corners = {sc.stop_ids[v.i]: geometry.project(sc.model, v.cam_from_board, obj)
                   + rng.normal(0, 0.05, (len(obj), 2)) for v in sc.views[k]}
        results.append(solve_location(label, sc.board, corners, sc.model.image_size, {}, CalibrationOptions(),
                                      resample=0, delta_y_sigma=False))
    robot_mm = dict(zip(sc.stop_ids, truth.base_from_flange_reported, strict=True))
    tracker = dict(zip(sc.stop_ids, sc.smr_tracker, strict=True))
    return sc.board, results, robot_mm, tracker


def _scaled(robot_mm: dict[str, np.ndarray], scale: float) -> dict[str, np.ndarray]:
    """`robot_mm` (stop → base_from_flange 4×4 mm) with the translations multiplied by `scale`."""
    out = {s: F.copy() for s, F in robot_mm.items()}
    for F in out.values():
        F[:3, 3] *= scale
    return out


def _joint(cell: tuple, read: dict[str, np.ndarray]) -> tuple[list[dict[str, Any]], float]:
    """Every location's joint hand-eye dict with the robot poses `read` (stop → 4×4, a detected unit, so the
    sequential hand-eye may rescale them), and the `rescaled_by` the sequential solve wrote."""
    board, results, _, tracker = cell
    robot = FlangePoses(read, mount="eye_to_hand", units_note="mm (detected from the values)", units_declared=False)
    measured = [(r, None, hand_eye(board, r, robot, tracker)) for r in results]
    rescaled = {he["pose_units"]["rescaled_by"] for _, _, he in measured if he is not None}
    assert len(rescaled) == 1, rescaled
    out = adjust_measured(board, measured, robot, shared=True, tracker=tracker)
    return [he for _, _, he in out if he is not None], rescaled.pop()


def test_poses_rescaled_from_metres_give_the_joint_numbers_of_the_same_poses_in_mm(cell) -> None:
    """(a) poses in mm, rescaled_by 1; (b) the same poses in metres, rescaled_by 1000 by the sequential solve: the
    joint adjustment (camera and board transforms, errors, σ, the tracker's registration) is the same. The mm poses
    of (a) carry the rounding of (b)'s ×0.001 ×1000 (a few 1e-16 relative), so the two solves are the same to the
    bit; without that rounding the optimiser stops one iteration apart, within ~1e-5 of its figures."""
    robot_mm = cell[2]
    metres, by_m = _joint(cell, _scaled(robot_mm, 0.001))
    rounded = {s: F.copy() for s, F in robot_mm.items()}
    for F in rounded.values():
        F[:3, 3] = F[:3, 3] * 0.001 * 1000.0
    mm, by_mm = _joint(cell, rounded)
    assert by_mm == 1.0 and by_m == pytest.approx(1000.0)
    assert len(mm) == len(metres) == 2
    for a, b in zip(mm, metres, strict=True):
        assert a["adjustment"]["source"] == b["adjustment"]["source"] == "joint", (a["adjustment"], b["adjustment"])
        for key in ("base_from_cam", "flange_from_board"):
            np.testing.assert_allclose(b[key], a[key], rtol=1e-12, atol=1e-9, err_msg=key)
        for key in ("overall_mm", "rms_mm", "max_mm", "ex_mm", "ey_mm", "ez_mm"):
            assert b[key] == pytest.approx(a[key], rel=1e-9), key
        assert b["adjustment"]["rms_px"] == pytest.approx(a["adjustment"]["rms_px"], rel=1e-9)
        np.testing.assert_allclose(b["adjustment"]["base_from_cam_sd"]["translation_mm"],
                                   a["adjustment"]["base_from_cam_sd"]["translation_mm"], rtol=1e-9)
        ta, tb = a["adjustment"]["tracker"], b["adjustment"]["tracker"]
        assert ta["source"] == tb["source"] == "joint", (ta["message"], tb["message"])
        np.testing.assert_allclose(tb["tracker_from_base"], ta["tracker_from_base"], rtol=1e-12, atol=1e-9)
        assert tb["overall_mm"] == pytest.approx(ta["overall_mm"], rel=1e-9)
    # and the poses as given in mm agree with both to the optimiser's tolerance (10 nm, 1e-4 of the σ)
    exact, _ = _joint(cell, robot_mm)
    for a, b in zip(exact, metres, strict=True):
        np.testing.assert_allclose(b["base_from_cam"], a["base_from_cam"], atol=1e-5)
        assert b["overall_mm"] == pytest.approx(a["overall_mm"], abs=1e-5)


def test_a_resolve_rescales_stored_poses_as_the_import_did_and_adjusts_them_jointly(db_factory, migrated) -> None:
    """A stored session whose robot poses are in metres (stored as read; the import's hand-eye rescaled them ×1000
    and said so in `pose_units`), `analysis.adjustment: joint`: the re-solve rescales them again (not refused as
    declared mm) and the joint adjustment sees them in mm: the camera within 4σ (its own covariance) of where
    the synthetic cell has it (a 2-location cell of small motions: σ 0.5–1.7 mm, 0.02–0.11°)."""
    truth = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2"))
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = cv2.Rodrigues(np.radians([0.0, 0.0, 20.0]))[0], (10.0, -20.0, 100.0)
    metres = _scaled(flanges_seeing(truth, X), 0.001)
    note = "poses.txt: positions read as millimetres (detected)"
    with db_factory() as db, db.begin():
        session = db.get(SessionRow, truth.session_id)
        assert session is not None
        session.analysis = {"adjustment": "joint", "intrinsics": "shared"}
        add_robot_poses(session, metres)
        db.flush()
        robot = handeye_svc.robot_of(session)
        robot.units_note, robot.units_declared = note, False  # as the import read the pose file
        for loc in session.locations:
            result = location_result(loc)
            handeye_svc.apply(loc, hand_eye(BOARD, result, robot, {}))
            assert loc.hand_eye.result["pose_units"]["rescaled_by"] == pytest.approx(1000.0)
    with db_factory() as db, db.begin():
        session = db.get(SessionRow, truth.session_id)
        resolve_session(session, migrated.data_dir, resample=0)
    with db_factory() as db:
        session = db.get(SessionRow, truth.session_id)
        for loc in session.locations:
            he = loc.hand_eye.result
            assert "message" not in he, he.get("message")
            assert he["pose_units"] == {"note": note, "rescaled_by": pytest.approx(1000.0)}
            assert he["adjustment"]["source"] == "joint", he["adjustment"]
            r_wc, t_wc = truth.world_from_cam[loc.label]
            sd = he["adjustment"]["base_from_cam_sd"]  # the joint covariance's σ (mm, deg)
            found = np.asarray(he["base_from_cam"])
            assert np.all(np.abs(found[:3, 3] - t_wc) < 4 * np.asarray(sd["translation_mm"])), (found, t_wc, sd)
            assert rotation_angle_deg(found[:3, :3], r_wc) < 4 * np.linalg.norm(sd["rotation_deg"]), sd
