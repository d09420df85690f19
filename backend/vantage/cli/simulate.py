"""`vantage simulate`: write a synthetic session (images, tracker readings, ground truth) in the import layout."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import click

from vantage.errors import VantageError


def _image_size(_ctx: click.Context, _param: click.Parameter, value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    m = re.fullmatch(r"(\d+)[xX](\d+)", value.strip())
    if not m or int(m.group(1)) < 16 or int(m.group(2)) < 16:
        raise click.BadParameter(f"expected WIDTHxHEIGHT in px, e.g. 640x480, got {value!r}")
    return int(m.group(1)), int(m.group(2))


@click.command("simulate")
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--seed", type=int, default=4, show_default=True, help="Random seed (same seed → same bytes).")
@click.option("--locations", type=click.IntRange(1, 99), default=None, show_default="6",
              help="Camera locations, evenly spaced over the 1330 mm rail.")
@click.option("--stops", type=click.IntRange(1, 999), default=None, show_default="8",
              help="Robot stops (images per location).")
@click.option("--burst", type=click.IntRange(0, 999), default=None, show_default="0, no bursts",
              help="Frames per stop in LOCk/bursts/ (the averaging study).")
@click.option("--path", "path_kind", type=click.Choice(["linear", "pickplace"]), default=None,
              show_default="linear",
              help="Robot path: collinear stops along a line (the paper's set-up; the tracker registration is then "
                   "flagged degenerate, the rotation about that line being unobservable) or a 3D pick-and-place "
                   "arc (not degenerate; what `vantage demo` uses).")
@click.option("--image-size", callback=_image_size, default=None,
              show_default="1280x960",
              help="WIDTHxHEIGHT px; keeps the field of view (the pixel pitch scales).")
@click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              default=None, show_default="the built-in scenario",
              help="Scenario JSON file (fields and units: vantage.core.simulate.scenario); its values replace the "
                   "defaults shown here, and the options given replace its values.")
@click.option("--robot", "robot", is_flag=True, default=None, show_default="off",
              help="Also write robot.csv (flange poses with repeatability noise) and the hand-eye truth.")
@click.option("--mount", type=click.Choice(["eye_to_hand", "eye_in_hand"]), default=None,
              show_default="eye_to_hand", help="With --robot: eye_in_hand puts the camera on the flange (one "
              "location; the board stands still).")
@click.option("--target", type=click.Choice(["chessboard", "charuco"]), default=None, show_default="chessboard",
              help="Board type: a chessboard, or a ChArUco board (9x7 squares of 20 mm, 15 mm DICT_4X4_50 markers, "
                   "unless the scenario sets the board); session.json declares it as board.type.")
@click.option("--zip", "zip_output", is_flag=True, show_default="off", help="Also write OUT_DIR.zip (deterministic).")
@click.option("--workers", type=click.IntRange(1, 64), default=None, show_default="auto: one per core",
              help="Render processes.")
@click.option("--json", "as_json", is_flag=True, show_default="off", help="Print a JSON summary instead of the table.")
def simulate(out_dir: Path, seed: int, locations: int | None, stops: int | None, burst: int | None,
             path_kind: str | None, image_size: tuple[int, int] | None, scenario_file: Path | None,
             robot: bool | None, mount: str | None, target: str | None, zip_output: bool, workers: int | None,
             as_json: bool) -> None:
    """Write a synthetic session to OUT_DIR: session.json, LOCk/<stop>.png, tracker.csv, ground_truth.json
    (and robot.csv with --robot)."""
    from vantage.core.simulate import Scenario, load_scenario, simulate_session, with_overrides

    started = time.perf_counter()
    try:
        base = load_scenario(scenario_file) if scenario_file else Scenario()
        if mount == "eye_in_hand" and locations is None:
            locations = 1  # one camera on the flange
        scenario = with_overrides(base, locations=locations, stops=stops, burst=burst, path=path_kind,
                                  image_size=image_size, robot=robot or None, mount=mount, target=target)
        gt = simulate_session(scenario, out_dir, seed, zip_output=zip_output, workers=workers)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from exc
    seconds = time.perf_counter() - started
    data = gt.data
    summary = {
        "out_dir": str(out_dir), "zip": str(gt.zip_path) if gt.zip_path else None, "seed": seed,
        "seconds": round(seconds, 2),
        "locations": [{"label": loc["label"], "d_mm": loc["d_mm"], "delta_y_mean_mm": loc["delta_y_mean_mm"],
                       "delta_y_sum_mm": loc["delta_y_sum_mm"]} for loc in data["locations"]],
        "balanced_d_mm": data["balanced_position"]["d_mm"],
        "best_n": data["bursts"]["best_n"],
    }
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    n_views = sum(len(loc["views"]) for loc in data["locations"])
    click.echo(f"wrote {out_dir} ({len(data['locations'])} locations × {n_views // len(data['locations'])} stops"
               f"{f', bursts of {scenario.burst.frames}' if scenario.burst.frames else ''}) in {seconds:.1f} s")
    click.echo(f"{'location':<9}{'d (mm)':>9}{'ΔY mean (mm)':>15}{'ΔY sum (mm)':>14}")
    for loc in summary["locations"]:
        click.echo(f"{loc['label']:<9}{loc['d_mm']:>9.1f}{loc['delta_y_mean_mm']:>15.2f}{loc['delta_y_sum_mm']:>14.2f}")
    balanced = summary["balanced_d_mm"]
    click.echo("true balanced position: " + (f"d = {balanced:.1f} mm" if balanced is not None else "not on the rail"))
    click.echo(f"true best averaging level N: {summary['best_n']}")
    if gt.zip_path:
        click.echo(f"zip: {gt.zip_path}")
    if scenario.path.kind == "linear":
        click.echo("note: the stops lie on one line (--path linear, the paper's set-up), so the registration to the "
                   "tracker will be flagged degenerate (the rotation about that line is not observable); "
                   "--path pickplace gives a 3D path whose registration is not")
