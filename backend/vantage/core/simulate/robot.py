"""The robot of a synthetic experiment: its base in the world, the flange poses that carry the board to
each stop, the board on the flange, and the robot's repeatability noise.

Frames (mm): world (as in `geometry`), robot base, flange (tool0), board. The robot carries the board
to exactly the poses the images show (so `--robot` changes no image): the true flange pose of stop i
is ``base_from_flange_i = base_from_world · world_from_board_i · board_from_flange``; the orientation
variety of the flange is therefore that of the board (`path.tilt_*`, `path.yaw_span_deg`). What the
controller *reports* (robot.csv) is off by its repeatability: ``reported = true · [Rod(δθ) | δp]``
with δp ~ N(0, position_noise_mm² I) (base frame) and δθ ~ N(0, rotation_noise_deg² I) (flange frame),
drawn per stop from their own seed key, so the rest of the scene does not change.

Eye-in-hand (``robot.mount``): the one camera rides on the flange (``flange_from_cam`` from
``camera_offset_mm``/``camera_rzyx_deg``) and the board stands still where the scene puts it at the first
stop, ``base_from_board = base_from_world · world_from_board_0``; the images are unchanged, the camera
moving instead of the board: ``base_from_flange_i = base_from_board · inv(cam_from_board_i) ·
inv(flange_from_cam)``. (Tracker readings keep the eye-to-hand story and mean nothing for this mount.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.robot_pose import write_robot_csv
from vantage.core.rotation import matrix_from_rvec, matrix_from_zyx
from vantage.core.simulate.geometry import Mat4, invert, rigid, rvec_tvec
from vantage.core.simulate.scenario import RobotSpec
from vantage.core.simulate.scene import Scene, measured_stops, rng_for

#: Seed key of the repeatability noise (the scene's own keys are 1..7).
TAG_ROBOT = 8


@dataclass(frozen=True)
class RobotTruth:
    """`world_from_base`, `flange_from_board` (4, 4); per stop `base_from_flange_true` and
    `base_from_flange_reported` (M, 4, 4); per location `base_from_cam` (K, 4, 4); all mm. Eye-in-hand:
    `flange_from_cam` and `base_from_board` (4, 4) instead (`flange_from_board`, `base_from_cam` None)."""

    spec: RobotSpec
    world_from_base: Mat4
    flange_from_board: Mat4 | None
    base_from_flange_true: NDArray[np.float64]
    base_from_flange_reported: NDArray[np.float64]
    base_from_cam: NDArray[np.float64] | None
    mount: str = "eye_to_hand"
    flange_from_cam: Mat4 | None = None
    base_from_board: Mat4 | None = None


def world_from_base(spec: RobotSpec) -> Mat4:
    """world_from_base: R = Rz(α)·Ry(β)·Rx(γ) from `base_rzyx_deg`, origin `base_position_mm` (world, mm)."""
    a, b, g = np.radians(spec.base_rzyx_deg)
    return rigid(matrix_from_zyx(a, b, g), spec.base_position_mm)


def flange_from_board(spec: RobotSpec) -> Mat4:
    """flange_from_board: R = Rz·Ry·Rx of `board_rzyx_deg`, translation `board_offset_mm` (flange frame, mm)."""
    a, b, g = np.radians(spec.board_rzyx_deg)
    return rigid(matrix_from_zyx(a, b, g), spec.board_offset_mm)


def flange_from_cam(spec: RobotSpec) -> Mat4:
    """flange_from_cam (eye-in-hand): R = Rz·Ry·Rx of `camera_rzyx_deg`, translation `camera_offset_mm` (mm)."""
    a, b, g = np.radians(spec.camera_rzyx_deg)
    return rigid(matrix_from_zyx(a, b, g), spec.camera_offset_mm)


def _reported(scene: Scene, spec: RobotSpec, true: NDArray[np.float64]) -> NDArray[np.float64]:
    reported = np.empty_like(true)
    for i, T in enumerate(true):
        rng = rng_for(scene.seed, TAG_ROBOT, i)
        dp = spec.position_noise_mm * rng.standard_normal(3)
        dtheta = np.radians(spec.rotation_noise_deg) * rng.standard_normal(3)
        reported[i] = rigid(T[:3, :3] @ matrix_from_rvec(dtheta), T[:3, 3] + dp)
    return reported


def robot_truth(scene: Scene) -> RobotTruth:
    """The robot of `scene` (its scenario's `robot` block), deterministic in the scene's seed."""
    spec = scene.scenario.robot
    T_wb = world_from_base(spec)
    T_bw = invert(T_wb)
    if spec.mount == "eye_in_hand":
        Y = flange_from_cam(spec)
        base_from_board = T_bw @ scene.world_from_board[0]
        cam_from_world = invert(scene.world_from_cam[0])
        true_eih = np.array([base_from_board @ invert(cam_from_world @ T_wbd) @ invert(Y)
                             for T_wbd in scene.world_from_board])
        return RobotTruth(spec, T_wb, None, true_eih, _reported(scene, spec, true_eih), None, "eye_in_hand", Y,
                          base_from_board)
    X = flange_from_board(spec)
    board_from_flange = invert(X)
    true = np.array([T_bw @ T_wbd @ board_from_flange for T_wbd in scene.world_from_board])
    reported = _reported(scene, spec, true)
    base_from_cam = np.array([T_bw @ T_wc for T_wc in scene.world_from_cam])
    return RobotTruth(spec, T_wb, X, true, reported, base_from_cam)


def robot_csv(scene: Scene, truth: RobotTruth) -> str:
    """robot.csv: the reported flange poses, in the scenario's rotation convention."""
    keep = measured_stops(scene)
    return write_robot_csv([scene.stop_ids[i] for i in keep], truth.base_from_flange_reported[keep],
                           truth.spec.rotation)


def session_block(truth: RobotTruth) -> dict[str, Any]:
    """The `robot` block of session.json."""
    return {"rotation": truth.spec.rotation, "name": truth.spec.name, "mount": truth.mount}


def _pose_json(T: Mat4) -> dict[str, Any]:
    rvec, tvec = rvec_tvec(T)
    return {"matrix": T.tolist(), "rvec": rvec.tolist(), "tvec_mm": tvec.tolist()}


def add_ground_truth(data: dict[str, Any], scene: Scene, truth: RobotTruth) -> None:
    """Add the robot's truth to a ground_truth.json dict: eye-to-hand `locations[k].base_from_cam` and
    top-level `flange_from_board`; eye-in-hand `locations[0].flange_from_cam` and top-level
    `base_from_board`; and `robot` (mount, base in the world, noise, true and reported flange poses)."""
    if truth.base_from_cam is not None and truth.flange_from_board is not None:
        for k, loc in enumerate(data["locations"]):
            loc["base_from_cam"] = _pose_json(truth.base_from_cam[k])
        data["flange_from_board"] = _pose_json(truth.flange_from_board)
    if truth.flange_from_cam is not None and truth.base_from_board is not None:
        data["locations"][0]["flange_from_cam"] = _pose_json(truth.flange_from_cam)
        data["base_from_board"] = _pose_json(truth.base_from_board)
    s = truth.spec
    data["robot"] = {
        "name": s.name, "rotation": s.rotation, "mount": truth.mount,
        "world_from_base": _pose_json(truth.world_from_base),
        "position_noise_mm": s.position_noise_mm, "rotation_noise_deg": s.rotation_noise_deg,
        "noise_model": "reported = true · [Rod(δθ) | δp]: δp ~ N(0, σ_p² I) in the base frame, "
                       "δθ ~ N(0, σ_r² I) in the flange frame",
        "stops": [{"stop": sid, "base_from_flange_true": _pose_json(truth.base_from_flange_true[i]),
                   "base_from_flange_reported": _pose_json(truth.base_from_flange_reported[i])}
                  for i, sid in enumerate(scene.stop_ids)],
    }
