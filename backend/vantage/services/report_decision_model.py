"""The report's decision documents (pydantic): the recommended position with its estimates, the frame
processing for a spot, the evidence, the stop set ΔY is compared over, the geometric predictor. Lengths mm
(d from the reference unless named `_abs`), as in `services.report_model`."""

from __future__ import annotations

from pydantic import MISSING, Field

from vantage.services.report_base import FilterParams
from vantage.services.report_base import ReportDoc as _Out


class FrameProcessing(_Out):
    """The frame processing for one camera position: a filter and its N together
    (`vantage.core.recommendation.recommend_frames`)."""

    filter: str
    kind: str
    params: FilterParams
    n_frames: int
    within_noise: list[str] = Field(description="the candidates within the noise of the leader")
    leader: str | None = Field(default=None, description="the candidate with the least criterion (null: a study "
                               "stored without it)")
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
    least_error_abs_delta_y_mm: float
    least_abs_delta_y_label: str
    least_abs_delta_y_mm: float
    least_abs_delta_y_error_mm: float
    least_error_d_mm: float | None
    d0_mm: float | None
    least_error_to_d0_mm: float | None
    nearest_d0_label: str | None
    error_source: str = Field(description="tracker | robot")
    statements: list[str]
    least_error_at_least_abs_delta_y: bool


class StopSet(_Out):
    """The stops every compared ΔY refers to (`vantage.core.stop_effects.StopSet`)."""

    stops: list[str]
    method: str = Field(description="complete | stop effects | common stops")
    delta_y_mm: dict[str, float] = Field(description="ΔY (mean) by location over these stops, mm")
    missing: dict[str, list[str]] = Field(description="the stops each incomplete location lacks")
    left_out: list[str]
    sigma_added_mm: dict[str, float] = Field(description="σ(ΔY) added by what is missing, by location, mm")
    residual_sd_mm: float | None


class GeometricRow(_Out):
    location: str
    d_mm: float
    measured_delta_y_mm: float
    predicted_delta_y_mm: float
    residual_mm: float


class CurvePoint(_Out):
    d_mm: float = Field(description="along the rail, absolute, mm")
    delta_y_mm: float


class GeometricFit(_Out):
    """ΔY(d) of the geometric model (`vantage.core.delta_y_model`), mm; `d0_abs_mm` along the rail, `d0_mm` from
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
    delta_y_basis: str
    fit: GeometricFit | None
    message: str | None
    line: GeometricLine | MISSING = MISSING
    chosen: str | MISSING = Field(default=MISSING, description="geometric | line")
    reason: str | MISSING = MISSING
    line_extrapolated: bool | MISSING = MISSING
    caveat: str | None | MISSING = MISSING
