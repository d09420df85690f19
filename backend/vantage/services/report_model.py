"""The session report's typed shape (pydantic): what `services.report.build_report` returns, what
GET /api/v1/sessions/{id}/report answers (its OpenAPI schema), what the page and `vantage report` read.

Lengths mm (d also in cm, as the page shows it), angles degrees, f in mm of ΔY per cm of travel *and* per
mm (both labelled), pixels OpenCV's. ΔY figures are the **mean** over a location's views unless a key says
`sum`; a location's fields carry the names of `vantage.core.result.LocationResult` (`delta_y_mean_mm`,
`delta_y_sum_mm`, `overall_error_mm`). A key that a sub-document has only in some cases (an estimate's
`chi2` only when weighted, the evidence's `message` instead of its figures) is typed `X | MISSING`: absent
from the JSON when not set, never a `null` standing in for it.
"""

from __future__ import annotations

from pydantic import ConfigDict, Field

from vantage.services.report_base import ReportDoc as _Out
from vantage.services.report_decision_model import (
    CurvePoint,
    Estimate,
    Evidence,
    EvidenceMessage,
    FrameProcessing,
    GeometricFit,
    GeometricLine,
    GeometricPrediction,
    GeometricRow,
    Recommendation,
    StopSet,
)
from vantage.services.report_handeye_model import (
    CameraFrames,
    HandEyeCheck,
    HandEyeReport,
    HandEyeSolver,
    HandEyeStop,
    HandEyeVerdict,
    IntrinsicsSd,
    RobotInfo,
    RobotStop,
    SplitHalf,
    TrackerFromBase,
    TransformSd,
)
from vantage.services.report_study_model import (
    Consistency,
    FilterBest,
    FilterRow,
    FilterStudy,
    NoVerdict,
    OwnIntrinsics,
    SessionAnalysis,
    SharedIntrinsics,
    StdResampled,
    Uncertainty,
    Verdict,
    VerdictCheck,
    WorstView,
)

__all__ = [
    "AveragingBest",
    "AveragingTrial",
    "Bracket",
    "CalibrationChecks",
    "CameraFrames",
    "Check",
    "Consistency",
    "CurvePoint",
    "Estimate",
    "Evidence",
    "EvidenceMessage",
    "ExportFormat",
    "FilterBest",
    "FilterRow",
    "FilterStudy",
    "FrameProcessing",
    "GeometricFit",
    "GeometricLine",
    "GeometricPrediction",
    "GeometricRow",
    "HandEyeCheck",
    "HandEyeReport",
    "HandEyeSolver",
    "HandEyeStop",
    "HandEyeVerdict",
    "IntrinsicsSd",
    "LeastSquares",
    "NoVerdict",
    "OwnIntrinsics",
    "PredictionRow",
    "Recommendation",
    "RegistrationGeometry",
    "Report",
    "ReportBoard",
    "ReportCalibration",
    "ReportCamera",
    "ReportIntrinsics",
    "ReportLocation",
    "ReportPrediction",
    "ReportRegistration",
    "ReportSession",
    "ReportTracker",
    "ReportUnits",
    "ReportView",
    "RobotInfo",
    "RobotStop",
    "SessionAnalysis",
    "SharedIntrinsics",
    "SplitHalf",
    "StdResampled",
    "StopError",
    "StopSet",
    "TrackerFromBase",
    "TransformSd",
    "TwoPoint",
    "Uncertainty",
    "Verdict",
    "VerdictCheck",
    "WorstView",
]


class ReportSession(_Out):
    id: int
    name: str
    notes: str
    created_at: str = Field(description="ISO 8601, UTC")
    is_demo: bool
    analysis: SessionAnalysis | None = Field(description="the analysis options of session.json as stored")


class ReportCamera(_Out):
    name: str
    width_px: int | None
    height_px: int | None
    pixel_size_um: float | None
    lens_mm: float | None


class ReportBoard(_Out):
    cols: int = Field(description="inner corners along the board's x")
    rows: int = Field(description="inner corners along the board's y")
    square_mm: float
    pairing: str = Field(description="x_edges | y_edges: which edges the ΔY corner labels pair")
    use_outline: bool
    outline_width_mm: float | None
    outline_height_mm: float | None
    width_mm: float = Field(description="inner-corner extent W = (cols − 1)·square")
    height_mm: float = Field(description="inner-corner extent H = (rows − 1)·square")


class ReportTracker(_Out):
    n_readings: int


