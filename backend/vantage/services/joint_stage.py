"""`analysis.adjustment: joint`: the joint adjustment (`vantage.core.joint_adjustment`) as a stage after the
sequential measurement of every location, replacing each location's hand-eye numbers with the joint ones:
eye-to-hand (base_from_cam per location, flange_from_board shared) or eye-in-hand (the dual chain:
flange_from_cam, base_from_board; `vantage.core.handeye.FRAMES`), as the session's robot.mount says.

The stage is called from one marked hook in the import (`import_run`); it takes the measured locations as the
sequential path left them and returns them with their `handeye` dicts updated: the camera's and the board's
transforms (mm, under their mount's names), the board-centre error statistics recomputed from them (robot base
frame, mm, both mounts; `vantage.core.joint_errors`), and an `adjustment` block saying which path produced the
numbers ("joint", or "sequential" when the adjustment failed or did not improve), its RMS and s (px), σ of the
camera's transform (deg, mm) from its covariance, and `uncertainty_map`: the per-pixel σ (px) of the projection of
a point at the working distance (the median board depth), held in the camera's mount frame
(`vantage.core.joint_uncertainty`), None when the adjustment has no covariance, and `overall_sd`: σ and the 95 %
interval of the overall error (mm, from the joint covariance; None with the sequential numbers). Locations without
a hand-eye result, or whose views lack detected corners, are left as they are. Units: mm, px, deg.

The robot's reported flange poses are adjusted as measurements of its repeatability (σ per axis;
`vantage.core.joint_adjustment.RobotSigma`), weighed against the corners' σ (the views' RMS / √2): held exact,
the robot's own scatter is forced into the camera's transform and the intrinsics (on renders of an eye-to-hand
cell, 8 stops, 0.32–0.41 mm from the truth held exact against 0.06–0.07 mm adjusted; eye-in-hand 12.8 mm
against 0.63 mm, docs/analysis.md). The repeatability is session.json's `robot.repeatability` ("declared" in
the `adjustment` block), else `ROBOT_REPEATABILITY` ("assumed").

With the session's tracker readings (eye-to-hand), tracker_from_base and the SMR point join the unknowns
(`vantage.core.joint_tracker`), each reading weighed by the tracker's σ: session.json's `tracker.sigma_mm`
("declared"), else `TRACKER_SIGMA_MM` ("assumed"); `adjustment.tracker` (`tracker_block`)
says "joint", or "sequential" with the reason when the readings cannot determine them (collinear stops, a board
that never turns) or the adjustment fell back, and keeps each location's sequential registration beside it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vantage.core import handeye as he_core
from vantage.core.board import Board
from vantage.core.handeye import FRAMES
from vantage.core.joint_adjustment import MIN_CORNER_SIGMA_PX, Blocks, JointResult, LocationData, RobotSigma, adjust
from vantage.core.joint_errors import location_errors, overall_error, registration_error
from vantage.core.joint_tracker import MIN_READINGS, TRACKER_SIGMA_MM, TrackerData
from vantage.core.joint_uncertainty import projection_uncertainty
from vantage.core.projection import intrinsic_vector
from vantage.core.result import LocationResult
from vantage.core.rotation import matrix_from_rvec

#: The robot's repeatability the adjustment assumes: σ per axis of the reported flange position (mm, base frame)
#: and orientation (deg); a datasheet repeatability of ±0.03 mm is about 3σ of the position's scatter.
ROBOT_REPEATABILITY = (0.01, 0.002)


def _pose(rvec: Any, tvec: Any) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = matrix_from_rvec(np.asarray(rvec, dtype=np.float64)), np.asarray(tvec, dtype=np.float64)
    return T


def _flange_poses(robot: dict[str, np.ndarray], stops: list[str], he: dict[str, Any]) -> np.ndarray:
    """base_from_flange (n, 4, 4) mm of `stops` as the location's sequential hand-eye `he` solved with them: `robot`
    (stop → 4×4, translations as read) with the translations multiplied by `he`'s `pose_units.rescaled_by` (a pose
    file whose detected unit the motions corrected by ×1000 or ×0.001; `services.handeye.solve`), so the joint
    adjustment, its flange-pose prior (σ in mm) and the tracker's readings see the same mm poses."""
    units = he.get("pose_units")
    scale = units.get("rescaled_by") if isinstance(units, dict) else None
    F = np.array([robot[s] for s in stops], dtype=np.float64)
    if scale is not None and float(scale) != 1.0:
        F[:, :3, 3] *= float(scale)
    return F


