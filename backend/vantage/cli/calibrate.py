"""`vantage calibrate`: detect a chessboard in images (or read given correspondences) and calibrate.

Correspondences file (`--correspondences FILE.json`), lengths in mm, pixels OpenCV's (centre of the
top-left pixel is (0, 0)):

    {
      "image_size": [width, height],
      "board": {"cols": 9, "rows": 6, "square_mm": 25.0},      # or, instead of "board":
      "object_points": [[x, y, z], ...],                       # board frame, mm, shared by all views
      "views": [
        {"name": "left01", "image_points": [[u, v], ...]},     # same order as the object points
        {"name": "left02", "image_points": [...], "object_points": [[x, y, z], ...]}   # per-view override
      ]
    }

With "board", the object points are `Board.object_points()` (row-major: index r·cols + c is (c·s, r·s, 0))
and each view's Δy is reported; with bare object points `dy_mm` is null.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import click
import numpy as np

from vantage.core.board import Board, delta_y, labelled_corners_cam
from vantage.core.calibration import (
    CalibrationOptions,
    CalibrationResult,
    ViewCorrespondence,
    calibrate,
    calibrate_detections,
)
from vantage.core.camera_model import DIST_LENGTH
from vantage.core.detection import DETECTORS, Detection, detect_file
from vantage.core.quality import assess
from vantage.errors import VantageError


def _parse_board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(x) for x in text.lower().split("x"))
    except ValueError as exc:
        raise click.BadParameter(f"expected COLSxROWS inner corners such as 9x6, got {text!r}") from exc
    return cols, rows


def _view_name(path: Path) -> str:
    return path.stem


def load_correspondences(path: Path) -> tuple[list[ViewCorrespondence], tuple[int, int], Board | None]:
    """Views, image size (w, h) px and the board (or None) from a correspondences JSON file (module doc)."""
    name = path.name
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise click.ClickException(f"{name}: not a readable JSON correspondences file ({exc})") from exc
    if not isinstance(doc, dict):
        raise click.ClickException(f"{name}: expected a JSON object with image_size, board/object_points, views")
    try:
        w, h = (int(v) for v in doc["image_size"])
        board = None
        if "board" in doc:
            b = doc["board"]
            board = Board(int(b["cols"]), int(b["rows"]), float(b["square_mm"]))
            shared = board.object_points()
        elif "object_points" in doc:
            shared = np.asarray(doc["object_points"], dtype=np.float64)
        else:
            raise click.ClickException(f"{name}: needs \"board\" {{cols, rows, square_mm}} or \"object_points\"")
        views = []
        for i, v in enumerate(doc["views"]):
            vname = str(v.get("name", f"{i + 1:02d}"))
            img = np.asarray(v["image_points"], dtype=np.float64)
            obj = np.asarray(v["object_points"], dtype=np.float64) if "object_points" in v else shared
            if img.ndim != 2 or img.shape[1:] != (2,):
                raise click.ClickException(f"{name}: view {vname!r} image_points must be [[u, v], ...], "
                                           f"got shape {img.shape}")
            if len(img) != len(obj):
                expected = f"board {board.cols}x{board.rows} needs" if board else "object_points have"
                raise click.ClickException(f"{name}: view {vname!r} has {len(img)} image points, "
                                           f"{expected} {len(obj)}")
            if not np.all(np.isfinite(img)):
                raise click.ClickException(f"{name}: view {vname!r} image_points contain NaN or inf")
            views.append(ViewCorrespondence(vname, img, obj))
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, click.ClickException):
            raise
        raise click.ClickException(f"{name}: malformed correspondences ({type(exc).__name__}: {exc}); "
                                   "expected image_size, board or object_points, views[].image_points") from exc
    return views, (w, h), board


def result_to_dict(result: CalibrationResult, not_found: list[Detection] | None = None) -> dict[str, Any]:
    """The JSON document `vantage calibrate --json` prints (px, mm, radians)."""
    verdict = assess(result)
    dys: list[float | None] = [None] * len(result.views)
    if result.board is not None and result.views:
        rv = np.array([v.rvec for v in result.views])
        tv = np.array([v.tvec_mm for v in result.views])
        dys = [float(d) for d in delta_y(labelled_corners_cam(result.board, rv, tv))]
    return {
        "fx": result.fx, "fy": result.fy, "cx": result.cx, "cy": result.cy, "skew": result.skew,
        "dist": result.dist.tolist(), "dist_model": result.dist_model, "rms_px": result.rms_px,
        "image_size": list(result.image_size),
        "board": None if result.board is None else
        {"cols": result.board.cols, "rows": result.board.rows, "square_mm": result.board.square_mm},
        "views": [{"name": v.name, "rms_px": v.rms_px, "rvec": v.rvec.tolist(), "tvec": v.tvec_mm.tolist(),
                   "std_rvec": v.std_rvec.tolist(), "std_tvec": v.std_tvec_mm.tolist(),
                   "tilt_deg": math.degrees(v.tilt_rad), "dy_mm": dy} for v, dy in zip(result.views, dys, strict=True)],
        "std": result.std,
        "excluded": result.excluded,
        "verdict": verdict.as_dict(),
        "not_found": [{"name": d.name, "reason": d.reason, "message": d.message} for d in (not_found or [])],
        "solve_seconds": result.seconds,
    }


def _print_table(doc: dict[str, Any]) -> None:
    std = doc["std"]

    def pm(key: str) -> str:
        return "fixed" if std.get(key) is None else f"± {3 * std[key]:.2f} (3σ)"

    w, h = doc["image_size"]
    click.echo(f"image {w}×{h} px, model {doc['dist_model']}, RMS {doc['rms_px']:.3f} px, {len(doc['views'])} views")
    for key in ("fx", "fy", "cx", "cy"):
        click.echo(f"  {key:<3} {doc[key]:10.3f} px  {pm(key)}")
    click.echo("  dist " + " ".join(f"{d:+.5f}" for d in doc["dist"]))
    click.echo(f"{'view':<16} {'rms px':>8} {'tilt °':>7} {'dy mm':>9}")
    for v in sorted(doc["views"], key=lambda v: -v["rms_px"]):
        dy = "" if v["dy_mm"] is None else f"{v['dy_mm']:9.2f}"
        click.echo(f"{v['name']:<16} {v['rms_px']:8.3f} {v['tilt_deg']:7.1f} {dy:>9}")
    verdict = doc["verdict"]
    click.echo(f"verdict: {'OK' if verdict['ok'] else 'NOT OK'}")
    for name, c in verdict["checks"].items():
        click.echo(f"  [{c['status']:>6}] {name}: {c['message']}" + (f": {c['action']}" if c.get("action") else ""))
    for msg in verdict["warnings"]:
        click.echo(f"  warning: {msg}")
    for d in doc["not_found"]:
        click.echo(f"  not found: {d['message']}")


@click.command("calibrate")
@click.argument("images", nargs=-1, type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--board", "board_spec", help="Inner corners COLSxROWS, e.g. 9x6.")
@click.option("--square-mm", type=float, help="Square size, mm.")
@click.option("--model", "dist_model", type=click.Choice(sorted(DIST_LENGTH)), default="k1k2p1p2k3",
              show_default=True, help="Distortion model.")
@click.option("--detector", type=click.Choice(DETECTORS), default="classic", show_default=True,
              help="classic (fast, SB as fallback) or sb.")
@click.option("--fix-aspect-ratio", is_flag=True, help="Keep fx = fy.")
@click.option("--fix-principal-point", is_flag=True, help="Keep (cx, cy) at the image centre.")
@click.option("--zero-tangential", is_flag=True, help="Force p1 = p2 = 0.")
@click.option("--exclude", multiple=True, metavar="NAME", help="Leave a view out (file name or stem); repeatable.")
@click.option("--correspondences", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Calibrate from a JSON file of corner correspondences instead of images.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def calibrate_cmd(images: tuple[Path, ...], board_spec: str | None, square_mm: float | None, dist_model: str,
                  detector: str, fix_aspect_ratio: bool, fix_principal_point: bool, zero_tangential: bool,
                  exclude: tuple[str, ...], correspondences: Path | None, as_json: bool) -> None:
    """Calibrate a camera (Zhang, OpenCV) from chessboard IMAGES, or from --correspondences FILE.json."""
    options = CalibrationOptions(dist_model=dist_model, fix_aspect_ratio=fix_aspect_ratio,  # type: ignore[arg-type]
                                 fix_principal_point=fix_principal_point, zero_tangential=zero_tangential)
    excl = [Path(e).stem for e in exclude]
    not_found: list[Detection] = []
    try:
        if correspondences is not None:
            if images:
                raise click.UsageError("give either IMAGES or --correspondences, not both")
            views, size, board = load_correspondences(correspondences)
            result = calibrate(views, size, options, exclude=excl, board=board)
        else:
            if not images:
                raise click.UsageError("give IMAGE files (or --correspondences FILE.json)")
            if board_spec is None or square_mm is None:
                raise click.UsageError("--board COLSxROWS and --square-mm are needed with images")
            cols, rows = _parse_board(board_spec)
            board = Board(cols, rows, square_mm)
            detections = [detect_file(p, board, detector=detector) for p in images]  # type: ignore[arg-type]
            unreadable = [d for d in detections if d.reason == "unreadable"]
            if unreadable:
                raise click.ClickException(unreadable[0].message)
            detections = [replace(d, name=_view_name(p)) for d, p in zip(detections, images, strict=True)]
            not_found = [d for d in detections if not d.found]
            n_found = len(detections) - len(not_found)
            if n_found == 0:
                raise click.ClickException(
                    f"board {cols}x{rows} (inner corners) found in none of the {len(images)} images "
                    f"(first: {not_found[0].message}); check --board")
            result = calibrate_detections(detections, board, options, exclude=excl)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from exc
    doc = result_to_dict(result, not_found)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        _print_table(doc)
