"""The report's hand-eye document (pydantic): a location's hand-eye result against the robot's flange poses
as `services.handeye.solve` stored it. Transforms 4×4 with translation mm, angles degrees."""

from __future__ import annotations

from pydantic import MISSING, Field

from vantage.services.report_base import Matrix4
from vantage.services.report_base import ReportDoc as _Out


class HandEyeSolver(_Out):
    """One closed-form solver's answer (`vantage.core.handeye`); its transform under the mount's frame names
    (base_from_cam and flange_from_board eye-to-hand, flange_from_cam and base_from_board eye-in-hand)."""

    ok: bool
    reason: str | None
    outlier: bool
    base_from_cam: Matrix4 | None | MISSING = MISSING
    flange_from_board: Matrix4 | None | MISSING = MISSING
    flange_from_cam: Matrix4 | None | MISSING = MISSING
    base_from_board: Matrix4 | None | MISSING = MISSING
    overall_mm: float | None
    rotation_to_refined_deg: float | None
    translation_to_refined_mm: float | None


class TransformSd(_Out):
    """The camera transform's jackknife σ over the leave-one-stop-out solutions."""

    rotation_deg: float | None
    translation_mm: list[float] = Field(description="σ of x, y, z, mm")
    method: str


class HandEyeStop(_Out):
    stop: str
    ex_mm: float
    ey_mm: float
    ez_mm: float
    norm_mm: float
    loo_mm: float | None = Field(description="‖e‖ under the solve without this stop")


class SplitHalf(_Out):
    """The even and the odd stops solved apart, mm and degrees."""

    difference_mm: float | None  # None: not finite (every float of the stored document is JSON-safe)
    difference_deg: float | None
    predicted_difference_mm: float | None
    predicted_difference_deg: float | None
    cross_prediction_mm: float | None
    method: str


class HandEyeCheck(_Out):
    """One check of the poses or the solve (`vantage.core.handeye_checks.Check`): value and limit as text."""

    name: str
    status: str = Field(description="ok | warn | fail | fixed")
    value: str
    limit: str
    message: str
    action: str


class HandEyeVerdict(_Out):
    verdict: str
    reason: str
    action: str


class CameraFrames(_Out):
    """The camera's transform as robots read it (`vantage.core.robot_frames.describe`)."""

    parent: str
    child: str
    position_mm: list[float]
    rpy_deg: list[float]
    quaternion_xyzw: list[float]
    matrix_mm: Matrix4


class RobotStop(_Out):
    stop: str
    norm_mm: float


class TrackerFromBase(_Out):
    """The robot's predicted board centres (base frame) registered to the tracker's, mm; or why not."""

    matrix: Matrix4 | MISSING = MISSING
    n_stops: int | MISSING = MISSING
    overall_mm: float | MISSING = MISSING
    rms_mm: float | MISSING = MISSING
    max_mm: float | MISSING = MISSING
    singular_values_mm: list[float] | MISSING = MISSING
    per_stop: list[RobotStop] | MISSING = MISSING
    meaning: str | MISSING = MISSING
    message: str | MISSING = MISSING


class IntrinsicsSd(_Out):
    """The intrinsics' share of the camera transform's σ (first order)."""

    rotation_deg: float
    translation_mm: float
    method: str


class JointSd(_Out):
    """base_from_cam's σ from the joint adjustment's covariance: rotation about x, y, z deg, translation mm."""

    rotation_deg: list[float]
    translation_mm: list[float] | None
    method: str


class SequentialTransforms(_Out):
    """The sequential path's transforms beside the joint adjustment's (4×4, mm), under the mount's frame names
    (eye-to-hand base_from_cam + flange_from_board, eye-in-hand flange_from_cam + base_from_board)."""

    base_from_cam: Matrix4 | MISSING = MISSING
    flange_from_board: Matrix4 | MISSING = MISSING
    flange_from_cam: Matrix4 | MISSING = MISSING
    base_from_board: Matrix4 | MISSING = MISSING
    kept: str = Field(description="what of the sequential result the document keeps")


