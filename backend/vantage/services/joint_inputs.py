"""What the joint adjustment's stage (`services.joint_stage`) reads from a session, without the adjustment's own
imports (scipy's sparse and spatial modules): the stored tracker readings with their declared σ, and whether one
adjustment couples every location. The import, the extension and the re-solve read these on every session; only
a session with robot poses loads the adjustment itself."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from vantage.services.analysis_options import AnalysisOptions
from vantage.store.models import Session as SessionRow


class TrackerReadings(dict[str, np.ndarray]):
    """stop → the SMR point the tracker read there (3,), tracker frame, mm, carrying the tracker's σ per axis of a
    reading (mm) as session.json declares it (`tracker.sigma_mm`); None: not declared (`TRACKER_SIGMA_MM` is
    assumed, and the report says so)."""

    def __init__(self, points: Mapping[str, np.ndarray] | None = None, sigma_mm: float | None = None) -> None:
        super().__init__(points or {})
        self.sigma_mm = sigma_mm


def tracker_of(session: SessionRow) -> TrackerReadings:
    """The stored tracker readings of `session` (stop → SMR point (3,), tracker frame, mm) with its declared σ
    (mm, None when session.json declared none): what the import's joint stage adjusted, read back for a re-solve."""
    return TrackerReadings({t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in session.tracker_readings},
                           session.tracker_sigma_mm)


def couples_locations(options: AnalysisOptions, robot: Mapping[str, np.ndarray]) -> bool:
    """Whether a change at one location moves every location's hand-eye: `analysis.adjustment: joint` with robot
    poses adjusts every location in one problem (flange_from_board, the flange corrections and the tracker's
    unknowns are shared), so a re-solve must measure them all, each from its full own solve, as the import did."""
    return options.adjustment == "joint" and bool(robot)
