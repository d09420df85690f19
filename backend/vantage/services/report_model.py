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

from pydantic import MISSING, BaseModel, ConfigDict, Field


class _Out(BaseModel):
    # every key the report builds is declared: a key added without its field is an error, not a silent drop
    model_config = ConfigDict(extra="forbid")


#: A filter's parameters (`vantage.core.filters.FilterSpec.params`): name → number or word.
FilterParams = dict[str, int | float | str | bool]


class FrameProcessing(_Out):
    """The frame processing for one camera position: a filter and its N together
    (`vantage.core.recommendation.recommend_frames`)."""

    filter: str
    kind: str
    params: FilterParams
    n_frames: int
    within_noise: list[str] = Field(description="the candidates within the noise of the best")
    from_locations: list[str] = Field(description="the studied locations it comes from (two when they disagree)")
    decisive: bool
    basis: str


class Estimate(_Out):
    """One basis of the recommended position (`vantage.core.recommendation`), d in mm from the reference."""

    d_mm: float
    interval_mm: list[float] | None = Field(description="at the recommendation's confidence; null: unbounded")
    between: list[str] | MISSING = Field(default=MISSING, description="the two locations of a crossing")
    model_mm: float | None | MISSING = Field(default=MISSING, description="curvature term added to the interval")
    third: str | None | MISSING = Field(default=MISSING, description="the location that gave the curvature")
    noise_interval_mm: list[float] | None | MISSING = Field(default=MISSING, description="from σ(ΔY) alone")
    weighted: bool | MISSING = Field(default=MISSING, description="least squares weighted by σ(ΔY)")
    f_mm_per_mm: float | MISSING = MISSING
    chi2: float | MISSING = MISSING
    dof: int | MISSING = MISSING
    scale: float | MISSING = MISSING


class Recommendation(_Out):
    """Where to put the camera (`vantage.core.recommendation.Recommendation`), d in mm from the reference."""

    d_sigma_mm: float = Field(description="the locations' own position σ added to the interval, mm")
    d_mm: float | None
    interval_mm: list[float] | None
    confidence: float
    basis: str | None = Field(description="bracket | weighted_lsq | two_point")
    nearest_location: str | None
    move_mm: float | None = Field(description="from `from_location`, mm")
    from_location: str
    averaging: FrameProcessing | None = Field(description="the frame processing for the recommended position")
    conflicts: list[str]
    summary: str
    estimates: dict[str, Estimate] = Field(description="every basis that could be computed, by name")
    stops_left_out: StopSet | None = Field(description="the stop set, when not every location saw every stop")
    filter: FrameProcessing | None = Field(description="the same document as `averaging`")


class EvidenceMessage(_Out):
    message: str = Field(description="why there is no evidence check")


class Evidence(_Out):
    """|ΔY| against the detection error over the locations (`vantage.core.evidence.Evidence`), mm."""

    n: int
    spearman_rho: float
    spearman_p: float
    least_error_label: str
    least_error_mm: float
    least_error_abs_dY_mm: float
    least_abs_dY_label: str
    least_abs_dY_mm: float
    least_abs_dY_error_mm: float
    least_error_d_mm: float | None
    d0_mm: float | None
    least_error_to_d0_mm: float | None
    nearest_d0_label: str | None
    error_source: str = Field(description="tracker | robot")
    statements: list[str]
    least_error_at_least_abs_dY: bool


class StopSet(_Out):
    """The stops every compared ΔY refers to (`vantage.core.stop_effects.StopSet`)."""

    stops: list[str]
    method: str = Field(description="complete | stop effects | common stops")
    dY_mm: dict[str, float] = Field(description="ΔY (mean) by location over these stops, mm")
    missing: dict[str, list[str]] = Field(description="the stops each incomplete location lacks")
    left_out: list[str]
    sigma_added_mm: dict[str, float] = Field(description="σ(ΔY) added by what is missing, by location, mm")
    residual_sd_mm: float | None


class Consistency(_Out):
    """A location's own intrinsics against the shared ones (`vantage.core.intrinsics.Consistency`), px."""

    label: str
    own: dict[str, float]
    shared: dict[str, float]
    z: dict[str, float | None] = Field(description="|own − shared| / combined σ per parameter")
    worst: str | None
    worst_z: float | None
    flagged: bool
    limit_sigmas: float
    message: str


