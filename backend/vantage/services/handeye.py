"""Hand-eye use cases: the robot poses of a session, each location's hand-eye calibration, and its report.

Frames and units as in `vantage.core.handeye`: base_from_flange (robot base frame, mm) per stop from
robot.csv, cam_from_board (OpenCV camera frame, mm) per view from the calibration; the result per
location is base_from_cam and flange_from_board (4×4, mm) with the robot-based detection error (base
frame, mm). When the session also has tracker readings, `tracker_from_base` registers the robot's
predicted board centres to the tracker's, which says how far the robot's kinematics can be trusted.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from vantage.core import handeye as he_core
from vantage.core import handeye_checks, robot_frames
from vantage.core import registration as reg_core
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.handeye_intrinsics import intrinsics_drift_check
from vantage.core.result import LocationResult
from vantage.core.robot_pose import FlangePoses, RobotPoses, mount_of
from vantage.core.robot_pose_files import capture_order
from vantage.core.rotation import matrix_from_rvec, rvec_from_matrix
from vantage.errors import InvalidInputError
from vantage.store.models import CameraLocation, RobotPose
from vantage.store.models import Session as SessionRow
from vantage.store.results import handeye_of, put_handeye, view_result

#: (stop, rvec (3,) rad, tvec (3,) mm, detected corners (N, 2) px or None) of one used view.
ViewData = tuple[str, np.ndarray, np.ndarray, np.ndarray | None]


def put_robot(session: SessionRow, poses: RobotPoses, name: str | None) -> None:
    """Store robot.csv's flange poses on `session` (a stop given again replaces its pose), with their mount and
    declared repeatability."""
    session.robot_rotation = poses.rotation
    session.robot_mount = poses.mount
    if name is not None:
        session.robot_name = name
    if poses.repeatability is not None:  # an extension without its own declaration keeps the session's
        session.robot_repeatability = {"translation_mm": float(poses.repeatability[0]),
                                       "rotation_deg": float(poses.repeatability[1])}
    existing = {p.stop_id: p for p in session.robot_poses}
    for i, (stop, rvec) in enumerate(zip(poses.stops, stored_rvecs(poses), strict=True)):
        row = existing.get(stop)
        if row is None:
            row = RobotPose(stop_id=stop, x_mm=0.0, y_mm=0.0, z_mm=0.0, rvec=[])
            session.robot_poses.append(row)
        row.x_mm, row.y_mm, row.z_mm = (float(v) for v in poses.base_from_flange[i, :3, 3])
        row.rvec = rvec


def stored_rvecs(poses: RobotPoses) -> list[list[float]]:
    """The rotation vector (rad) `put_robot` stores per stop of `poses`: the file's own when it wrote rotation
    vectors (robot.csv in axis_angle_rad, as an export writes it: the re-import stores the very numbers), else
    the rotation vector of each base_from_flange's rotation."""
    if poses.rvecs is not None:
        return [[float(v) for v in r] for r in poses.rvecs]
    return [rvec_from_matrix(T[:3, :3]).tolist() for T in poses.base_from_flange]


def as_stored(poses: RobotPoses) -> RobotPoses:
    """`poses` with each base_from_flange (4, 4), mm, as `put_robot` stores it and `robot_of` reads it back
    (rotation through its rotation vector): the import computes with the bits a re-solve of the session reads, so
    the two give the same hand-eye (the joint adjustment's stopping rule would otherwise turn the rotation's
    1e-16 round trip into differences of 1e-8 and another iteration count)."""
    F = np.array(poses.base_from_flange, dtype=np.float64)
    for T, rvec in zip(F, stored_rvecs(poses), strict=True):
        T[:3, :3] = matrix_from_rvec(np.asarray(rvec, dtype=np.float64))
        T[3] = (0.0, 0.0, 0.0, 1.0)
    return dataclasses.replace(poses, base_from_flange=F)


def robot_of(session: SessionRow) -> FlangePoses:
    """stop → base_from_flange (4, 4), mm, of the stored robot poses, with the session's mount and declared
    repeatability (σ per axis, mm and deg; None when session.json did not declare it), and how a pose file's
    units were read (the first stored hand-eye's `pose_units`): the poses are stored as read, so a detected unit
    the import's motions rescaled is rescaled again by every later solve (re-solve, added calibration,
    extension) rather than refused as declared."""
    rep = session.robot_repeatability
    out = FlangePoses(mount=session.robot_mount, repeatability=None if not rep else
                      (float(rep["translation_mm"]), float(rep["rotation_deg"])))
    units = next((u for loc in session.locations if loc.hand_eye is not None
                  for u in [loc.hand_eye.result.get("pose_units")] if isinstance(u, dict)), None)
    if units is not None:
        out.units_note = units.get("note")
        out.units_declared = units.get("rescaled_by", 1.0) == 1.0
    for p in session.robot_poses:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = matrix_from_rvec(p.rvec), (p.x_mm, p.y_mm, p.z_mm)
        out[p.stop_id] = T
    return out