class RobotRepeatability(_Out):
    """The σ the joint adjustment gives the robot's reported flange poses (per axis) and the corners."""

    position_mm: float
    rotation_deg: float
    corner_px: float | None
    source: str = Field(description="where the figures come from (assumed when the session does not declare them)")


class UncertaintyGrid(_Out):
    shape: list[int] = Field(description="rows, cols")
    u_px: list[float]
    v_px: list[float]


class UncertaintyMap(_Out):
    """The projection-uncertainty map at the working distance (`vantage.core.joint_uncertainty`), px."""

    title: str
    unit: str
    working_distance_mm: float
    fixed_in: str = Field(description="the frame the point is held in: the camera's mount frame")
    method: str
    parameters: list[str]
    grid: UncertaintyGrid
    values: list[list[float]] = Field(description="σ px, rows × cols of the grid")
    median_px: float
    p95_px: float
    max_px: float


class OverallSd(_Out):
    """σ and the 95 % interval of the overall error (mean ‖e‖, mm) from the joint covariance
    (`vantage.core.joint_errors`)."""

    overall_mm: float
    sd_mm: float
    interval_95_mm: list[float] = Field(description="2.5 and 97.5 % of the draws, mm")
    median_mm: float
    draws: int
    method: str


class JointTrackerSd(_Out):
    """tracker_from_base's σ from the joint covariance: rotation about x, y, z deg and translation mm (tracker
    frame), and at the SMR points (RMS over the stops of √trace of their 3×3 covariance) mm."""

    rotation_deg: list[float]
    translation_mm: list[float]
    at_points_mm: float | None
    method: str


class SequentialTracker(_Out):
    """The sequential registration (the robot's predicted board centres onto the readings, `tracker_from_base` of
    the hand-eye document) beside the joint one: its matrix and overall error mm, or why it has none."""

    tracker_from_base: Matrix4 | None
    overall_mm: float | None
    message: str | None


class JointTracker(_Out):
    """The laser tracker in the joint adjustment (eye-to-hand; `vantage.core.joint_tracker`): tracker_from_base
    and the SMR point as unknowns, each reading weighed by the tracker's σ. With `source` "sequential" the readings
    were left out (`message` says why: they cannot determine the rotation or the SMR offset, or the adjustment fell
    back) and the numbers are the sequential registration's (`sequential`)."""

    source: str = Field(description="joint | sequential: which path produced the tracker's numbers")
    message: str | None = Field(description="why the tracker was left out of the joint adjustment, or null")
    n_readings: int
    tracker_sigma_mm: float = Field(description="σ per axis of a reading, mm")
    tracker_sigma_source: str = Field(description="declared (session.json tracker.sigma_mm) or assumed (0.02 mm), "
                                                  "with what it means")
    singular_ratios: list[float] = Field(description="normalised singular values of the readings' Jacobian "
                                                     "w.r.t. tracker_from_base and the SMR point, largest first")
    method: str
    tracker_from_base: Matrix4 | MISSING = MISSING
    tracker_from_base_sd: JointTrackerSd | None | MISSING = MISSING
    smr_board_mm: list[float] | MISSING = Field(default=MISSING, description="the SMR point, board frame, mm")
    smr_offset_mm: list[float] | MISSING = Field(default=MISSING, description="its offset from the board centre, mm")
    smr_sd_mm: list[float] | None | MISSING = MISSING
    overall_mm: float | MISSING = Field(default=MISSING, description="registration error, mean ‖e‖ mm (tracker "
                                                                     "frame, predicted − read)")
    rms_mm: float | MISSING = MISSING
    max_mm: float | MISSING = MISSING
    per_stop: list[RobotStop] | MISSING = MISSING
    overall_sd: OverallSd | None | MISSING = MISSING
    sequential: SequentialTracker