class StdResampled(_Out):
    """The jackknife σ of the intrinsics (px)."""

    fx: float | None
    fy: float | None
    cx: float | None
    cy: float | None
    method: str
    n: int
    n_views: int


class SharedIntrinsics(_Out):
    """The camera model every location shares in `shared` / `file` mode, px (without its jackknife replicates)."""

    fx: float
    fy: float
    cx: float
    cy: float
    skew: float
    dist: list[float]
    dist_model: str
    image_size: list[int]
    std: dict[str, float | None]
    std_resampled: StdResampled | None
    source: str


class VerdictCheck(_Out):
    name: str
    value: float | None
    threshold: float | None
    status: str
    message: str
    kind: str
    action: str | None


class WorstView(_Out):
    stop: str
    rms_px: float


class Verdict(_Out):
    """The quality verdict stored with an image calibration."""

    notes: list[str]
    ok: bool
    checks: list[VerdictCheck]
    coverage_counts: list[list[int]] = Field(description="detected corners per image cell")
    worst_views: list[WorstView]
    warnings: list[str]


class NoVerdict(_Out):
    """The verdict of a model read from a file: nothing to judge (`{}`)."""


class SessionAnalysis(_Out):
    """session.json's `analysis` as stored (`services.manifest.AnalysisIn`); an option a session was stored
    without (before it existed) is absent."""

    dist_model: str | None | MISSING = MISSING
    detector: str | MISSING = MISSING
    registration: str | MISSING = MISSING
    filters: list[FilterParams] | None | MISSING = Field(
        default=MISSING, description="candidate filters ({kind, …params}); null: the default set")
    intrinsics: str | MISSING = MISSING
    skew: bool | MISSING = MISSING
    adjustment: str | MISSING = MISSING


class OwnIntrinsics(_Out):
    """A location's own calibration beside the shared one (px)."""

    fx: float
    fy: float
    cx: float
    cy: float
    std: dict[str, float | None]
    std_resampled: StdResampled | None
    rms_px: float | None
    verdict: Verdict | NoVerdict


class StudyIntrinsics(_Out):
    """The camera model a location's burst study or hand-eye used (so a re-solve can tell whether it still
    holds): fx, fy, cx, cy px, the distortion in OpenCV order, and σ of each (px; unitless for distortion)."""

    fx: float
    fy: float
    cx: float
    cy: float
    dist: list[float]
    dist_model: str
    std: dict[str, float | None]


class Uncertainty(_Out):
    """A location's σ (`camera_location.uncertainty`, without the jackknife replicates): σ(ΔY) mm and its parts,
    the intrinsics mode and its consistency check, the resampled intrinsics σ px, the error's σ mm."""

    std_resampled: StdResampled | None | MISSING = MISSING
    intrinsics_mode: str | MISSING = Field(default=MISSING, description="per_location | shared | file")
    intrinsics_source: str | None | MISSING = MISSING
    dY_mean_sigma_mm: float | MISSING = MISSING
    dY_sum_sigma_mm: float | MISSING = MISSING
    dY_intrinsics_sigma_mm: float | MISSING = MISSING
    dY_views_sigma_mm: float | MISSING = MISSING
    n_views: int | MISSING = MISSING
    method: str | MISSING = Field(default=MISSING, description="how σ(ΔY) was found")
    own_intrinsics: OwnIntrinsics | MISSING = MISSING
    consistency: Consistency | None | MISSING = MISSING
    shared_intrinsics: SharedIntrinsics | None | MISSING = MISSING
    overall_error_sigma_mm: float | None | MISSING = MISSING
    error_method: str | MISSING = MISSING
    study_intrinsics: StudyIntrinsics | MISSING = MISSING
    handeye_intrinsics: StudyIntrinsics | MISSING = MISSING


class FilterBest(_Out):
    filter: str
    kind: str
    params: FilterParams
    n_frames: int