class Check(_Out):
    name: str
    kind: str = Field(description="limit | recommendation")
    status: str = Field(description="good | advice | bad | fixed")
    value: float | None
    threshold: float | None
    message: str
    action: str | None


class CalibrationChecks(_Out):
    """The quality checks judged now from the stored figures (null for an imported calibration)."""

    status: str = Field(description="good | advice | bad")
    checks: list[Check]
    warnings: list[str]


class ReportCalibration(_Out):
    source: str = Field(description="images | imported")
    source_format: str | None = Field(description="the imported file's format")
    fx: float = Field(description="px")
    fy: float = Field(description="px")
    cx: float = Field(description="px, OpenCV pixel origin")
    cy: float = Field(description="px, OpenCV pixel origin")
    skew: float
    dist: list[float] = Field(description="OpenCV order k1 k2 p1 p2 k3 [k4 k5 k6]")
    dist_model: str
    image_size: list[int] = Field(description="[width, height] px")
    rms_px: float | None
    std: dict[str, float | None] | None = Field(description="analytic 1σ of each parameter (px for fx…cy)")
    verdict: Verdict | NoVerdict | None = Field(description="the stored quality verdict ({} for a model read "
                                                            "from a file)")
    checks: CalibrationChecks | None


class StopError(_Out):
    stop: str
    ex_mm: float
    ey_mm: float
    ez_mm: float
    norm_mm: float
    loo_mm: float | None = Field(description="‖e‖ under the fit without this stop")


class ReportRegistration(_Out):
    """tracker_from_cam (R = Rz(α)·Ry(β)·Rx(γ), t mm) and the detection errors of its stops (tracker frame)."""

    method: str = Field(description="svd | simplex")
    n_frames: int
    alpha_deg: float
    beta_deg: float
    gamma_deg: float
    x_mm: float
    y_mm: float
    z_mm: float
    ex_mm: float = Field(description="mean |e_x| over the stops")
    ey_mm: float
    ez_mm: float
    overall_mm: float = Field(description="mean ‖e‖ over the stops")
    rms_mm: float
    max_mm: float
    loo_overall_mm: float | None = Field(description="mean ‖e‖, each stop under the fit without it")
    degenerate: bool = Field(description="the stops are (nearly) collinear")
    singular_values_mm: list[float]
    per_stop: list[StopError]


class RegistrationGeometry(_Out):
    collinearity_ratio: float | None
    collinear_limit: float
    geometry_note: str | None
    weak_rotation_sd_deg: float | None


class ExportFormat(_Out):
    format: str
    ok: bool = Field(description="the format can carry this location's model")
    reason: str | None = Field(description="why not")
    loses: list[str] = Field(description="what a file of it loses on reading back")


class AveragingTrial(_Out):
    n_frames: int
    ex_mm: float | None
    ey_mm: float | None
    ez_mm: float | None
    overall_mm: float | None = Field(description="detection error against the tracker at this N")
    corner_scatter_px: float | None
    pose_scatter_mm: float | None
    rms_px: float | None
    criterion: str | None
    is_best: bool | None = Field(description="the location's recommended frame processing (never a winner by "
                                             "noise); null for a study stored without uncertainty")
    criterion_value: float | None = Field(default=None, description="the study's criterion at this N, mm")
    criterion_sigma: float | None = Field(default=None, description="its paired-bootstrap σ, mm")
    within_noise: bool | None = Field(default=None, description="within the noise of the filter study's leader")
    images: int | None = Field(default=None, description="filtered images the board was found in")
    filter: str | None = Field(default=None, description="the family member's name in the filter study (mean×N)")
    is_leader: bool | None = Field(default=None, description="the filter study's leader (least criterion)")
    vs_leader_mm: float | None = Field(default=None, description="criterion − the filter study leader's, mm, as its "
                                       "row in `filters` (null: not scored, or stored before it was kept)")
    vs_leader_low_mm: float | None = Field(default=None, description="its paired interval's lower end, mm")
    vs_leader_high_mm: float | None = Field(default=None, description="its paired interval's upper end, mm")
    vs_leader_draws: int | None = Field(default=None, description="bootstrap draws where both could be formed")
    vs_leader_behind: str | None = Field(default=None, description="as its row in `filters`")


class ReportView(_Out):
    stop: str
    detected: bool
    failure_reason: str | None
    excluded: bool
    rms_px: float | None
    delta_y_mm: float | None = Field(description="Δy of the view (paper eq. 1), camera y, mm")
    image_sha256: str | None
    rvec: list[float] | None = Field(description="cam_from_board rotation (Rodrigues), rad")
    tvec_mm: list[float] | None = Field(description="cam_from_board translation, mm")


