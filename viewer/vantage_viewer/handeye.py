"""The robot in the scene: its base frame, the flange at each stop and the hand-eye chain of each location.

Frames (mm): the base is placed in the world through the first placed location that has a hand-eye
result, world_from_base = world_from_cam · inv(base_from_cam); everything else is logged in the base
frame, so the hand-eye results speak for themselves::

    world/robot                       Transform3D world_from_base, axes, a label naming the location used
    world/robot/flanges               flange origins per stop (labelled by stop id) and their z axes (tool)
    world/robot/chain/LOC1            per stop: base → flange → board centre (robot) and camera → board
                                      centre (seen), as line strips; the gap between the two centres is
                                      the robot-based detection error
"""

from __future__ import annotations

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from vantage_viewer.geometry import Placement
from vantage_viewer.palette import location_color
from vantage_viewer.reader import SessionData

BASE_COLOR = (90, 90, 90)
FLANGE_AXIS_MM = 60.0


def world_from_base(session: SessionData, placement: Placement) -> tuple[NDArray[np.float64], str] | None:
    """(world_from_base (4, 4) mm, the location it came through), or None when no placed location has one."""
    for loc in session.locations:
        if loc.handeye is None or loc.label not in placement.world_from_cam:
            continue
        r, t = placement.world_from_cam[loc.label]
        world_from_cam = np.eye(4)
        world_from_cam[:3, :3], world_from_cam[:3, 3] = r, t
        B = np.asarray(loc.handeye["base_from_cam"], dtype=np.float64)
        cam_from_base = np.eye(4)
        cam_from_base[:3, :3], cam_from_base[:3, 3] = B[:3, :3].T, -B[:3, :3].T @ B[:3, 3]
        return world_from_cam @ cam_from_base, loc.label
    return None


def log_robot(rec: rr.RecordingStream, session: SessionData, placement: Placement) -> None:
    """The robot base, its flanges and every location's hand-eye chain (nothing without robot poses)."""
    placed = world_from_base(session, placement)
    if placed is None or not session.robot:
        return
    T, via = placed
    rec.log("world/robot", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), rr.TransformAxes3D(150.0),
            rr.Points3D([[0.0, 0.0, 0.0]], radii=[4.0], colors=[BASE_COLOR],
                        labels=[f"robot base (placed through {via}'s base_from_cam)"], show_labels=True), static=True)
    stops = sorted(session.robot)
    F = np.array([session.robot[s] for s in stops])
    rec.log("world/robot/flanges", rr.Points3D(F[:, :3, 3], radii=[2.5], colors=[BASE_COLOR], labels=stops),
            rr.Arrows3D(origins=F[:, :3, 3], vectors=FLANGE_AXIS_MM * F[:, :3, 2], colors=[(0, 90, 220)]), static=True)
    c = np.append(session.board.centre_board(), 1.0)
    for index, loc in enumerate(session.locations):
        h = loc.handeye
        if h is None:
            continue
        B = np.asarray(h["base_from_cam"], dtype=np.float64)
        X = np.asarray(h["flange_from_board"], dtype=np.float64)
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
