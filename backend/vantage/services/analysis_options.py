"""The analysis options of a session (`analysis` of session.json), parsed once: every default is spelled here.

`session.json`'s schema (`manifest.AnalysisIn`), the CLI's option defaults, the import and extension jobs,
the calibration upload and the re-solve all take their values from `AnalysisOptions`: the manifest's
defaults are `DEFAULTS`, a stored session's options are `AnalysisOptions.of_stored(session.analysis)`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from vantage.core import resampling
from vantage.core.calibration import CalibrationOptions
from vantage.core.camera_model import DistortionModel
from vantage.core.detection import Detector
from vantage.core.filters import DEFAULT_FILTERS, FilterSpec, parse_filters
from vantage.core.registration import Method

#: The model a calibration whose model nobody named starts from; its k3 is dropped when the views do not
#: determine it (`vantage.core.calibration.calibrate`, `CalibrationOptions.drop_undetermined_k3`).
BY_DATA_MODEL: DistortionModel = "k1k2p1p2k3"

IntrinsicsMode = Literal["per_location", "shared", "file"]
Adjustment = Literal["sequential", "joint"]
#: `analysis.intrinsics` of a session stored before the field existed: each location had its own model.
STORED_INTRINSICS_DEFAULT: IntrinsicsMode = "per_location"


@dataclass(frozen=True)
class AnalysisOptions:
    """How a session's locations are analysed (README "Import layout", `analysis`)."""

    #: Distortion terms of the calibration (`vantage.core.camera_model.DistortionModel`); None (not named
    #: in session.json, or null) = chosen by the data: `BY_DATA_MODEL`, k3 dropped when σ_k3 > |k3|.
    dist_model: DistortionModel | None = None
    #: Board detector: "classic" (with the SB passes as fallback) or "sb" (README "Detection on real images").
    detector: Detector = "classic"
    #: Fit of `tracker_from_cam` (and of every averaging and filter study row): "svd" or the paper's "simplex".
    registration: Method = "svd"
    #: Candidate filters of the filter study (`analysis.filters`; None there = these defaults).
    filters: tuple[FilterSpec, ...] = DEFAULT_FILTERS
    #: One camera model per location, one joint model, or the model of the intrinsics file / image set.
    intrinsics: IntrinsicsMode = "shared"
    #: Jackknife groups of the resampled σ (0: no resampling); VANTAGE_RESAMPLE, not part of session.json.
    resample: int = resampling.DEFAULT_GROUPS
    #: In `file` mode: the intrinsics file, or the intrinsics image set (stop → path), relative to the
    #: session folder (from the import plan; not part of the stored options).
    intrinsics_file: Path | None = None
    intrinsics_images: dict[str, Path] | None = field(default=None, hash=False)
    #: Estimate the skew γ = K[0, 1] (`vantage.core.skew_refinement`); `analysis.skew`.
    skew: bool = False
    #: "joint": the hand-eye numbers from one adjustment over every corner (`services.joint_stage`);
    #: "sequential": intrinsics, poses, then each location's hand-eye. `analysis.adjustment`.
    adjustment: Adjustment = "sequential"

    @property
    def options(self) -> CalibrationOptions:
        """The calibration's options (`vantage.core.calibration`)."""
        return CalibrationOptions(**distortion_options(self.dist_model), skew=self.skew)

    @classmethod
    def of_stored(cls, stored: Mapping[str, Any] | None, resample: int = resampling.DEFAULT_GROUPS
                  ) -> AnalysisOptions:
        """The options of a stored session (`Session.analysis`: session.json's `analysis` as validated by the
        manifest); keys it lacks take the defaults above, but `intrinsics` of an older session
        `STORED_INTRINSICS_DEFAULT`."""
        a = stored or {}
        raw_filters = a.get("filters")
        return cls(dist_model=a.get("dist_model") or DEFAULTS.dist_model,
                   detector=a.get("detector", DEFAULTS.detector),
                   registration=a.get("registration", DEFAULTS.registration),
                   filters=DEFAULTS.filters if raw_filters is None else parse_filters(raw_filters),
                   intrinsics=a.get("intrinsics", STORED_INTRINSICS_DEFAULT), resample=resample,
                   skew=bool(a.get("skew", DEFAULTS.skew)), adjustment=a.get("adjustment", DEFAULTS.adjustment))


#: The defaults of session.json's `analysis` block and of the CLI's options.
DEFAULTS = AnalysisOptions()


def distortion_options(dist_model: DistortionModel | None) -> dict[str, Any]:
    """`CalibrationOptions` fields for a named model (kept as it is), or None: chosen by the data."""
    return {"dist_model": dist_model or BY_DATA_MODEL, "drop_undetermined_k3": dist_model is None}
