"""The bounds of one plan: its estimated work and memory, checked before it starts, and when it must stop.

`PlanBudget` admits a plan of C candidates × M stops × N board corners (`plan_cost`), sets the batch of
candidates the planner predicts at once, and is checked between batches (`PlanStoppedError`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from vantage.errors import InvalidInputError, UnavailableError

#: Most candidates per batch of the survey (visibility and normal equations; the memory bound may make it fewer).
CHUNK = 64
#: Most candidates propagated together (whole batches; the memory bound may make it fewer): a propagation's fixed
#: cost (≈ 1.3 ms of small numpy calls on the benchmark's cell) is then paid once for up to this many candidates.
PROPAGATION_GROUP = 256


class PlanTooLargeError(InvalidInputError):
    """A plan whose estimated work or memory, computed from its inputs before it starts, passes a limit."""


class PlanStoppedError(UnavailableError):
    """A plan stopped between two batches of candidates: its deadline passed, or its client went away."""


def plan_cost(n_candidates: int, n_stops: int, n_corners: int) -> tuple[float, float]:
    """(floating-point operations, bytes per candidate in flight) a plan of these sizes needs, estimated.

    Per candidate: the projections and jacobians of every stop's corners (≈ 400 operations and ≈ 300 bytes
    of arrays per stop and corner), and the stops' joint covariance (3M × 3M): its projection onto the
    registration's residual space and Cholesky factor (≈ 350·M³) and the 256 samples of its spread
    (≈ 4700·M²), with ≈ 10 such matrices alive (720·M² bytes). The bytes came out 1.5–2× numpy's peak
    allocation (tracemalloc) on cells of 8–100 stops and 88–2400 corners; one operation took 1–5 ns there.
    """
    m, n = float(n_stops), float(n_corners)
    per_candidate_ops = 350.0 * m**3 + 4700.0 * m**2 + 400.0 * m * n
    per_candidate_bytes = 300.0 * m * n + 720.0 * m**2 + 8000.0 * m
    return n_candidates * per_candidate_ops, per_candidate_bytes


@dataclass(frozen=True)
class PlanBudget:
    """The bounds of one plan (README "Plan"; settings VANTAGE_PLAN_*), checked before it starts, and the
    conditions that stop it between batches of candidates.

    `max_candidates`; `max_work`: estimated floating-point operations (`plan_cost`); `max_memory_mb`:
    arrays in flight, MiB (the batch of candidates shrinks to fit it; one candidate over it is refused);
    `deadline`: a `time.monotonic()` instant after which the plan stops (None: none); `cancelled`:
    returns True once the plan's result is no longer wanted (its client went away).
    """

    max_candidates: int = 2000
    max_work: float = 2e10
    max_memory_mb: float = 512.0
    timeout_s: float | None = None
    deadline: float | None = None
    cancelled: Callable[[], bool] | None = None

    def admit(self, n_candidates: int, n_stops: int, n_corners: int) -> int:
        """The batch size (candidates at once) for a plan of these sizes; `PlanTooLargeError` naming the
        limit it passes."""
        sizes = f"{n_candidates} candidates × {n_stops} stops × {n_corners} board corners"
        if n_candidates > self.max_candidates:
            raise PlanTooLargeError(f"the plan has {sizes}: more than {self.max_candidates} candidates "
                                    "(VANTAGE_PLAN_MAX_CANDIDATES)")
        ops, per_candidate = plan_cost(n_candidates, n_stops, n_corners)
        budget = self.max_memory_mb * 2**20
        if per_candidate > budget:
            raise PlanTooLargeError(
                f"the plan has {sizes}: one candidate needs about {per_candidate / 2**20:.3g} MiB, over the limit "
                f"of {self.max_memory_mb:g} MiB (VANTAGE_PLAN_MAX_MEMORY_MB); use fewer stops or corners")
        if ops > self.max_work:
            raise PlanTooLargeError(
                f"the plan has {sizes}: about {ops:.3g} operations, over the limit of {self.max_work:.3g} "
                "(VANTAGE_PLAN_MAX_WORK); use fewer stops, candidates or corners")
        return max(1, min(CHUNK, int(budget // per_candidate)))

    def propagation_group(self, chunk: int, n_stops: int) -> int:
        """Candidates propagated together: whole batches of `chunk` (`admit`), at most `PROPAGATION_GROUP` and
        as many as the propagation's share of `plan_cost`'s bytes (the stops' joint covariances, 720·M² + 8000·M
        per candidate) fits in `max_memory_mb`; one batch at least."""
        m = float(n_stops)
        fits = int(self.max_memory_mb * 2**20 // (720.0 * m**2 + 8000.0 * m))
        return chunk * max(1, min(PROPAGATION_GROUP, fits) // chunk)

    def checkpoint(self, done: int, total: int) -> None:
        """Raise `PlanStoppedError` if the plan must stop now (`done` of `total` candidates predicted)."""
        if self.cancelled is not None and self.cancelled():
            raise PlanStoppedError(f"the plan was stopped after {done} of {total} candidates: its client went away")
        if self.deadline is not None and time.monotonic() > self.deadline:
            limit = f"{self.timeout_s:g} s " if self.timeout_s is not None else ""
            raise PlanStoppedError(
                f"the plan ran past its time limit {limit}(VANTAGE_PLAN_TIMEOUT_S) after {done} of {total} "
                "candidates; plan fewer candidates or stops, or retry when the server is less busy",
                retry_after_s=60)
