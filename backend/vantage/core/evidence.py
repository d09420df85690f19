"""How far the data support the paper's rule "smaller |ΔY| → smaller detection error", as facts.

Nothing here assumes the rule. For n locations it reports the Spearman rank correlation of |ΔY| with
the detection error (ρ, its two-sided p-value, n), which location has the least error and which the
least |ΔY|, whether they coincide, and — given d and the predicted optimum d0 — how far the
least-error location lies from d0. (On the paper's own Table IV the least error is at LOC2, 0.93 mm,
not at the optimum, 1.25 mm; ρ = 0.571 with p ≈ 0.18 over 7 locations.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vantage.errors import InvalidInputError


@dataclass(frozen=True)
class Evidence:
    """Facts about |ΔY| (mm) versus detection error (mm) over `n` locations.

    `spearman_rho`, `spearman_p` (two-sided, scipy.stats.spearmanr; ties get average ranks).
    `least_error_*`: the location with the smallest error; `least_abs_delta_y_*`: with the smallest |ΔY|.
    `least_error_d_mm`, `d0_mm`, `least_error_to_d0_mm` (mm from the reference) are set when d and d0
    were given and the least-error location has a d; `nearest_d0_label` is the location closest to d0.
    """

    n: int
    spearman_rho: float
    spearman_p: float
    least_error_label: str
    least_error_mm: float
    least_error_abs_delta_y_mm: float
    least_abs_delta_y_label: str
    least_abs_delta_y_mm: float
    least_abs_delta_y_error_mm: float
    least_error_d_mm: float | None = None
    d0_mm: float | None = None
    least_error_to_d0_mm: float | None = None
    nearest_d0_label: str | None = None
    error_source: str = "tracker"

    @property
    def least_error_at_least_abs_delta_y(self) -> bool:
        return self.least_error_label == self.least_abs_delta_y_label

    def facts(self) -> list[str]:
        """One plain sentence per finding, for the report page and the CLI."""
        out = [] if self.error_source == "tracker" else [
            "No laser tracker: the detection error here is the robot-based one (the hand-eye calibration's "
            "board-centre error against the robot's own poses, robot base frame)."]
        out += [
            f"Spearman rank correlation of |ΔY| with the detection error: ρ = {self.spearman_rho:.3f}, "
            f"p = {self.spearman_p:.3g}, n = {self.n} locations.",
            f"Least detection error: {self.least_error_label} ({self.least_error_mm:.3g} mm, "
            f"|ΔY| = {self.least_error_abs_delta_y_mm:.4g} mm).",
            f"Least |ΔY|: {self.least_abs_delta_y_label} ({self.least_abs_delta_y_mm:.4g} mm, error "
            f"{self.least_abs_delta_y_error_mm:.3g} mm).",
            "The least error is at the least |ΔY|." if self.least_error_at_least_abs_delta_y
            else "The least error is NOT at the least |ΔY|.",
        ]
        if self.least_error_to_d0_mm is not None:
            out.append(f"The least-error location is {self.least_error_to_d0_mm:.4g} mm from the predicted "
                       f"optimum d0 = {self.d0_mm:.4g} mm (nearest location to d0: {self.nearest_d0_label}).")
        return out


def evidence_check(
    labels: list[str] | tuple[str, ...],
    delta_y_mm: ArrayLike,
    error_mm: ArrayLike,
    d_mm: list[float | None] | tuple[float | None, ...] | None = None,
    d0_mm: float | None = None,
    error_source: str = "tracker",
) -> Evidence:
    """Evidence for the ΔY rule over n ≥ 3 locations.

    `labels` (n,), `delta_y_mm` (n,) ΔY per location (mm; sign ignored), `error_mm` (n,) detection error
    (mm, e.g. the overall mean ‖e‖). `d_mm` (n,) optional travel from the reference (mm, None where
    unknown) and `d0_mm` the predicted optimum (mm). `error_source` says what the errors were measured
    against: "tracker" (laser tracker) or "robot" (the hand-eye calibration's robot-based error). Ties
    for the least value go to the first listed.
    Raises `InvalidInputError` on mismatched lengths, fewer than 3 locations, NaN, a negative error or
    a constant column (no ranking possible).
    """
    names = [str(x) for x in labels]
    dy = np.abs(np.asarray(delta_y_mm, dtype=np.float64).ravel())
    err = np.asarray(error_mm, dtype=np.float64).ravel()
    n = len(names)
    if dy.size != n or err.size != n:
        raise InvalidInputError(f"{n} labels, {dy.size} ΔY values and {err.size} errors; expected one each")
    if n < 3:
        raise InvalidInputError(f"a rank correlation needs at least 3 locations, got {n}")
    if len(set(names)) != n:
        raise InvalidInputError(f"location labels must be unique, got {names}")
    if not (np.all(np.isfinite(dy)) and np.all(np.isfinite(err))):
        raise InvalidInputError("ΔY or error values contain NaN or inf")
    if np.any(err < 0):
        raise InvalidInputError(f"detection errors must be ≥ 0 mm, got {err.tolist()}")
    for name, values in (("|ΔY|", dy), ("detection error", err)):
        if np.all(values == values[0]):
            raise InvalidInputError(f"{name} is the same at every location; no rank correlation exists")
    from scipy import stats  # here, not at the top: scipy.stats costs every importer ≈ 75 MB and 0.5 s

    res = stats.spearmanr(dy, err)
    i_err = int(np.argmin(err))
    i_delta_y = int(np.argmin(dy))
    ev: dict[str, Any] = dict(
        error_source=error_source, n=n, spearman_rho=float(res.statistic), spearman_p=float(res.pvalue),
        least_error_label=names[i_err], least_error_mm=float(err[i_err]), least_error_abs_delta_y_mm=float(dy[i_err]),
        least_abs_delta_y_label=names[i_delta_y], least_abs_delta_y_mm=float(dy[i_delta_y]),
        least_abs_delta_y_error_mm=float(err[i_delta_y]),
    )
    if d_mm is not None:
        if len(d_mm) != n:
            raise InvalidInputError(f"{len(d_mm)} distances for {n} locations")
        for v in d_mm:
            if v is not None and not math.isfinite(v):
                raise InvalidInputError(f"distances must be finite mm or None, got {list(d_mm)}")
        if d0_mm is not None:
            if not math.isfinite(d0_mm):
                raise InvalidInputError(f"d0 must be a finite number of mm, got {d0_mm}")
            ev["d0_mm"] = float(d0_mm)
            known = [(abs(v - d0_mm), names[k]) for k, v in enumerate(d_mm) if v is not None]
            if known:
                ev["nearest_d0_label"] = min(known)[1]
            if (d_err := d_mm[i_err]) is not None:
                ev["least_error_d_mm"] = float(d_err)
                ev["least_error_to_d0_mm"] = float(abs(d_err - d0_mm))
        elif (d_err := d_mm[i_err]) is not None:
            ev["least_error_d_mm"] = float(d_err)
    return Evidence(**ev)
