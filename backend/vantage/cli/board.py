"""`vantage board SOURCE`: the calibration target a session.json or a Kalibr target.yaml declares, as a
printable SVG at its true size (mm) or as the `board` block of session.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from vantage.errors import VantageError

if TYPE_CHECKING:
    from vantage.core.board import Board


def _target(source: Path) -> Board:
    from vantage.core import targets
    from vantage.core.targets.kalibr import read_target
    from vantage.services.manifest import parse_manifest

    text = source.read_text(encoding="utf-8-sig")
    if text.lstrip().startswith("{"):
        return targets.target_from_fields(parse_manifest(text, source.name).board.model_dump())
    return read_target(text, source.name)


@click.command("board")
@click.argument("source", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the SVG here (default: standard output).")
@click.option("--json", "as_json", is_flag=True, show_default="off",
              help="Print the target as session.json's `board` block instead (lengths mm).")
def board_cmd(source: Path, output: Path | None, as_json: bool) -> None:
    """The target SOURCE declares (a session.json, or a Kalibr target.yaml: aprilgrid, checkerboard or
    circlegrid, in metres): an SVG to print at 100 % with its size in mm written on it, or with --json the
    `board` block for session.json."""
    from vantage.core import targets
    from vantage.core.targets.svg import target_svg

    try:
        target = _target(source)
    except (VantageError, UnicodeDecodeError) as exc:
        raise click.ClickException(str(exc)) from exc
    if as_json:
        block = {"cols": target.cols, "rows": target.rows, "square_mm": target.square_mm,
                 **{k: v for k, v in targets.target_fields(target).items() if k != "type" or v != "chessboard"}}
        click.echo(json.dumps(block, indent=2))
        return
    svg = target_svg(target, title=f"from {source.name}")
    if output is None:
        sys.stdout.write(svg)
        return
    output.write_text(svg, encoding="utf-8")
    click.echo(f"{output}: {targets.describe(target)}")
