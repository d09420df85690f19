"""`vantage predict`: the paper's location predictor (eq. 4) on a table of locations."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from vantage.core.prediction import MM_PER_CM, LocationDeltaY, Prediction, f_per_cm, f_per_mm, predict_locations
from vantage.core.tables import read_locations
from vantage.errors import VantageError


def _default_reference(name: str, locations: list[LocationDeltaY]) -> str:
    at_zero = [loc.label for loc in locations if loc.d_mm == 0.0]
    if len(at_zero) != 1:
        raise click.ClickException(
            f"{name}: pass --reference LABEL; expected exactly one location at d_cm = 0 to take as the "
            f"reference, found {at_zero or 'none'}"
        )
    return at_zero[0]


def prediction_json(pred: Prediction) -> dict[str, Any]:
    """The JSON document of `vantage predict` (d in cm, ΔY in mm, f in mm per cm of travel)."""
    out: dict[str, Any] = {
        "method": pred.method,
        "reference": pred.reference,
        "with": pred.with_label,
        "reference_delta_y_mm": pred.delta_y_ref_mm,
        "f_mm_per_cm": f_per_cm(pred.f_mm_per_mm),
        "f_mm_per_mm": pred.f_mm_per_mm,
        "d0_cm": pred.d0_mm / MM_PER_CM,
        "d0_mm": pred.d0_mm,
        "rows": [],
    }
    for r in pred.rows:
        row = {"location": r.label, "d_cm": r.d_mm / MM_PER_CM, "predicted_delta_y_mm": r.predicted_delta_y_mm,
               "measured_delta_y_mm": r.measured_delta_y_mm, "residual_mm": r.residual_mm}
        if r.pi_low_mm is not None:
            row["pi_low_mm"], row["pi_high_mm"] = r.pi_low_mm, r.pi_high_mm
        out["rows"].append(row)
    fit = pred.fit
    if fit is not None:
        interval = fit.d0_interval_mm()
        out.update({
            "intercept_delta_y_mm": fit.intercept_mm,
            "intercept_se_mm": fit.intercept_se_mm,
            "f_se_mm_per_cm": f_per_cm(fit.f_se_mm_per_mm),
            "r2": fit.r2,
            "s_mm": fit.s_mm,
            "dof": fit.dof,
            "confidence": fit.confidence,
            "prediction_interval": "Student-t prediction interval of a new location's ΔY",
            "d0_se_cm": fit.d0_se_mm / MM_PER_CM,
            "d0_se_method": "delta method",
            "d0_ci_cm": None if interval is None else [interval[0] / MM_PER_CM, interval[1] / MM_PER_CM],
            "d0_ci_method": "Fieller (inverse prediction); null when the slope is not significant",
        })
    return out


def _table(pred: Prediction) -> str:
    lines = [f"method {pred.method}, reference {pred.reference}"
             + (f", f from {pred.with_label}" if pred.with_label else "")]
    lines.append(f"f = {f_per_cm(pred.f_mm_per_mm):.6g} mm per cm   ΔY_r = {pred.delta_y_ref_mm:.6g} mm   "
                 f"d0 = {pred.d0_mm / MM_PER_CM:.4g} cm")
    fit = pred.fit
    if fit is not None:
        ci = fit.d0_interval_mm()
        ci_text = "unbounded" if ci is None else f"[{ci[0] / MM_PER_CM:.4g}, {ci[1] / MM_PER_CM:.4g}] cm"
        lines.append(f"se(f) = {f_per_cm(fit.f_se_mm_per_mm):.3g} mm per cm   R² = {fit.r2:.4f}   "
                     f"se(d0) = {fit.d0_se_mm / MM_PER_CM:.3g} cm (delta)   "
                     f"{fit.confidence:.0%} Fieller d0 {ci_text}")
    head = f"{'location':<12}{'d_cm':>10}{'predicted_mm':>15}{'measured_mm':>14}{'residual_mm':>14}"
    if fit is not None:
        head += f"{'PI_low':>10}{'PI_high':>10}"
    lines.append(head)
    for r in pred.rows:
        line = (f"{r.label:<12}{r.d_mm / MM_PER_CM:>10.4g}{r.predicted_delta_y_mm:>15.6g}{r.measured_delta_y_mm:>14.6g}"
                f"{r.residual_mm:>14.4g}")
        if r.pi_low_mm is not None:
            line += f"{r.pi_low_mm:>10.4g}{r.pi_high_mm:>10.4g}"
        lines.append(line)
    return "\n".join(lines)


@click.command("predict")
@click.argument("table", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--reference", metavar="LABEL", default=None,
              help="Reference location (d = 0). Default: the one row at d_cm = 0.")
@click.option("--with", "with_label", metavar="LABEL", default=None,
              help="Take f from the reference and this location (the paper's way).")
@click.option("--f-mm-per-cm", "f_cm", type=float, default=None, help="Use this f (mm of ΔY per cm of travel).")
@click.option("--lstsq", is_flag=True, help="Fit a least-squares line over all locations (the default).")
@click.option("--confidence", type=click.FloatRange(0.5, 0.999), default=0.95, show_default=True,
              help="Level of the lstsq intervals.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def predict(table: Path, reference: str | None, with_label: str | None, f_cm: float | None, lstsq: bool,
            confidence: float, as_json: bool) -> None:
    """Predict ΔY at every location of TABLE and the optimum d0 where ΔY = 0 (paper eq. 4).

    TABLE is a CSV with columns location,d_cm,dY_mm (d from the reference, cm; ΔY in mm), or one of the
    paper's prediction tables (location,reference_dY_mm,d_cm,...,measured_dY_mm), whose reference is
    added as REF at d = 0. Distances are re-based on the reference, so rail positions work too.
    """
    if sum([with_label is not None, f_cm is not None, lstsq]) > 1:
        raise click.ClickException("choose one of --with, --f-mm-per-cm and --lstsq")
    try:
        locations = read_locations(table)
        ref = reference if reference is not None else _default_reference(table.name, locations)
        pred = predict_locations(
            locations, ref, with_label=with_label,
            f_mm_per_mm=None if f_cm is None else f_per_mm(f_cm),
            lstsq=with_label is None and f_cm is None, confidence=confidence,
        )
    except VantageError as exc:
        raise click.ClickException(f"{table.name}: {exc}" if not str(exc).startswith(table.name) else str(exc)) \
            from exc
    click.echo(json.dumps(prediction_json(pred), indent=2) if as_json else _table(pred))
