"""The whole analysis of one camera location, as one typed, frozen value: `LocationAnalysis`.

It is what the analysis stages (`vantage.services.pipeline`) hand to the store (`vantage.store.results`
writes and reads its rows) and what the report and the viewer read back:

- `result`: the calibration, views and ΔY (`vantage.core.result.LocationResult`; px, mm, cam_from_board),
- `registration`: tracker_from_cam fitted on the board centres (`vantage.core.registration.Registration`,
  mm; None without a tracker or with fewer than 3 shared stops),
- `handeye`: the hand-eye result against the robot's flange poses (None without robot poses), still the
  JSON-safe dict `vantage.services.handeye.solve` returns (mm, rad; base_from_cam, flange_from_board) while
  that module's owner reworks it — `HandEyeResult` names the type so the rest does not change when it does,
- `study`: the burst study (`BurstStudy`: one filter study, and its mean×N family as the averaging table;
  None without bursts).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from vantage.core.averaging import AveragingStudy
from vantage.core.filters import FilterStudy
from vantage.core.registration import Registration
from vantage.core.result import LocationResult

#: The hand-eye result of one location (`vantage.services.handeye.solve`): a JSON-safe dict, or with fewer than
#: 3 usable stops `{"message": ...}`.
HandEyeResult = dict[str, Any]


@dataclass(frozen=True)
class BurstStudy:
    """The frame-processing study of one location's bursts: the filter study (every candidate filter; mm, px,
    ms) and `averaging`, its mean×N rows as the paper's averaging table (`vantage.core.filters.averaging_of`:
    the same images and criterion, not a second study)."""

    averaging: AveragingStudy
    filters: FilterStudy


@dataclass(frozen=True)
class LocationAnalysis:
    """One location's result against its references (see the module docstring for each part)."""

    result: LocationResult
    registration: Registration | None = None
    handeye: HandEyeResult | None = None
    study: BurstStudy | None = None

    @property
    def label(self) -> str:
        return self.result.label