class JointAdjustment(_Out):
    """The joint adjustment over every corner of every location (`analysis.adjustment: joint`,
    `services.joint_stage`); the camera transform's σ under the mount's frame name."""

    source: str = Field(description="joint | sequential: which path produced the numbers")
    rms_px: float | None
    sigma_px: float | None
    shared_intrinsics: bool
    mount: str | MISSING = Field(default=MISSING, description="eye_to_hand | eye_in_hand")
    robot_repeatability: RobotRepeatability | MISSING = MISSING
    iterations: int
    warnings: list[str]
    base_from_cam_sd: JointSd | None | MISSING = MISSING
    flange_from_cam_sd: JointSd | None | MISSING = MISSING
    uncertainty_map: UncertaintyMap | None | MISSING = MISSING
    overall_sd: OverallSd | None | MISSING = MISSING
    tracker: JointTracker | MISSING = MISSING
    sequential: SequentialTransforms


class PoseUnits(_Out):
    """How the robot pose file's units were read (declared or detected) and any rescale."""

    note: str
    rescaled_by: float | None


class RobotInfo(_Out):
    """The session's robot (robot.csv's convention and session.json's name and mount)."""

    name: str | None
    rotation: str | None
    mount: str | None
    n_poses: int


class HandEyeReport(_Out):
    """A location's hand-eye result against the robot's flange poses (`services.handeye.solve`, as stored) with
    the tracker-based error beside it; transforms mm under the mount's frame names (`camera_transform`,
    `board_transform`). Without a solve, `message` says why (and `checks`, `verdict` when the poses were
    refused); a key the stored document does not have is absent."""

    stops_without_robot_pose: list[str] | MISSING = MISSING
    message: str | MISSING = MISSING
    mount: str | MISSING = Field(default=MISSING, description="eye_to_hand | eye_in_hand")
    camera_transform: str | MISSING = MISSING
    board_transform: str | MISSING = MISSING
    base_from_cam: Matrix4 | MISSING = MISSING
    flange_from_board: Matrix4 | MISSING = MISSING
    flange_from_cam: Matrix4 | MISSING = MISSING
    base_from_board: Matrix4 | MISSING = MISSING
    method: str | MISSING = MISSING
    start: str | MISSING = MISSING
    solvers: dict[str, HandEyeSolver] | MISSING = MISSING
    n_stops: int | MISSING = MISSING
    ex_mm: float | None | MISSING = MISSING
    ey_mm: float | None | MISSING = MISSING
    ez_mm: float | None | MISSING = MISSING
    overall_mm: float | None | MISSING = MISSING
    rms_mm: float | None | MISSING = MISSING
    max_mm: float | None | MISSING = MISSING
    loo_overall_mm: float | None | MISSING = MISSING
    base_from_cam_sd: TransformSd | None | MISSING = MISSING
    flange_from_cam_sd: TransformSd | None | MISSING = MISSING
    reprojection_rms_px: float | None | MISSING = MISSING
    jacobian_condition: float | None | MISSING = MISSING
    solver_spread_deg: float | None | MISSING = MISSING
    solver_spread_mm: float | None | MISSING = MISSING
    order_spread_deg: float | None | MISSING = MISSING
    order_spread_mm: float | None | MISSING = MISSING
    rotation_diversity_deg: float | None | MISSING = MISSING
    rotation_axis_spread_deg: float | None | MISSING = MISSING
    corners: str | MISSING = Field(default=MISSING, description="detected | projected: the corners the solve used")
    per_stop: list[HandEyeStop] | MISSING = MISSING
    warnings: list[str] | MISSING = MISSING
    split_half: SplitHalf | None | MISSING = MISSING
    checks: list[HandEyeCheck] | MISSING = MISSING
    verdict: HandEyeVerdict | MISSING = MISSING
    camera_frames: CameraFrames | MISSING = MISSING
    exports: dict[str, str] | MISSING = Field(default=MISSING, description="the transform in each robot format")
    tracker_from_base: TrackerFromBase | None | MISSING = MISSING
    intrinsics_sd: IntrinsicsSd | None | MISSING = MISSING
    adjustment: JointAdjustment | MISSING = MISSING
    pose_units: PoseUnits | MISSING = MISSING
    tracker_overall_mm: float | None = Field(description="the tracker-based detection error, mm")
    robot: RobotInfo