def views_of_outcome(result: LocationResult) -> list[ViewData]:
    """The used views (detected, not excluded, with a pose) of a location's result."""
    return [(v.stop, np.asarray(v.rvec), np.asarray(v.tvec_mm), v.corners_px) for v in result.used_views()]


def views_of_location(location: CameraLocation) -> list[ViewData]:
    """The used views of a stored location (detected, not excluded, with a pose)."""
    views = [view_result(v) for v in location.views]
    return [(v.stop, np.asarray(v.rvec), np.asarray(v.tvec_mm), v.corners_px) for v in views if v.posed]


def solve(board: Board, model: CameraModel, views: list[ViewData], robot: Mapping[str, np.ndarray],
          tracker: dict[str, np.ndarray] | None = None,
          intrinsics_std: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """The hand-eye result of one location as the report's `handeye` dict, or None without robot poses.

    Uses the views whose stop has a robot pose; fewer than 3 such stops, or every solver failing, give
    `{"message": ...}` instead of a result. Corners are the detected ones when every view has them,
    else the poses' own projections (an imported calibration). `intrinsics_std` (the calibration's 1σ
    of fx, fy, cx, cy, px) adds `intrinsics_sd`: the intrinsics are held fixed, so their error passes
    into base_from_cam untouched — a principal-point error σ_c turns it by σ_c/f rad, a focal error
    σ_f/f moves it along the line of sight by σ_f/f × the boards' depth. The mount (eye_to_hand or
    eye_in_hand) is `robot`'s own when it is a `FlangePoses` (`robot_of`, `RobotPoses.by_stop`).
    """
    if not robot:
        return None
    mount, declared = mount_of(robot)
    shared = [v for v in views if v[0] in robot]
    missing = sorted(v[0] for v in views if v[0] not in robot)
    base: dict[str, Any] = {"stops_without_robot_pose": missing}
    if len(shared) < he_core.MIN_STOPS:
        return {**base, "message": f"hand-eye calibration needs at least {he_core.MIN_STOPS} stops with both a "
                                   f"board pose and a robot pose, {len(shared)} have both"}
    stops = [v[0] for v in shared]
    C = np.array([_pose(v[1], v[2]) for v in shared])
    F = np.array([robot[s] for s in stops])
    corners = None
    # the observed corners, by id (a partial ChArUco or cut view has NaN rows for the corners it does not see);
    # the poses' projections stand in only when a view has no corners at all (an imported calibration)
    if all(v[3] is not None and len(v[3]) == board.n_corners for v in shared):
        corners = np.array([v[3] for v in shared], dtype=np.float64)
    # robot.csv declares mm in its column names, as does a pose file's declared unit: those are never rescaled,
    # only refused; a pose file's detected unit is confirmed (or rescaled) from the motions
    units_note = getattr(robot, "units_note", None)
    pre = handeye_checks.prepare(F, C, mount, declared, units_declared=getattr(robot, "units_declared", True))
    checks = [c.to_dict() for c in pre.checks]
    if units_note is not None:
        base["pose_units"] = {"note": units_note, "rescaled_by": pre.scale}
    if pre.refusal is not None:
        return {**base, "message": f"hand-eye not solved: {pre.refusal}", "checks": checks,
                "verdict": handeye_checks.verdict(pre.checks, None, None)}
    mount = pre.mount
    if pre.scale != 1.0:
        F = F.copy()
        F[:, :3, 3] *= pre.scale
    try:
        result = he_core.solve_hand_eye(stops, F, C, board.object_points(), model.K, model.dist,
                                        board.centre_board(), corners, mount=mount, loo="exact")
    except InvalidInputError as exc:
        return {**base, "message": str(exc), "checks": checks}
    after = handeye_checks.after_solve(result.stops, result.errors_mm, result.cam_pose, result.loo_cam_poses,
                                       result.sd_translation_mm, result.loo_errors_mm)
    order = [stops.index(s) for s in capture_order(stops)]
    # each third's calibration starts from its views' poses under the location's model (the views' own)
    poses = (np.array([shared[i][1] for i in order], dtype=np.float64).reshape(-1, 3),
             np.array([shared[i][2] for i in order], dtype=np.float64).reshape(-1, 3))
    after += (intrinsics_drift_check(tuple(stops[i] for i in order), board.object_points(),
                                     None if corners is None else corners[order], model.K, model.dist,
                                     model.image_size, poses),)
    out = {**base, **result.to_dict()}
    out["checks"] = checks + [c.to_dict() for c in after]
    out["verdict"] = handeye_checks.verdict(pre.checks + after, result.overall_mm, result.rotation_diversity_deg)
    parent, child = robot_frames.mount_frames(mount)
    out["camera_frames"] = {"parent": parent, "child": child, **robot_frames.describe(result.cam_pose)}
    out["exports"] = robot_frames.exports(result.cam_pose, parent, child)
    if missing:
        out["warnings"].append(f"stop(s) {', '.join(missing[:8])} have no robot pose and were left out")
    # eye-in-hand: the board stands still, so the robot predicts one board centre and there is nothing to register
    out["tracker_from_base"] = _tracker_from_base(result, F, board, tracker or {}) if mount == "eye_to_hand" else None
    out["intrinsics_sd"] = intrinsics_sd(model.fx, model.fy, intrinsics_std or {}, float(np.mean(C[:, 2, 3])))
    safe: dict[str, Any] = he_core.json_safe(out)
    return safe


def intrinsics_sd(fx: float, fy: float, std: Mapping[str, Any], depth_mm: float) -> dict[str, Any] | None:
    """The intrinsics' share of the camera transform's σ: `fx`, `fy` px, `std` the calibration's 1σ of fx,
    cx, cy (px), `depth_mm` the boards' mean depth (camera z, mm); rotation deg, translation mm."""
    if not all(isinstance(std.get(k), int | float) for k in ("fx", "cx", "cy")):
        return None
    rot = math.degrees(math.hypot(std["cx"] / fx, std["cy"] / fy))
    return {"rotation_deg": rot, "translation_mm": std["fx"] / fx * depth_mm,
            "method": "first order from the calibration's 1σ of fx, cx, cy (a lower bound: resampling "
                      "spreads are larger)"}


def _pose(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = matrix_from_rvec(rvec), tvec
    return T


def _tracker_from_base(result: he_core.HandEyeResult, F: np.ndarray, board: Board,
                       tracker: dict[str, np.ndarray]) -> dict[str, Any] | None:
    """Registration of the robot-predicted board centres (base frame) onto the tracker's, mm."""
    c = np.append(board.centre_board(), 1.0)
    predicted = {s: (F[i] @ result.flange_from_board @ c)[:3] for i, s in enumerate(result.stops)}
    shared = sorted(set(predicted) & set(tracker))
    if len(shared) < 3:
        return None
    q = np.array([predicted[s] for s in shared])
    p = np.array([tracker[s] for s in shared])
    sv = reg_core.centred_singular_values(q)
    if sv[0] <= 0 or sv[1] / sv[0] < reg_core.COLLINEAR_RATIO:
        return {"message": f"the robot's board centres are (nearly) collinear (singular values "
                           f"{', '.join(f'{v:.4g}' for v in sv)} mm): tracker_from_base is not determined"}
    R, t = reg_core.kabsch(q, p)  # closed form; no leave-one-out here: it is a check of the robot, not a result
    norms = np.linalg.norm(q @ R.T + t - p, axis=1)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return {"matrix": T.tolist(), "n_stops": len(shared), "overall_mm": float(norms.mean()),
            "rms_mm": float(np.sqrt(np.mean(norms**2))), "max_mm": float(norms.max()),
            "singular_values_mm": sv.tolist(),
            "per_stop": [{"stop": s, "norm_mm": float(n)} for s, n in zip(shared, norms, strict=True)],
            "meaning": "the robot's predicted board centres (base frame) registered to the tracker's: its "
                       "error is the robot's kinematic error plus the tracker's"}


def apply(location: CameraLocation, result: dict[str, Any] | None) -> None:
    """Write a `solve` result into `location`'s rows (None removes an earlier one): `store.results.put_handeye`."""
    put_handeye(location, result)


def report_dict(location: CameraLocation) -> dict[str, Any] | None:
    """The report's `handeye` entry of a location, with the tracker-based error beside it when there is one."""
    out = handeye_of(location)
    if out is None:
        return None
    reg = next((r for r in location.registrations if r.n_frames == 1), None)
    out["tracker_overall_mm"] = reg.overall_mm if reg is not None else None
    robot = location.session
    out["robot"] = {"name": robot.robot_name, "rotation": robot.robot_rotation,
                    "mount": robot.robot_mount, "n_poses": len(robot.robot_poses)}
    return out