class ReportLocation(_Out):
    id: int
    label: str
    d_mm: float = Field(description="along the rail from the reference, mm")
    d_cm: float
    is_reference: bool
    position_mm: list[float] | None = Field(description="measured optical centre, mm")
    delta_y_mean_mm: float | None = Field(description="ΔY, mean of the views' Δy, mm")
    delta_y_sum_mm: float | None = Field(description="ΔY, sum of the views' Δy, mm")
    n_views: int | None
    n_images: int
    rms_px: float | None
    overall_error_mm: float | None = Field(description="detection error against the tracker: mean ‖e‖, mm")
    ex_mm: float | None
    ey_mm: float | None
    ez_mm: float | None
    calibration: ReportCalibration | None
    registration: ReportRegistration | None
    uncertainty: Uncertainty | None
    registration_geometry: RegistrationGeometry | None
    export_formats: list[ExportFormat]
    averaging: list[AveragingTrial] = Field(description="the mean×N family of the filter study")
    filters: FilterStudy | None
    best_filter: str | None
    views: list[ReportView]
    handeye: HandEyeReport | None = Field(description="the hand-eye result against the robot's poses, or a message")


class PredictionRow(_Out):
    location: str
    d_mm: float
    d_cm: float
    predicted_delta_y_mm: float
    measured_delta_y_mm: float
    residual_mm: float
    pi_low_mm: float | None
    pi_high_mm: float | None


class TwoPoint(_Out):
    reference: str
    with_: str = Field(alias="with")
    f_mm_per_mm: float
    f_mm_per_cm: float
    delta_y_ref_mm: float
    d0_mm: float
    d0_cm: float
    rows: list[PredictionRow]

    model_config = ConfigDict(extra="forbid", populate_by_name=True, serialize_by_alias=True)


class LeastSquares(_Out):
    f_mm_per_mm: float
    f_mm_per_cm: float
    f_se_mm_per_cm: float
    intercept_mm: float
    r2: float
    n: int
    confidence: float
    s_mm: float
    d0_mm: float
    d0_cm: float
    d0_se_mm: float | None
    d0_interval_mm: list[float] | None = Field(description="Fieller interval of d0; null when unbounded")
    rows: list[PredictionRow]


class Bracket(_Out):
    """d0 interpolated between the two neighbours where ΔY changes sign (`vantage.core.prediction.zero_bracket`)."""

    between: list[str]
    d0_mm: float = Field(description="from the reference, mm")
    d0_cm: float
    f_mm_per_cm: float | None


class ReportPrediction(_Out):
    delta_y_basis: str
    two_point: TwoPoint | None
    lstsq: LeastSquares | None
    message: str | None
    lstsq_message: str | None = None
    bracket: Bracket | None = None
    d0_mm: float | None = Field(default=None, description="the headline d0 from the reference, mm")
    basis: str | None = Field(default=None, description="bracket | lstsq | two_point")
    sentence: str | None = None
    stop_set: StopSet | None = Field(default=None, description="the stops every compared ΔY refers to")


class AveragingBest(_Out):
    """A location's recommended frame processing: the filter and its N together."""

    location: str
    n_frames: int
    criterion: str | None
    filter: str | None = None


class ReportIntrinsics(_Out):
    mode: str = Field(description="shared | per_location | file")
    shared: SharedIntrinsics | None
    by_location: dict[str, str | None]
    consistency: list[Consistency]
    inconsistent: list[str]
    warnings: list[str] = Field(default_factory=list, description="the shared camera model's own warnings, said "
                                "once here (each location lists only its own)")


class ReportUnits(_Out):
    length: str
    angle: str
    f: str
    delta_y: str


class Report(_Out):
    """Everything the session page shows."""

    session: ReportSession
    camera: ReportCamera
    board: ReportBoard
    tracker: ReportTracker
    locations: list[ReportLocation]
    prediction: ReportPrediction
    prediction_geometric: GeometricPrediction | None
    averaging_best: list[AveragingBest]
    evidence: Evidence | EvidenceMessage | None = Field(description="|ΔY| against the detection error")
    recommendation: Recommendation | None = Field(description="where to put the camera, with its interval")
    filter_recommendation: FrameProcessing | None = Field(description="the frame processing for the recommended "
                                                      "position (the reference's when there is none)")
    intrinsics: ReportIntrinsics
    units: ReportUnits
