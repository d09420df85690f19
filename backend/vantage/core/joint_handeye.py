"""The joint adjustment (`vantage.core.joint_adjustment`) of hand-eye cameras from their views and the robot's
poses: the sequential path (one shared calibration, then each location's hand-eye) as its start, then the
adjustment over every corner. Frames and units: image px, board and base frames mm, camera frame OpenCV's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions, ViewCorrespondence, calibrate
from vantage.core.handeye import Mount, check_mount, solve_hand_eye
from vantage.core.handeye_refine import rigid
from vantage.core.joint_adjustment import (
    F64,
    MIN_CORNER_SIGMA_PX,
    Blocks,
    JointResult,
    LocationData,
    Mat4,
    RobotSigma,
    adjust,
)
from vantage.core.joint_tracker import TRACKER_SIGMA_MM, TrackerData
from vantage.core.projection import intrinsic_vector
from vantage.errors import InvalidInputError


def corner_ids(object_points_mm: F64, board: Board) -> NDArray[np.int64]:
    """Board ids (row-major index r·cols + c of `Board.object_points()`) of object points (n, 3) mm; raises
    InvalidInputError for a point that is not one of the board's inner corners (0.1 % of a square)."""
    p = np.asarray(object_points_mm, dtype=np.float64).reshape(-1, 3)
    c = p[:, 0] / board.square_mm
    r = p[:, 1] / board.square_mm
    ci, ri = np.rint(c).astype(np.int64), np.rint(r).astype(np.int64)
    bad = (np.abs(c - ci) > 1e-3) | (np.abs(r - ri) > 1e-3) | (ci < 0) | (ci >= board.cols) | (ri < 0) \
        | (ri >= board.rows) | (np.abs(p[:, 2]) > 1e-6)
    if np.any(bad):
        j = int(np.flatnonzero(bad)[0])
        raise InvalidInputError(f"object point {p[j].tolist()} mm is not an inner corner of board "
                                f"{board.cols}x{board.rows} ({board.square_mm:g} mm)")
    return ri * board.cols + ci


@dataclass
class HandEyeAdjustment:
    """The sequential path (`sequential`: its camera transform per location and board transform, mm: base_from_cam
    and flange_from_board eye-to-hand, flange_from_cam and base_from_board eye-in-hand) and the joint adjustment
    started from it (`joint`, whose `source` says which produced its numbers)."""

    sequential_base_from_cam: list[Mat4]
    sequential_flange_from_board: Mat4
    sequential_seconds: float
    joint: JointResult


def hand_eye_joint(views: dict[str, list[ViewCorrespondence]], base_from_flange: dict[str, F64], board: Board,
                   image_size: tuple[int, int], options: CalibrationOptions | None = None, *,
                   blocks: Blocks | None = None,
                   robot_repeatability: tuple[float, float] | None = None,
                   mount: Mount = "eye_to_hand", tracker: dict[str, F64] | None = None,
                   tracker_sigma_mm: float = TRACKER_SIGMA_MM) -> HandEyeAdjustment:
    """Hand-eye cameras at several locations (eye-to-hand; eye-in-hand: one camera on the flange, `mount`), one
    shared camera model: the sequential path, then the joint adjustment from it.

    `views` per location label: its views in stop order (names unique per location; image px, board mm);
    `base_from_flange` per label (n, 4, 4) mm, the robot's reported flange poses of those stops. Sequential:
    one calibration of every view (`vantage.core.calibration`, shared intrinsics), then each location's
    hand-eye (`vantage.core.handeye.solve_hand_eye`) on its poses; the joint start's board transform is the
    first location's. Eye-in-hand, the camera transforms returned are flange_from_cam and the board's
    base_from_board (`vantage.core.handeye.FRAMES`). `robot_repeatability` (σ position mm, σ rotation deg per
    axis) adjusts each reported flange pose as a measurement of that σ, weighed against the corners' σ (the
    shared calibration's RMS / √2); None holds them exact. Raises what those raise (InvalidInputError,
    CalibrationError). `tracker` (eye-to-hand): stop → the SMR read there (3,) tracker frame mm, of σ
    `tracker_sigma_mm` per axis, joins the adjustment with tracker_from_base and the SMR point as unknowns
    (`vantage.core.joint_tracker`; the SMR's start is the board centre).
    """
    opts = options or CalibrationOptions()
    check_mount(mount)
    labels = list(views)
    if set(labels) != set(base_from_flange):
        raise InvalidInputError(f"views of {sorted(labels)} but robot poses of {sorted(base_from_flange)}")
    t0 = time.perf_counter()
    flat = [ViewCorrespondence(f"{lab}/{v.name}", v.image_points_px, v.object_points_mm)
            for lab in labels for v in views[lab]]
    cal = calibrate(flat, image_size, opts, board=board)
    P = board.object_points()
    centre = P.mean(axis=0)
    locs, B0, X0s = [], [], []
    for lab in labels:
        vs = views[lab]
        poses = np.array([rigid(Rotation.from_rotvec(cal.view(f"{lab}/{v.name}").rvec).as_matrix(),
                                 cal.view(f"{lab}/{v.name}").tvec_mm) for v in vs])
        full = all(len(v.image_points_px) == len(P) for v in vs)
        ids = [corner_ids(v.object_points_mm, board) for v in vs]
        img = np.array([v.image_points_px[np.argsort(i)] for v, i in zip(vs, ids, strict=True)]) if full else None
        he = solve_hand_eye([v.name for v in vs], base_from_flange[lab], poses, P, cal.K, cal.dist, centre, img,
                            mount=mount)
        B0.append(he.cam_pose)
        X0s.append(he.board_pose)
        locs.append(LocationData(lab, tuple(v.name for v in vs), [v.image_points_px for v in vs], ids, poses,
                                 base_from_flange=np.asarray(base_from_flange[lab], dtype=np.float64),
                                 base_from_cam=he.cam_pose))
    seq_seconds = time.perf_counter() - t0
    intr0 = intrinsic_vector(cal.fx, cal.fy, cal.cx, cal.cy, cal.skew, cal.dist)
    corner_px = max(cal.rms_px / np.sqrt(2), MIN_CORNER_SIGMA_PX)
    readings = None
    if tracker:
        flange = {s: F for lab in labels for s, F in zip((v.name for v in views[lab]), base_from_flange[lab],
                                                        strict=True)}
        stops = tuple(s for s in sorted(flange) if s in tracker)
        readings = TrackerData(stops, np.array([tracker[s] for s in stops], dtype=np.float64).reshape(-1, 3),
                               np.array([flange[s] for s in stops], dtype=np.float64).reshape(-1, 4, 4),
                               tracker_sigma_mm, corner_px, centre)
    joint = adjust(locs, P, [intr0], opts.dist_model, shared=True,
                   blocks=blocks or Blocks(skew=opts.skew), flange_from_board0=X0s[0],
                   robot_sigma=None if robot_repeatability is None else
                   RobotSigma(robot_repeatability[0], robot_repeatability[1], corner_px), mount=mount,
                   tracker=readings)
    return HandEyeAdjustment(B0, X0s[0], seq_seconds, joint)