def adjust_measured(board: Board, measured: list[tuple[LocationResult, Any, dict[str, Any] | None]],
                    robot: dict[str, np.ndarray], *, shared: bool, skew: bool = False,
                    repeatability: tuple[float, float] | None = None, tracker: dict[str, np.ndarray] | None = None,
                    tracker_sigma_mm: float | None = None) -> list[tuple[LocationResult, Any, dict[str, Any] | None]]:
    """`measured` ((result, registration, handeye dict) per location, as `resolve.measure_location` gives them) with the
    hand-eye of every location that has one replaced by the joint adjustment's (module docstring). `robot` stop →
    base_from_flange (4, 4) mm as read: a location whose hand-eye rescaled them (`pose_units.rescaled_by`) is adjusted
    with them rescaled the same way (`_flange_poses`); `shared`: one camera model for every location (the session's
    `analysis.intrinsics` is "shared"), else one per location. `repeatability` (σ per axis of the reported flange
    position mm and orientation deg, session.json's robot.repeatability) is the prior of the flange poses' adjustment;
    None: `ROBOT_REPEATABILITY`, written as assumed. The mount is the first solved hand-eye's; a location of another
    mount keeps its sequential numbers. `tracker` (stop → the SMR read there, tracker frame mm; eye-to-hand) joins the
    adjustment with tracker_from_base and the SMR point as unknowns (`tracker_block`); every location's
    `adjustment.tracker` says which path produced its numbers. Each reading is weighed by `tracker_sigma_mm` (σ per
    axis, mm, session.json's tracker.sigma_mm); None: `TRACKER_SIGMA_MM`, written as assumed.
    """
    P = board.object_points()
    idx, locs, intr0 = [], [], []
    rms: list[float] = []
    X0 = None
    mounts = [he.get("mount", "eye_to_hand") for _, _, he in measured if he]
    if not mounts:
        return measured
    mount = mounts[0]
    if mount not in FRAMES:
        return measured
    cam_key, board_key = FRAMES[mount]
    for i, (result, _, he) in enumerate(measured):
        if not he or cam_key not in he or he.get("mount", "eye_to_hand") != mount:
            continue
        views = [v for v in result.used_views() if v.stop in robot and v.corners_px is not None
                 and len(v.corners_px) == len(P)]
        if len(views) < he_core.MIN_STOPS:
            continue
        X0 = np.asarray(he[board_key], dtype=np.float64) if X0 is None else X0
        m = result.model
        intr0.append(intrinsic_vector(m.fx, m.fy, m.cx, m.cy, m.skew, m.dist))
        idx.append(i)
        rms += [float(v.rms_px) for v in views if v.rms_px is not None]
        locs.append(LocationData(result.label, tuple(v.stop for v in views),
                                 [np.asarray(v.corners_px, dtype=np.float64) for v in views],
                                 [np.arange(len(P))] * len(views),
                                 np.array([_pose(v.rvec, v.tvec_mm) for v in views]),
                                 base_from_flange=_flange_poses(robot, [v.stop for v in views], he),
                                 base_from_cam=np.asarray(he[cam_key], dtype=np.float64)))
    if not locs:
        return measured
    corner_px = max(float(np.sqrt(np.mean(np.square(rms))) / np.sqrt(2)) if rms else MIN_CORNER_SIGMA_PX,
                    MIN_CORNER_SIGMA_PX)
    position_mm, rotation_deg = ROBOT_REPEATABILITY if repeatability is None else repeatability
    robot_sigma = RobotSigma(position_mm, rotation_deg, corner_px)
    readings = tracker_data(locs, tracker or {}, corner_px, board, tracker_sigma_mm) \
        if mount == "eye_to_hand" else None
    joint = adjust(locs, P, intr0[:1] if shared else intr0, result.model.dist_model, shared=shared,
                   blocks=Blocks(skew=skew), flange_from_board0=X0, mount=mount, robot_sigma=robot_sigma,
                   tracker=readings)
    tracker_doc = None if readings is None else tracker_block(joint, readings, board, tracker_sigma_mm is not None)
    out = list(measured)
    for k, (i, loc, la) in enumerate(zip(idx, locs, joint.locations, strict=True)):
        result, registration, he = measured[i]
        assert he is not None and la.base_from_cam is not None and joint.flange_from_board is not None
        new = dict(he)
        overall = None
        if joint.source == "joint":
            errors = location_errors(joint, loc, board.centre_board())
            if joint.covariance is not None:
                overall = overall_error(joint, loc, board.centre_board())
            norms = np.linalg.norm(errors, axis=1)
            new.update({cam_key: la.base_from_cam.tolist(), board_key: joint.flange_from_board.tolist()},
                       ex_mm=float(np.mean(np.abs(errors[:, 0]))), ey_mm=float(np.mean(np.abs(errors[:, 1]))),
                       ez_mm=float(np.mean(np.abs(errors[:, 2]))), overall_mm=float(np.mean(norms)),
                       rms_mm=float(np.sqrt(np.mean(norms**2))), max_mm=float(np.max(norms)))
        new["adjustment"] = _block(joint, k, he, mount, shared, robot_sigma, repeatability is not None,
                                   result.model.image_size, board)
        new["adjustment"]["overall_sd"] = None if overall is None else he_core.json_safe(overall.as_dict())
        if tracker_doc is not None:
            new["adjustment"]["tracker"] = _with_sequential(tracker_doc, he.get("tracker_from_base"))
        out[i] = (result, registration, new)
    return out


