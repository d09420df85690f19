"""The report's documents of a location's stored studies (pydantic): the calibration verdict, the uncertainty
with the intrinsics mode and its consistency check, the shared intrinsics, the filter study, and the
session's analysis options as stored. Pixels px, lengths mm, as in `services.report_model`."""

from __future__ import annotations

from pydantic import MISSING, Field

from vantage.services.report_base import FilterParams
from vantage.services.report_base import ReportDoc as _Out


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
    """The verdict of a model read from a file: nothing to judge (`{}`; a stored verdict with keys is a `Verdict`)."""

    drops_stored_keys = False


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
    delta_y_mean_sigma_mm: float | MISSING = MISSING
    delta_y_sum_sigma_mm: float | MISSING = MISSING
    delta_y_intrinsics_sigma_mm: float | MISSING = MISSING
    delta_y_views_sigma_mm: float | MISSING = MISSING
    n_views: int | MISSING = MISSING
    method: str | MISSING = Field(default=MISSING, description="how σ(ΔY) was found")
    own_intrinsics: OwnIntrinsics | MISSING = MISSING
    consistency: Consistency | None | MISSING = MISSING
    shared_intrinsics: SharedIntrinsics | None | MISSING = MISSING
    overall_error_sigma_mm: float | None | MISSING = MISSING
    error_method: str | MISSING = MISSING
    study_intrinsics: StudyIntrinsics | MISSING = Field(default=MISSING, description="the model the study used")
    handeye_intrinsics: StudyIntrinsics | MISSING = Field(default=MISSING, description="the model the hand-eye used")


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
    vs_leader_mm: float | None = Field(default=None, description="criterion − the leader's, mm (0 for the "
                                       "leader); null: not scored, or a study stored before it was kept")
    vs_leader_low_mm: float | None = Field(default=None, description="lower end of the paired-bootstrap interval "
                                           "(at `confidence`) of that difference, mm: within the noise needs ≤ 0 "
                                           "here and at every row of smaller criterion; null: none (the leader, or "
                                           "fewer than 10 paired draws)")
    vs_leader_high_mm: float | None = Field(default=None, description="upper end of that interval, mm")
    vs_leader_draws: int | None = Field(default=None, description="bootstrap draws where both it and the leader "
                                        "could be formed")
    vs_leader_behind: str | None = Field(default=None, description="for a row not within the noise although its "
                                         "interval reaches 0: the candidate of smaller criterion shown worse, "
                                         "below which none is within")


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
    common_stops: list[str] | None = Field(default=None, description="the stops every compared candidate was "
                                           "scored on; null: a study stored before they were kept (its criterion's "
                                           "text may still give their count)")
    stops: list[str] | None = Field(default=None, description="every stop with a burst; null: as common_stops")
    stops_note: str = Field(default="", description="which stops every candidate was scored on, in words (or that "
                            "a study stored before they were kept does not say)")
