"""`vantage handeye`: the hand-eye calibration of one camera (eye-to-hand or eye-in-hand, `--mount`) from
its board poses and robot.csv.

CAMERA_POSES.json is what `vantage calibrate --json` prints: the intrinsics (fx, fy, cx, cy px, dist in
OpenCV order), the board (cols × rows inner corners, square_mm) and per view `name`, `rvec` (rad) and
`tvec` (mm) — cam_from_board in the OpenCV camera frame. A view's name is its stop id in ROBOT.csv
(README "Robot poses"). Without detected corners the refinement uses the poses' own projections.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
import numpy as np

from vantage.core.board import Board
from vantage.core.handeye import FRAMES, MOUNTS, solve_hand_eye
from vantage.core.handeye_checks import after_solve, prepare, verdict
from vantage.core.handeye_intrinsics import intrinsics_drift_check
from vantage.core.robot_frames import EXPORTS, describe, exports, mount_frames
from vantage.core.robot_pose import ROTATIONS, read_robot_poses
from vantage.core.robot_pose_files import POSE_FORMATS, UNITS, read_pose_file
from vantage.core.rotation import matrix_from_rvec
from vantage.errors import InvalidInputError, VantageError
from vantage.services.handeye import intrinsics_sd


def load_camera_poses(path: Path, board_spec: str | None, square_mm: float | None) -> tuple[
        np.ndarray, np.ndarray, Board, dict[str, np.ndarray]]:
    """(K (3, 3) px, dist, board, stop → cam_from_board (4, 4) mm) from a `vantage calibrate --json` file."""
    name = path.name
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InvalidInputError(f"{name}: not a readable JSON file ({exc})") from None
    if not isinstance(doc, dict):
        raise InvalidInputError(f"{name}: expected the JSON object `vantage calibrate --json` prints")
    try:
        K = np.array([[float(doc["fx"]), float(doc.get("skew") or 0.0), float(doc["cx"])],
                      [0.0, float(doc["fy"]), float(doc["cy"])], [0.0, 0.0, 1.0]])
        dist = np.asarray(doc.get("dist") or [], dtype=np.float64)
        if board_spec is not None:
            cols, rows = (int(x) for x in board_spec.lower().split("x"))
            b: dict[str, Any] | None = {"cols": cols, "rows": rows, "square_mm": square_mm}
        else:
            b = doc.get("board")
        if not b or b.get("square_mm") is None:
            raise InvalidInputError(f"{name}: no board; give --board COLSxROWS and --square-mm")
        board = Board(int(b["cols"]), int(b["rows"]), float(b["square_mm"]))
        poses: dict[str, np.ndarray] = {}
        for i, v in enumerate(doc["views"]):
            stop = str(v.get("name", f"{i + 1:02d}"))
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = matrix_from_rvec(v["rvec"]), np.asarray(v["tvec"], dtype=np.float64)
            if not np.all(np.isfinite(T)):
                raise InvalidInputError(f"{name}: view {stop!r} has a non-finite pose")
            if stop in poses:
                raise InvalidInputError(f"{name}: view {stop!r} appears twice")
            poses[stop] = T
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, InvalidInputError):
            raise
        raise InvalidInputError(f"{name}: malformed camera poses ({type(exc).__name__}: {exc}); expected fx, fy, "
                                "cx, cy, dist, board and views[].name/rvec/tvec as `vantage calibrate --json` "
                                "writes them") from None
    if not np.all(np.isfinite(K)) or not np.all(np.isfinite(dist)):
        raise InvalidInputError(f"{name}: intrinsics contain NaN or inf")
    return K, dist, board, poses


def run(camera_poses: Path, robot_csv: Path, rotation: str, board_spec: str | None = None,
        square_mm: float | None = None, mount: str | None = None, poses_format: str = "csv",
        units: str = "auto") -> dict[str, Any]:
    """The `--json` document: the hand-eye result of the stops both files have, after the checks of
    `vantage.core.handeye_checks` (direction, units, pairing; refused with the reason when they fail).
    `mount` None: found from the data. `poses_format` csv (robot.csv) or one of `POSE_FORMATS` (paired
    with the views in the order of CAMERA_POSES), `units` of those (auto, mm, m)."""
    K, dist, board, poses = load_camera_poses(camera_poses, board_spec, square_mm)
    try:
        intrinsics_std = json.loads(camera_poses.read_text(encoding="utf-8")).get("std") or {}
    except (OSError, ValueError, AttributeError):
        intrinsics_std = {}
    units_note = "robot.csv: positions in millimetres (its columns say so)"
    if poses_format == "csv":
        robot = read_robot_poses(robot_csv, rotation, mount=mount)
        units_declared = True
    else:
        pf = read_pose_file(robot_csv, poses_format, units=units, stops=list(poses), mount=mount)
        robot, units_note, units_declared = pf.poses, pf.units_note, units != "auto"
    flange = robot.by_stop()
    stops = [s for s in poses if s in flange]
    F = np.array([flange[s] for s in stops]).reshape(-1, 4, 4)
    C = np.array([poses[s] for s in stops]).reshape(-1, 4, 4)
    if len(stops) < 3:
        raise InvalidInputError(f"{len(stops)} stops have both a view and a robot pose; hand-eye needs 3 or more")
    pre = prepare(F, C, mount or "eye_to_hand", mount is not None, units_declared)
    if pre.refusal is not None:
        raise InvalidInputError(f"hand-eye not solved: {pre.refusal}")
    F = F.copy()
    F[:, :3, 3] *= pre.scale
    result = solve_hand_eye(stops, F, C, board.object_points(), K, dist, board.centre_board(), mount=pre.mount,
                            loo="exact")
    after = after_solve(result.stops, result.errors_mm, result.cam_pose, result.loo_cam_poses,
                        result.sd_translation_mm, result.loo_errors_mm)
    # camera poses carry no detected corners: the intrinsics drift needs the images (`vantage import`)
    after += (intrinsics_drift_check(result.stops, board.object_points(), None, K, dist, (0, 0)),)
    doc = result.to_dict()
    doc["intrinsics_sd"] = intrinsics_sd(K[0, 0], K[1, 1], intrinsics_std, float(np.mean(C[:, 2, 3])))
    doc["units"] = units_note + ("" if pre.scale == 1.0 else f"; then × {pre.scale:g} (the checks below)")
    doc["checks"] = [c.to_dict() for c in pre.checks + after]
    doc["verdict"] = verdict(pre.checks + after, result.overall_mm, result.rotation_diversity_deg)
    parent, child = mount_frames(pre.mount)
    doc["camera_frames"] = {"parent": parent, "child": child, **describe(result.cam_pose)}
    doc["exports"] = exports(result.cam_pose, parent, child)
    doc["stops_without_robot_pose"] = sorted(set(poses) - set(flange))
    doc["robot_stops_without_view"] = sorted(set(flange) - set(poses))
    return doc


def _print(doc: dict[str, Any]) -> None:
    cam_key, board_key = FRAMES[doc["mount"]]
    B = np.asarray(doc[cam_key])
    click.echo(f"hand-eye ({doc['mount']}) from {doc['n_stops']} stops ({doc['method']}, started from {doc['start']})")
    where = "the flange (tool0) frame" if cam_key == "flange_from_cam" else "the robot base frame"
    click.echo(f"{cam_key} (mm; the camera in {where}):")
    for row in B[:3]:
        click.echo("  " + " ".join(f"{v:12.5f}" for v in row))
    f = doc.get("camera_frames")
    if f:
        click.echo(f"  = {f['child']} in {f['parent']}: position {', '.join(f'{v:.3f}' for v in f['position_mm'])} mm; "
                   f"rpy {', '.join(f'{v:.4f}' for v in f['rpy_deg'])} deg; quaternion xyzw "
                   f"{', '.join(f'{v:.6f}' for v in f['quaternion_xyzw'])}")
    click.echo(f"{board_key} (mm):")
    for row in np.asarray(doc[board_key])[:3]:
        click.echo("  " + " ".join(f"{v:12.5f}" for v in row))
    sd = doc[f"{cam_key}_sd"]
    if sd:
        click.echo(f"  1σ (jackknife over exact leave-one-out re-solves): rotation {sd['rotation_deg']:.4f}°, "
                   "translation " + ", ".join(f"{v:.3f}" for v in sd["translation_mm"]) + " mm")
    isd = doc.get("intrinsics_sd")
    if isd:
        click.echo(f"  + the intrinsics' share (held fixed): rotation {isd['rotation_deg']:.4f}°, translation "
                   f"{isd['translation_mm']:.3f} mm along the line of sight")
        if sd:
            rot = (sd["rotation_deg"] ** 2 + isd["rotation_deg"] ** 2) ** 0.5
            t = (sum(v * v for v in sd["translation_mm"]) + isd["translation_mm"] ** 2) ** 0.5
            click.echo(f"  total 1σ: rotation {rot:.4f}°, translation {t:.3f} mm (norm)")
    sh = doc.get("split_half")
    if sh:
        click.echo(f"split-half: the two half-fits differ by {sh['difference_mm']:.3f} mm / "
                   f"{sh['difference_deg']:.4f}° (σ predicts {sh['predicted_difference_mm'] or 0:.3f} mm / "
                   f"{sh['predicted_difference_deg'] or 0:.4f}°); each half predicts the other's board centres to "
                   f"{sh['cross_prediction_mm']:.3f} mm")
    click.echo(f"robot-based error (base frame): Ex {doc['ex_mm']:.3f}  Ey {doc['ey_mm']:.3f}  Ez {doc['ez_mm']:.3f}  "
               f"overall {doc['overall_mm']:.3f}  RMS {doc['rms_mm']:.3f}  max {doc['max_mm']:.3f} mm"
               + (f"  LOO {doc['loo_overall_mm']:.3f} mm" if doc["loo_overall_mm"] is not None else ""))
    click.echo(f"{'solver':<12}{'status':<12}{'error mm':>10}{'to refined mm':>15}{'to refined °':>14}")
    for name, s in doc["solvers"].items():
        status = "outlier" if s["outlier"] else ("ok" if s["ok"] else "failed")
        if s["ok"]:
            click.echo(f"{name:<12}{status:<12}{s['overall_mm']:>10.3f}{s['translation_to_refined_mm']:>15.3f}"
                       f"{s['rotation_to_refined_deg']:>14.4f}")
        else:
            click.echo(f"{name:<12}{status:<12}  {s['reason']}")

    def fmt(v: float | None, unit: str) -> str:
        return "—" if v is None else f"{v:.3g}{unit}"

    click.echo(f"solver spread {fmt(doc['solver_spread_mm'], ' mm')} / {fmt(doc['solver_spread_deg'], '°')}; "
               f"order spread {fmt(doc['order_spread_mm'], ' mm')}; rotation diversity "
               f"{doc['rotation_diversity_deg']:.1f}°; Jacobian condition {fmt(doc['jacobian_condition'], '')}")
    if doc.get("units"):
        click.echo(f"units: {doc['units']}")
    for c in doc.get("checks") or []:
        click.echo(f"check {c['name']}: {c['status']} — {c['value']} (limit {c['limit']}); {c['message']}"
                   + ("" if c["action"] == "none" else f"; action: {c['action']}"))
    v = doc.get("verdict")
    if v:
        click.echo(f"verdict: {v['verdict']} — {v['reason']}; {v['action']}")
    for w in doc["warnings"]:
        click.echo(f"warning: {w}")
    if doc["stops_without_robot_pose"]:
        click.echo(f"left out (no robot pose): {', '.join(doc['stops_without_robot_pose'])}")


@click.command("handeye")
@click.argument("camera_poses", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.argument("robot_csv", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--rotation", type=click.Choice(ROTATIONS), default="axis_angle_rad", show_default=True,
              help="Rotation columns of ROBOT_CSV (UR axis_angle_rad, ABB quat_wxyz, KUKA euler_zyx_deg, "
                   "Fanuc euler_xyz_deg).")
@click.option("--board", "board_spec", default=None, help="Inner corners COLSxROWS, if the poses file has no board.")
@click.option("--square-mm", type=float, default=None, help="Square size, mm (with --board).")
@click.option("--poses-format", type=click.Choice(("csv", *POSE_FORMATS)), default="csv", show_default=True,
              help="ROBOT_CSV's format: robot.csv, or a file of 4×4 matrices (one row-major per line), easy_handeye "
                   "samples YAML, MoveIt Calibration samples YAML (paired with the views in file order).")
@click.option("--units", type=click.Choice(UNITS), default="auto", show_default=True,
              help="Units of a matrix/YAML pose file (robot.csv is mm).")
@click.option("--mount", type=click.Choice(MOUNTS), default=None, show_default="found from the data",
              help="eye_to_hand: the camera stands still, the board rides on the flange (base_from_cam, "
                   "flange_from_board); eye_in_hand: the camera rides on the flange (flange_from_cam, "
                   "base_from_board).")
@click.option("--export", "export_fmt", type=click.Choice(EXPORTS), default=None,
              help="Print only the camera's transform in this robot format (URDF joint, ROS 2 "
                   "static_transform_publisher command or launch file, TF YAML, 4×4 JSON/CSV, UR, KUKA, ABB).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def handeye_cmd(camera_poses: Path, robot_csv: Path, rotation: str, board_spec: str | None, square_mm: float | None,
                poses_format: str, units: str, mount: str | None, export_fmt: str | None, as_json: bool) -> None:
    """Hand-eye calibration from CAMERA_POSES.json (`vantage calibrate --json`) and the flange poses of
    ROBOT_CSV (stop,x_mm,y_mm,z_mm + rotation columns): base_from_cam (eye-to-hand) or flange_from_cam
    (eye-in-hand, `--mount eye_in_hand`)."""
    try:
        doc = run(camera_poses, robot_csv, rotation, board_spec, square_mm, mount, poses_format, units)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from exc
    if export_fmt:
        click.echo(doc["exports"][export_fmt], nl=False)
    elif as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        _print(doc)