def _block(joint: JointResult, k: int, he: dict[str, Any], mount: str, shared: bool, robot_sigma: RobotSigma,
           declared: bool, image_size: tuple[int, int], board: Board) -> dict[str, Any]:
    """The `adjustment` block of location `k` (module docstring): which path produced the numbers, RMS and s
    px, the robot σ (`declared` by session.json or assumed), σ of the camera's transform (deg, mm), the
    uncertainty map and the sequential numbers kept (`he`, the sequential handeye dict)."""
    cam_key, board_key = FRAMES[mount]
    la = joint.locations[k]
    block: dict[str, Any] = he_core.json_safe({
        "source": joint.source, "rms_px": joint.rms_px, "sigma_px": joint.sigma_px,
        "shared_intrinsics": shared, "mount": mount,
        "robot_repeatability": {"position_mm": robot_sigma.position_mm, "rotation_deg": robot_sigma.rotation_deg,
                                "corner_px": robot_sigma.corner_px,
                                "source": "declared (σ per axis, session.json robot.repeatability)" if declared
                                else "assumed (σ per axis; session.json declares no robot.repeatability)"},
        "iterations": joint.nfev, "warnings": joint.warnings,
        f"{cam_key}_sd": None if la.sd_base_from_cam_rotation_deg is None else {
            "rotation_deg": la.sd_base_from_cam_rotation_deg.tolist(),
            "translation_mm": la.sd_base_from_cam_translation_mm.tolist() if
            la.sd_base_from_cam_translation_mm is not None else None,
            "method": "covariance of the joint adjustment, s²(JᵀJ)⁻¹ with the residuals' own scale"},
        "uncertainty_map": _uncertainty_map(joint, k, image_size, la.cam_from_board, board.centre_board()),
        "sequential": {cam_key: he[cam_key], board_key: he[board_key],
                       "kept": "the solvers, the leave-one-out errors and their jackknife σ"},
    })
    return block


def _uncertainty_map(joint: JointResult, k: int, image_size: tuple[int, int], cam_from_board: np.ndarray,
                     centre_board_mm: np.ndarray) -> dict[str, Any] | None:
    """The projection-uncertainty map of location `k` at its working distance, the median depth (camera z, mm)
    of the board centre `centre_board_mm` (3,) board frame over its views `cam_from_board` (n, 4, 4) mm; None
    without the joint covariance."""
    if joint.source != "joint" or joint.covariance is None:
        return None
    c = np.append(np.asarray(centre_board_mm, dtype=np.float64), 1.0)
    z = float(np.median(np.einsum("nij,j->ni", cam_from_board, c)[:, 2]))
    return projection_uncertainty(joint, k, image_size, z).as_dict()


