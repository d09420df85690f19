"""ΔY of locations whose views cover different stops: the stop-effect model Δy = location + stop.

A location's ΔY (mean over its views, paper eq. 2) depends on which robot stops it saw: each stop holds the
board at its own orientation, so a location missing one stop (a refused or excluded view) has a mean over
another stop set than its neighbours, and its ΔY moves by that stop's effect — not by anything about the
location. Compared over a common set of stops the locations are comparable again.

Model: Δy_{l,s} = a_l + b_s + ε (mm, camera y; l a location, s a stop), fitted by least squares over the
observed (location, stop) cells. Every location's ΔY is then given over the same stop set S (the union of the
stops seen): ΔY_l = a_l + mean_{s∈S} b_s — for a location that saw every stop of S exactly the mean of its
views (the row's normal equation), for one that missed k stops its observed views corrected by the effects
of the stops it missed, as the other locations saw them. The residual standard deviation s (mm) of the fit —
how far Δy departs from location + stop — bounds what the k imputed cells can be off by: the ΔY of an
incomplete location gets the added σ  s·√(k·(1 + k/n))/|S|  (n its observed stops), which widens every
interval built on it. With no residual degree of freedom the locations are compared over the stops all of
them saw (their intersection) instead, and that is said.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from vantage.errors import InvalidInputError


@dataclass(frozen=True)
class StopSet:
    """The locations' ΔY over one stop set (module docstring); lengths mm.

    `stops`: the stop set S every `delta_y_mm` refers to; `method`: "complete" (every location saw every stop of S),
    "stop effects" (the model filled the missing cells) or "common stops" (S is the intersection);
    `missing`: label → the stops of the union it lacks; `left_out`: stops of the union not in S (common stops
    only); `sigma_added_mm`: label → the σ the imputation adds (0 for a complete location); `residual_sd_mm`:
    s of the fit (None without a residual degree of freedom)."""

    stops: tuple[str, ...]
    method: str
    delta_y_mm: dict[str, float]
    missing: dict[str, tuple[str, ...]] = field(default_factory=dict)
    left_out: tuple[str, ...] = ()
    sigma_added_mm: dict[str, float] = field(default_factory=dict)
    residual_sd_mm: float | None = None

    @property
    def incomplete(self) -> bool:
        return any(self.missing.values())


def stop_set_delta_y(delta_y_mm: Mapping[str, Mapping[str, float]]) -> StopSet:
    """The ΔY (mean, mm) of every location over one stop set, from its views' Δy (label → stop → Δy mm).

    Locations are kept in the given order, stops sorted; raises `InvalidInputError` for a location with no
    view or a non-finite Δy."""
    labels = list(delta_y_mm)
    for label in labels:
        if not delta_y_mm[label]:
            raise InvalidInputError(f"location {label}: no view with a Δy to compare over the stops")
        if not all(math.isfinite(v) for v in delta_y_mm[label].values()):
            raise InvalidInputError(f"location {label}: a view's Δy is NaN or inf")
    union = sorted({s for label in labels for s in delta_y_mm[label]})
    missing = {label: tuple(s for s in union if s not in delta_y_mm[label]) for label in labels}
    means = {label: float(np.mean([delta_y_mm[label][s] for s in union if s in delta_y_mm[label]])) for label in labels}
    if not any(missing.values()):
        return StopSet(tuple(union), "complete", means, missing, (), {label: 0.0 for label in labels}, None)
    cells = [(i, j, delta_y_mm[label][s]) for i, label in enumerate(labels) for j, s in enumerate(union)
             if s in delta_y_mm[label]]
    n_l, n_s = len(labels), len(union)
    dof = len(cells) - (n_l + n_s - 1)
    if dof <= 0:
        common = [s for s in union if all(s in delta_y_mm[label] for label in labels)]
        if not common:
            raise InvalidInputError("the locations share no stop and too few views to model the stops' effects")
        delta_y = {label: float(np.mean([delta_y_mm[label][s] for s in common])) for label in labels}
        return StopSet(tuple(common), "common stops", delta_y, missing, tuple(s for s in union if s not in common),
                       {label: 0.0 for label in labels}, None)
    X = np.zeros((len(cells), n_l + n_s))
    y = np.empty(len(cells))
    for k, (i, j, v) in enumerate(cells):
        X[k, i] = 1.0
        X[k, n_l + j] = 1.0
        y[k] = v
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)  # minimum norm: the gauge a_l + c, b_s − c cancels below
    resid = y - X @ coef
    s_r = math.sqrt(float(resid @ resid) / dof)
    b_mean = float(np.mean(coef[n_l:]))
    delta_y, added = {}, {}
    for i, label in enumerate(labels):
        k = len(missing[label])
        n = n_s - k
        delta_y[label] = means[label] if k == 0 else float(coef[i]) + b_mean
        added[label] = 0.0 if k == 0 else s_r * math.sqrt(k * (1.0 + k / n)) / n_s
    return StopSet(tuple(union), "stop effects", delta_y, missing, (), added, s_r)
