"""The robot in the scene: its base frame, the flange at each stop and the hand-eye chain of each location.

Eye-to-hand (the cameras stand still, the board rides on the flange): the base is placed in the world through
the first placed location that has a hand-eye result, world_from_base = world_from_cam · inv(base_from_cam);
everything else is logged in the base frame, so the hand-eye results speak for themselves (mm)::

    world/robot                       Transform3D world_from_base, axes, a label naming the location used
    world/robot/flanges               flange origins per stop (labelled by stop id) and their z axes (tool)
    world/robot/chain/LOC1            per stop: base → flange → board centre (robot) and camera → board
                                      centre (seen), as line strips; the gap between the two centres is
                                      the robot-based detection error

Eye-in-hand (the camera rides on the flange, the board stands still): the camera has no fixed place in any
world, so the robot has its own root, the base frame (z up, mm), and the camera moves with the flange along
the `stop` timeline, base → flange (the robot's pose) → camera (flange_from_cam)::

    robot                             the base frame: axes and the base's label
    robot/flanges                     flange origins per stop (labelled by stop id) and their z axes (tool)
    robot/flange                      Transform3D base_from_flange at each stop with a robot pose; axes
    robot/flange/LOC1                 Transform3D flange_from_cam (static; exact float64 copy as AnyValues
                                      flange_from_cam (16,) row-major), the camera's label
    robot/flange/LOC1/camera          Pinhole (true K, resolution; OpenCV RDF)
    robot/boards/LOC1                 Transform3D base_from_board (static; exact copy base_from_board (16,)):
                                      the board where LOC1's hand-eye puts it, {mesh,outline,corners,centre}
    robot/chain/LOC1                  per stop: base → flange → camera (robot) and camera → board centre
                                      (seen, base_from_flange · flange_from_cam · cam_from_board · c); its gap
                                      to the fixed board centre is the robot-based detection error
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from vantage_viewer.boards import send_board_geometry
from vantage_viewer.geometry import Placement, image_plane_mm
from vantage_viewer.palette import location_color
from vantage_viewer.reader import LocationData, SessionData

BASE_COLOR = (90, 90, 90)
FLANGE_AXIS_MM = 60.0
#: Root of the eye-in-hand robot scene (the base frame), outside `world`.
ROBOT_ROOT = "robot"



def mount_of(loc: LocationData) -> str:
    """The mount of a location's hand-eye result (eye_to_hand unless the result says eye_in_hand)."""
    return str((loc.handeye or {}).get("mount", "eye_to_hand"))


def eye_in_hand_locations(session: SessionData) -> list[LocationData]:
    """The locations whose hand-eye result puts their camera on the flange (they need robot poses to be shown)."""
    if not session.robot:
        return []
    return [loc for loc in session.locations if loc.handeye is not None and mount_of(loc) == "eye_in_hand"]


def _matrix(value: object) -> NDArray[np.float64]:
    return np.asarray(value, dtype=np.float64).reshape(4, 4)


def world_from_base(session: SessionData, placement: Placement) -> tuple[NDArray[np.float64], str] | None:
    """(world_from_base (4, 4) mm, the location it came through), or None when no placed eye-to-hand location
    has one."""
    for loc in session.locations:
        if loc.handeye is None or mount_of(loc) != "eye_to_hand" or loc.label not in placement.world_from_cam:
            continue
        r, t = placement.world_from_cam[loc.label]
        world_from_cam = np.eye(4)
        world_from_cam[:3, :3], world_from_cam[:3, 3] = r, t
        B = _matrix(loc.handeye["base_from_cam"])
        cam_from_base = np.eye(4)
        cam_from_base[:3, :3], cam_from_base[:3, 3] = B[:3, :3].T, -B[:3, :3].T @ B[:3, 3]
        return world_from_cam @ cam_from_base, loc.label
    return None


def _log_flanges(rec: rr.RecordingStream, root: str, session: SessionData) -> None:
    """`root/flanges`: every stop's flange origin (base frame, mm), labelled by stop id, with its tool z axis."""
    stops = sorted(session.robot)
    F = np.array([session.robot[s] for s in stops])
    rec.log(f"{root}/flanges", rr.Points3D(F[:, :3, 3], radii=[2.5], colors=[BASE_COLOR], labels=stops,
                                           show_labels=False),
            rr.Arrows3D(origins=F[:, :3, 3], vectors=FLANGE_AXIS_MM * F[:, :3, 2], colors=[(0, 90, 220)]), static=True)