def tracker_data(locs: list[LocationData], tracker: dict[str, np.ndarray], corner_px: float,
                 board: Board, sigma_mm: float | None = None) -> TrackerData | None:
    """The tracker's readings of the chained stops (`locs`' stops with a reading; stop → SMR, tracker frame mm) with
    their reported base_from_flange (mm), σ `sigma_mm` per axis (mm; None: `TRACKER_SIGMA_MM`, assumed) against the
    corners' `corner_px`, the SMR's start at the board centre; None with fewer than `MIN_READINGS`."""
    flange: dict[str, np.ndarray] = {}
    for loc in locs:
        assert loc.base_from_flange is not None
        flange.update({s: F for s, F in zip(loc.stops, loc.base_from_flange, strict=True) if s in tracker})
    stops = tuple(sorted(flange))
    if len(stops) < MIN_READINGS:
        return None
    return TrackerData(stops, np.array([np.asarray(tracker[s], dtype=np.float64) for s in stops]),
                       np.array([flange[s] for s in stops]), TRACKER_SIGMA_MM if sigma_mm is None else sigma_mm,
                       corner_px, board.centre_board())


def tracker_block(joint: JointResult, readings: TrackerData, board: Board, declared: bool = False) -> dict[str, Any]:
    """The `adjustment.tracker` document (one for the session's chain): `source` joint | sequential, the reason when
    the tracker was left out, the tracker's σ (mm) and whether session.json `declared` it, the observability check,
    and with the joint numbers tracker_from_base (4×4 mm) and its σ (deg, mm, and at the SMR points mm), the SMR
    point (board frame mm, and its offset from the board centre) with σ, and the registration error (tracker frame
    mm: mean, RMS, max, per stop) with its σ and 95 % interval (`vantage.core.joint_errors.registration_error`)."""
    tr = joint.tracker
    assert tr is not None
    doc: dict[str, Any] = {
        "source": tr.source, "message": tr.message, "n_readings": len(readings.stops),
        "tracker_sigma_mm": tr.sigma_mm,
        "tracker_sigma_source": "declared (σ per axis, session.json tracker.sigma_mm)" if declared
        else "assumed (σ per axis; session.json declares no tracker.sigma_mm)",
        "singular_ratios": tr.singular_ratios,
        "method": "tracker_from_base and the SMR point adjusted with the hand-eye chain; each reading's residual "
                  "(predicted − read, tracker frame) weighed by the tracker's σ against the corners'",
    }
    if tr.source != "joint" or tr.tracker_from_base is None or tr.residuals_mm is None or tr.smr_board_mm is None:
        left_out: dict[str, Any] = he_core.json_safe(doc)
        return left_out
    norms = np.linalg.norm(tr.residuals_mm, axis=1)
    doc.update({
        "tracker_from_base": tr.tracker_from_base.tolist(),
        "tracker_from_base_sd": None if tr.sd_rotation_deg is None or tr.sd_translation_mm is None else {
            "rotation_deg": tr.sd_rotation_deg.tolist(), "translation_mm": tr.sd_translation_mm.tolist(),
            "at_points_mm": tr.sd_at_points_mm,
            "method": "covariance of the joint adjustment, s²(JᵀJ)⁻¹ with the residuals' own scale; at the SMR "
                      "points: RMS over the stops of √trace of their 3×3 covariance"},
        "smr_board_mm": tr.smr_board_mm.tolist(),
        "smr_offset_mm": (tr.smr_board_mm - board.centre_board()).tolist(),
        "smr_sd_mm": None if tr.sd_smr_mm is None else tr.sd_smr_mm.tolist(),
        "overall_mm": float(norms.mean()), "rms_mm": float(np.sqrt(np.mean(norms**2))), "max_mm": float(norms.max()),
        "per_stop": [{"stop": s, "norm_mm": float(n)} for s, n in zip(readings.stops, norms, strict=True)],
        "overall_sd": None,
    })
    if joint.covariance is not None:
        sd = registration_error(joint, readings).as_dict()
        sd["method"] = ("draws of tracker_from_base, the SMR point, flange_from_board and the flange corrections "
                        "from the joint covariance, pushed through mean ‖e‖: σ their spread, the interval their "
                        "2.5–97.5 % (the error the true chain shows; the fitted one sits below it)")
        doc["overall_sd"] = sd
    out: dict[str, Any] = he_core.json_safe(doc)
    return out


def _with_sequential(doc: dict[str, Any], sequential: Any) -> dict[str, Any]:
    """`doc` with the sequential registration's numbers (`services.handeye`'s `tracker_from_base`: its matrix and
    overall error mm, or why it has none) beside it; the fallback's numbers when `doc` is not the joint's."""
    seq = sequential if isinstance(sequential, dict) else {}
    return {**doc, "sequential": {"tracker_from_base": seq.get("matrix"), "overall_mm": seq.get("overall_mm"),
                                  "message": seq.get("message") if seq else "no sequential registration"}}
