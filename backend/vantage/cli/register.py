"""`vantage register`: camera → tracker registration of matched stops, with the detection errors."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import click

from vantage.core.registration import Method, Registration, match_stops, register
from vantage.core.tables import read_points
from vantage.errors import VantageError
from vantage.services.analysis_options import DEFAULTS


def registration_json(reg: Registration) -> dict[str, Any]:
    """The JSON document of `vantage register` (angles in degrees, lengths in mm)."""
    a, b, g = (math.degrees(x) for x in reg.angles_rad)
    loo = reg.loo_errors_mm
    return {
        "method": reg.method,
        "n_stops": len(reg.stops),
        "alpha_deg": a, "beta_deg": b, "gamma_deg": g,
        "rotation_convention": "R = Rz(alpha)·Ry(beta)·Rx(gamma); p_tracker = R·c_cam + (x, y, z)",
        "x_mm": float(reg.t_mm[0]), "y_mm": float(reg.t_mm[1]), "z_mm": float(reg.t_mm[2]),
        "tracker_from_cam": reg.tracker_from_cam.tolist(),
        "ex_mm": reg.ex_mm, "ey_mm": reg.ey_mm, "ez_mm": reg.ez_mm,
        "overall_mm": reg.overall_mm, "rms_mm": reg.rms_mm, "max_mm": reg.max_mm,
        "loo_overall_mm": reg.loo_overall_mm,
        "loo_degenerate_stops": list(reg.loo_degenerate_stops),
        "degenerate": reg.degenerate, "reason": reg.reason,
        "singular_values_mm": [float(s) for s in reg.singular_values_mm],
        "weak_rotation_sd_deg": reg.weak_rotation_sd_deg,
        "per_stop": [
            {"stop": s, "ex_mm": float(e[0]), "ey_mm": float(e[1]), "ez_mm": float(e[2]),
             "norm_mm": float(math.sqrt(float(e @ e))), "loo_mm": None if loo is None else float(loo[i])}
            for i, (s, e) in enumerate(zip(reg.stops, reg.errors_mm, strict=True))
        ],
    }


def _table(reg: Registration) -> str:
    a, b, g = (math.degrees(x) for x in reg.angles_rad)
    t = reg.t_mm
    loo = "n/a (needs 4 stops)" if reg.loo_overall_mm is None else f"{reg.loo_overall_mm:.4g} mm"
    lines = []
    if reg.degenerate:
        lines.append(f"WARNING: {reg.reason}")
    lines += [
        f"tracker_from_cam ({reg.method}, {len(reg.stops)} stops): α {a:.4f}°  β {b:.4f}°  γ {g:.4f}°  "
        f"x {t[0]:.3f}  y {t[1]:.3f}  z {t[2]:.3f} mm",
        f"Ex {reg.ex_mm:.4g}  Ey {reg.ey_mm:.4g}  Ez {reg.ez_mm:.4g}  overall {reg.overall_mm:.4g}  "
        f"RMS {reg.rms_mm:.4g}  max {reg.max_mm:.4g} mm   leave-one-out {loo}",
        f"{'stop':<10}{'ex_mm':>10}{'ey_mm':>10}{'ez_mm':>10}{'|e|_mm':>10}{'loo_mm':>10}",
    ]
    for i, (s, e) in enumerate(zip(reg.stops, reg.errors_mm, strict=True)):
        loo_i = "" if reg.loo_errors_mm is None else f"{reg.loo_errors_mm[i]:>10.4g}"
        lines.append(f"{s:<10}{e[0]:>10.4g}{e[1]:>10.4g}{e[2]:>10.4g}{math.sqrt(float(e @ e)):>10.4g}{loo_i}")
    return "\n".join(lines)


@click.command("register")
@click.argument("camera_csv", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("tracker_csv", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--method", type=click.Choice(["svd", "simplex"]), default=DEFAULTS.registration, show_default=True,
              help="Closed form (SVD) or the paper's Nelder–Mead simplex; both reach the same optimum.")
@click.option("--allow-degenerate", is_flag=True,
              help="For (nearly) collinear stops, return a flagged fit whose rotation about the line is arbitrary.")
@click.option("--no-unit-check", is_flag=True, help="Do not reject values that look like metres.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def register_cmd(camera_csv: Path, tracker_csv: Path, method: Method, allow_degenerate: bool, no_unit_check: bool,
                 as_json: bool) -> None:
    """Fit tracker_from_cam from board centres (CAMERA_CSV, camera frame) to tracker readings (TRACKER_CSV).

    Both CSVs have columns stop,x_mm,y_mm,z_mm and are matched by stop id (compared as text).
    """
    try:
        cam = read_points(camera_csv, check_metres=not no_unit_check)
        trk = read_points(tracker_csv, check_metres=not no_unit_check)
        try:
            stops, c, p = match_stops(cam.stops, cam.points_mm, trk.stops, trk.points_mm)
        except VantageError as exc:
            raise type(exc)(f"{cam.source} vs {trk.source}: {exc}") from exc
        reg = register(c, p, stops, method=method, allow_degenerate=allow_degenerate)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(json.dumps(registration_json(reg), indent=2) if as_json else _table(reg))