def log_robot(rec: rr.RecordingStream, session: SessionData, placement: Placement) -> None:
    """Eye-to-hand: the robot base placed in the world, its flanges and every eye-to-hand location's chain
    (nothing without robot poses or a placed location with a hand-eye result)."""
    placed = world_from_base(session, placement)
    if placed is None or not session.robot:
        return
    T, via = placed
    rec.log("world/robot", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), rr.TransformAxes3D(150.0),
            rr.Points3D([[0.0, 0.0, 0.0]], radii=[4.0], colors=[BASE_COLOR],
                        labels=[f"robot base (placed through {via}'s base_from_cam)"], show_labels=True), static=True)
    _log_flanges(rec, "world/robot", session)
    c = np.append(session.board.centre_board(), 1.0)
    for index, loc in enumerate(session.locations):
        h = loc.handeye
        if h is None or mount_of(loc) != "eye_to_hand":
            continue
        B, X = _matrix(h["base_from_cam"]), _matrix(h["flange_from_board"])
        strips = []
        for v in loc.posed_views():
            if v.stop not in session.robot:
                continue
            R, t = v.cam_from_board_rt
            seen = B[:3, :3] @ (R @ c[:3] + t) + B[:3, 3]
            flange = session.robot[v.stop]
            robot = (flange @ X @ c)[:3]
            strips.append([np.zeros(3), flange[:3, 3], robot])
            strips.append([B[:3, 3], seen])
        if strips:
            rec.log(f"world/robot/chain/{loc.label}", rr.LineStrips3D(strips, colors=[location_color(index)],
                                                                     radii=[0.8]), static=True)


def log_eye_in_hand(rec: rr.RecordingStream, session: SessionData, stops: dict[str, int]) -> None:
    """The eye-in-hand robot scene under `robot` (module docstring): the flange moving through the stops with
    each eye-in-hand camera on it at its flange_from_cam, and each location's board fixed at its base_from_board
    (mm). `stops` maps stop id → value on the `stop` timeline (`scene.stop_index`)."""
    locations = eye_in_hand_locations(session)
    if not locations:
        return
    rec.log(ROBOT_ROOT, rr.ViewCoordinates.RIGHT_HAND_Z_UP, rr.TransformAxes3D(150.0),
            rr.Points3D([[0.0, 0.0, 0.0]], radii=[4.0], colors=[BASE_COLOR], labels=["robot base"],
                        show_labels=True), static=True)
    _log_flanges(rec, ROBOT_ROOT, session)
    timed = sorted((s for s in session.robot if s in stops), key=stops.__getitem__)
    if timed:
        F = np.array([session.robot[s] for s in timed])
        rec.send_columns(f"{ROBOT_ROOT}/flange",
                         indexes=[rr.TimeColumn("stop", sequence=np.array([stops[s] for s in timed], dtype=np.int64))],
                         columns=rr.Transform3D.columns(translation=F[:, :3, 3], mat3x3=F[:, :3, :3]))
        rec.log(f"{ROBOT_ROOT}/flange", rr.TransformAxes3D(FLANGE_AXIS_MM), static=True)
    c = np.append(session.board.centre_board(), 1.0)
    for loc in locations:
        index = session.locations.index(loc)
        color = location_color(index)
        rgb = (int(color[0]), int(color[1]), int(color[2]))
        h = loc.handeye or {}
        Y, B = _matrix(h["flange_from_cam"]), _matrix(h["base_from_board"])
        cam = f"{ROBOT_ROOT}/flange/{loc.label}"
        rec.log(cam, rr.Transform3D(translation=Y[:3, 3], mat3x3=Y[:3, :3]), rr.AnyValues(flange_from_cam=Y.ravel()),
                rr.Points3D([[0.0, 0.0, 0.0]], radii=[3.0], colors=[color], labels=[loc.label], show_labels=True),
                static=True)
        if loc.camera is not None:
            k = loc.camera
            rec.log(f"{cam}/camera", rr.Pinhole(image_from_camera=k.K, resolution=list(k.image_size),
                                                camera_xyz=rr.ViewCoordinates.RDF,
                                                image_plane_distance=image_plane_mm(loc), color=color), static=True)
        board = f"{ROBOT_ROOT}/boards/{loc.label}"
        rec.log(board, rr.Transform3D(translation=B[:3, 3], mat3x3=B[:3, :3]), rr.AnyValues(base_from_board=B.ravel()),
                static=True)
        send_board_geometry(rec, session.board, board, None, [True], rgb)
        strips = []
        for v in loc.posed_views():
            if v.stop not in session.robot:
                continue
            base_from_cam = session.robot[v.stop] @ Y
            strips.append([np.zeros(3), session.robot[v.stop][:3, 3], base_from_cam[:3, 3]])
            strips.append([base_from_cam[:3, 3], (base_from_cam @ v.cam_from_board @ c)[:3]])
        if strips:
            rec.log(f"{ROBOT_ROOT}/chain/{loc.label}", rr.LineStrips3D(strips, colors=[color], radii=[0.8]),
                    static=True)
