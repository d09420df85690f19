"""`vantage convert`: turn a camera-model file of one tool into another's (docs/formats.md)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from vantage.cli.choices import FormatChoice
from vantage.core.formats import (
    LENGTH_UNITS,
    detect_format,
    differences,
    fields_not_carried,
    file_fields,
    read_file_board,
    read_model,
    variant_for,
    write_model,
)
from vantage.errors import InvalidInputError


@click.command("convert")
@click.argument("src", metavar="IN", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("dst", metavar="OUT", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--to", "to_fmt", type=FormatChoice(), required=True, help="Format of OUT.")
@click.option("--from", "from_fmt", type=FormatChoice(), default=None,
              help="Format of IN (default: detected from the content).")
@click.option("--length-unit", type=click.Choice(LENGTH_UNITS), default=None,
              help="Unit of IN's translations (default: MATLAB's WorldUnits, else mm). "
                   "OpenCV's own sample files use metres: pass m.")
@click.option("--out-length-unit", type=click.Choice(LENGTH_UNITS), default="mm", show_default=True,
              help="Unit OUT's translations are written in (OpenCV, MATLAB).")
@click.option("--camera", default=None, help="Camera of a several-camera Kalibr file (cam0, cam1, ...).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def convert(src: Path, dst: Path, to_fmt: str, from_fmt: str | None, length_unit: str | None,
            out_length_unit: str, camera: str | None, as_json: bool) -> None:
    """Convert the camera model in IN to OUT in format --to; say what OUT cannot carry.

    OpenCV writes YAML, XML or JSON by OUT's suffix (.yml/.xml/.json), MATLAB JSON or CSV (.csv).
    """
    try:
        model = read_model(src, from_fmt, length_unit=length_unit, camera=camera)
        data = src.read_bytes()
        extra = file_fields(data, from_fmt or detect_format(data, src.name), length_unit=length_unit, camera=camera)
    except InvalidInputError as exc:
        raise click.ClickException(str(exc) if str(exc).startswith((str(src), src.name)) else f"{src}: {exc}") from None
    # what OUT can hold of IN's own fields is carried: the board into OpenCV, the image topic into Kalibr
    board = extra.get("board")
    rostopic = extra.get("kalibr", {}).get("rostopic") if to_fmt == "kalibr" else None
    options = {"rostopic": rostopic} if isinstance(rostopic, str) else {}
    try:
        text = write_model(model, to_fmt, length_unit=out_length_unit, kind=variant_for(to_fmt, dst),
                           board=board, **options)
        lost = differences(model, read_model(text.encode(), to_fmt, filename=dst.name))
        board_back = read_file_board(text.encode(), to_fmt, length_unit=out_length_unit) if board is not None else None
        written_topic = file_fields(text, to_fmt).get("kalibr", {}).get("rostopic") if to_fmt == "kalibr" else None
    except InvalidInputError as exc:
        raise click.ClickException(f"{dst}: {exc}") from None
    carried_board = board_back is not None and board is not None and (board_back.cols, board_back.rows) == (
        board.cols, board.rows) and abs(board_back.square_mm - board.square_mm) <= 1e-9 * board.square_mm
    lost += fields_not_carried(extra, to_fmt, board_written=carried_board, rostopic_written=written_topic)
    try:
        dst.write_text(text)
    except OSError as exc:
        raise click.ClickException(f"{dst}: cannot be written ({exc.strerror})") from None
    summary = {
        "in": str(src), "out": str(dst), "to": to_fmt,
        "fx": model.fx, "fy": model.fy, "cx": model.cx, "cy": model.cy, "skew": model.skew,
        "distortion_model": model.dist_model, "dist": model.dist.tolist(),
        "image_size": list(model.image_size), "views": len(model.views),
        "in_length_unit": length_unit, "out_length_unit": out_length_unit, "not_carried": lost,
    }
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    click.echo(f"{src} -> {dst} ({to_fmt})")
    rows = [
        ("fx, fy (px)", f"{model.fx:.4f}, {model.fy:.4f}"),
        ("cx, cy (px, origin (0,0))", f"{model.cx:.4f}, {model.cy:.4f}"),
        ("distortion", f"{model.dist_model}: " + " ".join(f"{c:.6g}" for c in model.dist)),
        ("image (w x h px)", f"{model.image_size[0]} x {model.image_size[1]}"),
        ("views", f"{len(model.views)} (IN translations read as {length_unit or 'file unit / mm'}, "
                  f"written in {out_length_unit})"),
        ("not carried by OUT", "; ".join(lost) if lost else "nothing"),
    ]
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        click.echo(f"  {name:<{width}}  {value}")

