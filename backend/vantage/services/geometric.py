"""The geometric ΔY model of a session's locations beside the paper's line (`vantage.core.delta_y_model`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from vantage.core import delta_y_model
from vantage.errors import VantageError
from vantage.store.models import Session as SessionRow


def geometric_dict(session: SessionRow, delta_y_mm: Mapping[str, float] | None = None,
                   basis: str = "mean over views") -> dict[str, Any]:
    """The report's `prediction_geometric`: the fitted model, its residuals, the line's for comparison,
    which of the two the report chooses, and whether the line's zero is extrapolated. d in mm: `d0_mm`
    from the reference (as `prediction.d0_mm`), `d0_abs_mm` and the curve's `d_mm` absolute along the rail.
    `delta_y_mm` (mm, by label): each location's ΔY over one stop set (the report's `prediction.stop_set`,
    `basis` saying so) instead of its stored mean, so the model fits the ΔY the line and the headline use."""
    located = sorted((loc for loc in session.locations if loc.delta_y_mean_mm is not None), key=lambda x: x.d_mm)
    out: dict[str, Any] = {"model": delta_y_model.FORMULA, "delta_y_basis": basis, "fit": None, "message": None}
    measured = {loc.label: float(loc.delta_y_mean_mm if delta_y_mm is None else delta_y_mm[loc.label])
                for loc in located if loc.delta_y_mean_mm is not None}
    if len(located) < 4:
        out["message"] = (f"the geometric model has 3 parameters and needs ΔY at 4 or more locations, "
                          f"{len(located)} have one")
        return out
    reference = next((loc for loc in located if loc.is_reference), located[0])
    d = np.array([loc.d_mm for loc in located])
    y = np.array([measured[loc.label] for loc in located], dtype=np.float64)
    try:
        fit = delta_y_model.fit_geometric(d, y)
        line_s = delta_y_model.line_s_mm(d, y)
    except delta_y_model.UndeterminedFitError as exc:  # the line explains the data: it is the choice, no σ
        out.update(message=str(exc), chosen="line", reason=str(exc))
        return out
    except VantageError as exc:
        out["message"] = str(exc)
        return out
    slope, intercept = np.polyfit(d, y, 1)
    line_d0_abs = float(-intercept / slope) if slope != 0 else None
    lo, hi = float(d.min()), float(d.max())
    pad = 0.1 * (hi - lo)
    xs = np.linspace(min(lo - pad, fit.d0_mm), max(hi + pad, fit.d0_mm), 81)
    chosen = delta_y_model.choose(line_s, fit.s_mm)
    line_outside = line_d0_abs is not None and not lo <= line_d0_abs <= hi
    geo_outside = not lo <= fit.d0_mm <= hi
    caveat = None
    if line_outside and line_d0_abs is not None:
        caveat = (f"the line's zero (d = {line_d0_abs / 10:.1f} cm) is extrapolated beyond the measured locations "
                  f"({lo / 10:.1f}–{hi / 10:.1f} cm): ΔY is close to linear only near its zero (a sine of the yaw "
                  f"further out), so an extrapolated line misplaces it")
    elif geo_outside:
        caveat = (f"the model's zero (d = {fit.d0_mm / 10:.1f} cm) lies beyond the measured locations "
                  f"({lo / 10:.1f}–{hi / 10:.1f} cm): measure a location past it to confirm")
    out["fit"] = {
        "A_mm": fit.A_mm, "A_se_mm": fit.A_se_mm, "L_mm": fit.L_mm, "L_se_mm": fit.L_se_mm,
        "d0_abs_mm": fit.d0_mm, "d0_mm": fit.d0_mm - reference.d_mm, "d0_cm": (fit.d0_mm - reference.d_mm) / 10,
        "d0_se_mm": fit.d0_se_mm, "s_mm": fit.s_mm, "n": fit.n,
        "rows": [{"location": loc.label, "d_mm": loc.d_mm, "measured_delta_y_mm": measured[loc.label],
                  "predicted_delta_y_mm": float(p), "residual_mm": float(measured[loc.label] - p)}
                 for loc, p in zip(located, fit.predict(d), strict=True)],
        "curve": [{"d_mm": float(x), "delta_y_mm": float(v)} for x, v in zip(xs, fit.predict(xs), strict=True)],
    }
    out["line"] = {"s_mm": line_s, "d0_abs_mm": line_d0_abs,
                   "d0_mm": None if line_d0_abs is None else line_d0_abs - reference.d_mm}
    out["chosen"] = chosen
    winner = "geometric model" if chosen == "geometric" else "line"
    out["reason"] = (f"residual standard error {fit.s_mm:.3f} mm (geometric, 3 parameters) against "
                     f"{line_s:.3f} mm (line, 2 parameters): the {winner} fits the measured ΔY better")
    out["line_extrapolated"] = line_outside
    out["caveat"] = caveat
    return out
