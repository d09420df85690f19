"""`vantage plan`: the predicted ΔY and detection error over candidate camera positions, before mounting."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from vantage.errors import VantageError


def ranked(candidates: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The candidates best first: the usable ones by predicted overall error (mm, ascending; the first is
    the plan's `best`), then the unusable ones in the plan's order (rail order, or x, y, z on a grid)."""
    usable = sorted((c for c in candidates if c["usable"] and c["predicted_overall_mm"] is not None),
                    key=lambda c: c["predicted_overall_mm"])
    return usable + [c for c in candidates if not (c["usable"] and c["predicted_overall_mm"] is not None)]


def _table(out: dict[str, Any]) -> None:
    kind = out.get("kind")
    click.echo(f"{len(out['candidates'])} candidates ({kind}); {out['assumptions']['stops']} stops; "
               f"σ = {out['assumptions']['effective_corner_noise_px']:.3f} px per axis; "
               f"intrinsics {out['assumptions'].get('intrinsics_note', out['assumptions']['intrinsics'])}")
    if out["best"]:
        click.echo(f"best: {out['best']['reason']}")
    best_at = out["best"]["position_mm"] if out["best"] else None
    click.echo(f"  {'where':<24}{'usable':>7}{'stops':>6}{'ΔY mean':>9}{'overall':>9}{'10–90 %':>15}  reasons")
    for c in ranked(out["candidates"]):
        where = (f"d = {c['d_mm']:.0f} mm" if c["d_mm"] is not None
                 else "(" + ", ".join(f"{v:.0f}" for v in c["position_mm"]) + ")")
        if c.get("label"):
            where = f"{c['label']} {where}"
        overall = f"{c['predicted_overall_mm']:.3f}" if c["predicted_overall_mm"] is not None else "—"
        spread = (f"{c['predicted_overall_p10_mm']:.3f}–{c['predicted_overall_p90_mm']:.3f}"
                  if c["predicted_overall_mm"] is not None else "")
        dy = f"{c['predicted_delta_y_mean_mm']:.2f}" if c["predicted_delta_y_mean_mm"] is not None else "—"
        mark = "* " if best_at is not None and c["position_mm"] == best_at else "  "
        click.echo(f"{mark}{where:<24}{'yes' if c['usable'] else 'no':>7}{c['visible_stops']:>6}"
                   f"{dy:>9}{overall:>9}{spread:>15}  {'; '.join(c['reasons'])}")
    click.echo("* the best candidate; rows best first (usable by predicted overall error, then the unusable)")
    click.echo("lengths mm; ΔY is the mean over stops; overall is the mean ‖e‖ after the best-fit rigid transform")
    if out.get("comparison"):
        click.echo(out["comparison"])
    if out.get("message"):
        click.echo(out["message"])
    own = out.get("own_locations")
    if own and own.get("spearman") is not None:
        click.echo(f"the session's own locations: Spearman rank correlation of predicted vs measured error "
                   f"{own['spearman']:.2f} over {own['n']}")


@click.command("plan")
@click.argument("cell_file", required=False, type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--session", "session_id", type=int, default=None,
              help="Plan from a stored session instead of a cell file (its camera, board, stops and noise).")
@click.option("--seed", type=int, default=4, show_default=True,
              help="Seed of the cell's stops, as `vantage simulate --seed` (cell files only).")
@click.option("--averaging-n", type=click.IntRange(1, 1024), default=1, show_default=True,
              help="Frames averaged per stop to assume (--session only; a cell file has its own field).")
@click.option("--json", "as_json", is_flag=True, help="Print the plan as JSON (the contract in the README).")
@click.option("--rrd", "rrd_path", type=click.Path(dir_okay=False, writable=True, path_type=Path), default=None,
              help="Also write the candidates, coloured by predicted error, as a Rerun recording.")
def plan_cmd(cell_file: Path | None, session_id: int | None, seed: int, averaging_n: int, as_json: bool,
             rrd_path: Path | None) -> None:
    """Predict ΔY and the detection error at every candidate camera position of CELL_FILE (or a session).

    CELL_FILE is a scenario file (`vantage simulate --scenario`) plus "candidates" (a rail or a grid of
    optical-centre positions, mm), "corner_noise_px", "averaging_n", "intrinsics" ("shared", the import's
    default, "per_location" or "known"; a session plan takes the session's own) and "visibility";
    see the README, "Plan".
    """
    if (cell_file is None) == (session_id is None):
        raise click.UsageError("give either CELL_FILE or --session ID")
    try:
        from vantage.services.plan import budget_of
        from vantage.settings import get_settings

        budget = budget_of(get_settings())
        if cell_file is not None:
            from vantage.core.plan_cell import load_cell, plan_cell

            out = plan_cell(load_cell(cell_file), seed, budget)
        else:
            assert session_id is not None  # one of the two, checked above
            from vantage.services.plan import plan_session
            from vantage.store.db import make_engine, make_session_factory

            engine = make_engine(get_settings().resolved_database_url)
            try:
                with make_session_factory(engine)() as db:
                    out = plan_session(db, session_id, averaging_n=averaging_n, budget=budget)
            finally:
                engine.dispose()
        if rrd_path is not None:
            from vantage_viewer.plan import save_plan

            save_plan(out, rrd_path)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from exc
    if as_json:
        click.echo(json.dumps(out, indent=2, ensure_ascii=False))
    else:
        _table(out)
        if rrd_path is not None:
            click.echo(f"wrote {rrd_path}")