class FilterRow(_Out):
    """One candidate of a location's filter study: errors mm against the tracker (or robot), scatter px/mm,
    costs by the cost model (ms per 1280×960 frame on the reference machine)."""

    filter: str
    kind: str
    params: FilterParams
    n_frames: int
    groups: int
    detected: int = Field(description="filtered images the board was found in")
    ex_mm: float | None
    ey_mm: float | None
    ez_mm: float | None
    overall_mm: float | None
    criterion_value: float | None
    criterion_sigma: float | None = Field(description="paired-bootstrap σ of the criterion, mm")
    corner_scatter_px: float | None
    pose_scatter_mm: float | None
    rms_px: float | None
    corner_shift_px: float | None
    cost_ms: float
    cost_ratio: float = Field(description="cost_ms / the reference decode of one frame")
    within_noise: bool
    is_best: bool
    is_leader: bool
    note: str | None
    cost_ops_per_px: float | MISSING = Field(default=MISSING, description="the cost model's figure (absent for a "
                                                                          "filter this version cannot read)")


class FilterStudy(_Out):
    """A location's filter study, its recommendation decided again from the stored rows
    (`services.report.filters_view`)."""

    criterion: str
    reference: str | None = Field(description="tracker | robot: what the detection error was measured against")
    best: FilterBest | None
    leader: str | None
    decisive: bool
    basis: str
    decode_ms: float
    resamples: int
    confidence: float
    rows: list[FilterRow]
    cost_model: str
    within_noise: list[str]


class GeometricRow(_Out):
    location: str
    d_mm: float
    measured_dY_mm: float
    predicted_dY_mm: float
    residual_mm: float


class CurvePoint(_Out):
    d_mm: float = Field(description="along the rail, absolute, mm")
    dY_mm: float


class GeometricFit(_Out):
    """ΔY(d) of the geometric model (`vantage.core.dy_model`), mm; `d0_abs_mm` along the rail, `d0_mm` from
    the reference."""

    A_mm: float
    A_se_mm: float | None
    L_mm: float
    L_se_mm: float | None
    d0_abs_mm: float
    d0_mm: float
    d0_cm: float
    d0_se_mm: float | None
    s_mm: float
    n: int
    rows: list[GeometricRow]
    curve: list[CurvePoint]


class GeometricLine(_Out):
    s_mm: float
    d0_abs_mm: float | None
    d0_mm: float | None


class GeometricPrediction(_Out):
    """The predictor from measured positions (`services.geometric.geometric_dict`) against the line."""

    model: str
    dY_basis: str
    fit: GeometricFit | None
    message: str | None
    line: GeometricLine | MISSING = MISSING
    chosen: str | MISSING = Field(default=MISSING, description="geometric | line")
    reason: str | MISSING = MISSING
    line_extrapolated: bool | MISSING = MISSING
    caveat: str | None | MISSING = MISSING


Matrix4 = list[list[float]]  # a 4×4 rigid transform, rows, translation mm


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

    difference_mm: float
    difference_deg: float
    predicted_difference_mm: float | None
    predicted_difference_deg: float | None
    cross_prediction_mm: float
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


class RobotInfo(_Out):
    name: str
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
    tracker_overall_mm: float | None = Field(description="the tracker-based detection error, mm")
    robot: RobotInfo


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
    within_noise: bool | None = Field(default=None, description="within the noise of the best candidate")
    images: int | None = Field(default=None, description="filtered images the board was found in")
    filter: str | None = Field(default=None, description="the family member's name in the filter study (mean×N)")


class ReportView(_Out):
    stop: str
    detected: bool
    failure_reason: str | None
    excluded: bool
    rms_px: float | None
    dy_mm: float | None = Field(description="Δy of the view (paper eq. 1), camera y, mm")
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
    predicted_dY_mm: float
    measured_dY_mm: float
    residual_mm: float
    pi_low_mm: float | None
    pi_high_mm: float | None


class TwoPoint(_Out):
    reference: str
    with_: str = Field(alias="with")
    f_mm_per_mm: float
    f_mm_per_cm: float
    dY_ref_mm: float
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
    dY_basis: str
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


class ReportUnits(_Out):
    length: str
    angle: str
    f: str
    dY: str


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
