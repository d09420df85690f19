"""`vantage calibrate`: detect a chessboard in images (or read given correspondences) and calibrate.

Correspondences file (`--correspondences FILE.json`), lengths in mm, pixels OpenCV's (centre of the
top-left pixel is (0, 0)):

    {
      "image_size": [width, height],
      "board": {"cols": 9, "rows": 6, "square_mm": 25.0},      # or, instead of "board":
      "object_points": [[x, y, z], ...],                       # board frame, mm, shared by all views
      "corner_order": "canonical",                             # or "as_given" (see below)
      "views": [
        {"name": "left01", "image_points": [[u, v], ...],      # same order as the object points
         "image": "left01.jpg"},                               # optional, relative to FILE.json
        {"name": "left02", "image_points": [...], "object_points": [[x, y, z], ...]}   # per-view override
      ]
    }

With "board", the object points are `Board.object_points()` (row-major: index r·cols + c is (c·s, r·s, 0))
and each view's Δy is reported; with bare object points `delta_y_mm` is null. Δy depends on which printed
corner is point 0, so with "board" the points are put in Vantage's canonical order (README "Canonical
corner order") whatever order another detector gave them in: on boards with cols + rows odd (9x6) that
order is fixed by the square colours and needs each view's "image"; without it such a file is refused
unless "corner_order" is "as_given" (the points are already in that order, as Vantage's own detector
returns them: point 0 is the corner whose diagonally outside square is dark). Other boards (square, or
cols + rows even) are ordered from the points alone.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import click
import numpy as np

from vantage.core import crossval, resampling
from vantage.core.board import Board, delta_y, labelled_corners_cam
from vantage.core.calibration import (
    CalibrationOptions,
    CalibrationResult,
    ViewCorrespondence,
    calibrate,
    calibrate_detections,
    correspondences_from_detections,
)
from vantage.core.camera_model import DIST_LENGTH, DistortionModel
from vantage.core.detection import DETECTORS, Detection, Detector, canonical_order, detect_file, read_image
from vantage.core.detection_notes import board_size_hint, low_margin_views, low_margin_warning
from vantage.core.quality import assess
from vantage.errors import InvalidInputError, VantageError
from vantage.services.analysis_options import BY_DATA_MODEL, DEFAULTS, distortion_options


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
        order = doc.get("corner_order", "canonical")
        if order not in ("canonical", "as_given"):
            raise click.ClickException(f"{name}: corner_order must be \"canonical\" or \"as_given\", got {order!r}")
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
            if board is not None and order == "canonical" and "object_points" not in v:
                img = _canonical(path, name, vname, v.get("image"), img, board, (w, h))
            views.append(ViewCorrespondence(vname, img, obj))
    except (KeyError, TypeError, ValueError, InvalidInputError) as exc:
        if isinstance(exc, click.ClickException):
            raise
        if isinstance(exc, InvalidInputError):
            raise click.ClickException(f"{name}: {exc}") from exc
        raise click.ClickException(f"{name}: malformed correspondences ({type(exc).__name__}: {exc}); "
                                   "expected image_size, board or object_points, views[].image_points") from exc
    return views, (w, h), board


def _canonical(path: Path, name: str, vname: str, image: Any, points: np.ndarray, board: Board,
               size: tuple[int, int]) -> np.ndarray:
    """`points` (n, 2) px of one view in the canonical corner order (module docstring); refuses a board whose
    order needs the square colours when the view names no image."""
    needs_colour = board.cols != board.rows and (board.cols + board.rows) % 2 == 1
    grey = None
    if image is not None:
        file = (path.parent / str(image))
        grey = read_image(file)
        if (grey.shape[1], grey.shape[0]) != size:
            raise click.ClickException(f"{name}: view {vname!r} image {file.name} is {grey.shape[1]}×{grey.shape[0]} "
                                       f"px, image_size says {size[0]}×{size[1]}")
    elif needs_colour:
        raise click.ClickException(
            f"{name}: view {vname!r}: the corner order of a {board.cols}x{board.rows} board (cols + rows odd) is "
            "fixed by the colour of its corner squares, which needs the image; without it Δy may come out with "
            "the wrong sign. Add \"image\": \"FILE\" to each view, or set \"corner_order\": \"as_given\" when "
            "point 0 is the corner whose diagonally outside square is dark (see vantage calibrate --help)")
    ordered, _, _ = canonical_order(points, board, grey)
    return ordered


def match_excluded(excludes: tuple[str, ...], names: list[str], what: str) -> set[str]:
    """The views `--exclude` names (each a file name or stem of `names`); a name matching none is an error."""
    stems = {Path(n).stem: n for n in names}
    unknown = [e for e in excludes if e not in stems and Path(e).stem not in stems]
    if unknown:
        raise click.ClickException(f"--exclude {', '.join(unknown)}: no such {what} "
                                   f"(the {what}s are {', '.join(sorted(stems)[:8])}{' …' if len(stems) > 8 else ''})")
    return {Path(e).stem if Path(e).stem in stems else e for e in excludes}


def result_to_dict(result: CalibrationResult, not_found: list[Detection] | None = None,
                   notes: list[str] | None = None, low_margin: list[Detection] | None = None,
                   resample: int = resampling.DEFAULT_GROUPS) -> dict[str, Any]:
    """The JSON document `vantage calibrate --json` prints (px, mm, radians).

    `notes` are added to the verdict's warnings (board size, labelling margin); `low_margin` lists the
    views whose corner labels are close to the other valid order (`detection.low_margin_views`).
    `std_resampled` is the jackknife σ of fx, fy, cx, cy over at most `resample` view groups
    (`vantage.core.resampling`; None when 0 or fewer than 3 views); the verdict's σ checks use the larger σ.
    """
    reps = resampling.resample_calibration(result, resample) if resample else None
    verdict = assess(result, std_resampled=reps.std if reps else None)
    verdict.warnings.extend(notes or [])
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
                   "tilt_deg": math.degrees(v.tilt_rad), "delta_y_mm": dy}
                  for v, dy in zip(result.views, dys, strict=True)],
        "std": result.std,
        "std_resampled": reps.as_dict() if reps else None,
        "excluded": result.excluded,
        "verdict": verdict.as_dict(),
        "not_found": [{"name": d.name, "reason": d.reason, "message": d.message} for d in (not_found or [])],
        "low_label_margin": [{"name": d.name, "order_rule": d.order_rule, "order_margin": d.order_margin}
                             for d in (low_margin or [])],
        "solve_seconds": result.seconds,
    }


def _print_table(doc: dict[str, Any]) -> None:
    std = doc["std"]

    def pm(key: str) -> str:
        return "fixed" if std.get(key) is None else f"± {3 * std[key]:.2f} (3σ)"

    w, h = doc["image_size"]
    click.echo(f"image {w}×{h} px, model {doc['dist_model']}, RMS {doc['rms_px']:.3f} px, {len(doc['views'])} views")
    rs = doc.get("std_resampled") or {}
    for key in ("fx", "fy", "cx", "cy"):
        jk = f"  jackknife ± {3 * rs[key]:.2f} (3σ)" if rs.get(key) is not None else ""
        click.echo(f"  {key:<3} {doc[key]:10.3f} px  {pm(key)}{jk}")
    if std.get("skew") is not None:
        click.echo(f"  γ   {doc['skew']:10.4f} px  {pm('skew')}")
    click.echo("  dist " + " ".join(f"{d:+.5f}" for d in doc["dist"]))
    click.echo(f"{'view':<16} {'rms px':>8} {'tilt °':>7} {'dy mm':>9}")
    for v in sorted(doc["views"], key=lambda v: -v["rms_px"]):
        dy = "" if v["delta_y_mm"] is None else f"{v['delta_y_mm']:9.2f}"
        click.echo(f"{v['name']:<16} {v['rms_px']:8.3f} {v['tilt_deg']:7.1f} {dy:>9}")
    verdict = doc["verdict"]
    click.echo(f"verdict: {'OK' if verdict['ok'] else 'NOT OK'}")
    for name, c in verdict["checks"].items():
        click.echo(f"  [{c['status']:>6}] {name}: {c['message']}" + (f": {c['action']}" if c.get("action") else ""))
    for msg in verdict["warnings"]:
        click.echo(f"  warning: {msg}")
    for d in doc["not_found"]:
        click.echo(f"  not found: {d['message']}")


def _help_epilog() -> str:
    """The correspondences format of the module docstring, as click help (\\b keeps each paragraph's lines)."""
    text = (__doc__ or "").split("\n\n", 1)[1].strip()
    return "\n\n".join("\b\n" + para for para in text.split("\n\n"))


def _view_inputs(command: Callable[..., None]) -> Callable[..., None]:
    """The inputs `calibrate` and `crossval` share: the images, the board, the distortion model, the detector."""
    for option in reversed([
        click.argument("images", nargs=-1, type=click.Path(exists=True, dir_okay=False, path_type=Path)),
        click.option("--board", "board_spec", help="Inner corners COLSxROWS, e.g. 9x6."),
        click.option("--square-mm", type=float, help="Square size, mm."),
        click.option("--model", "dist_model", type=click.Choice(sorted(DIST_LENGTH)), default=DEFAULTS.dist_model,
                     help=f"Distortion model [default: chosen by the data: {BY_DATA_MODEL}, k3 dropped when its "
                          "σ exceeds its value]."),
        click.option("--detector", type=click.Choice(DETECTORS), default=DEFAULTS.detector, show_default=True,
                     help="classic (fast, SB as fallback) or sb."),
    ]):
        command = option(command)
    return command


@click.command("calibrate", epilog=_help_epilog())
@_view_inputs
@click.option("--fix-aspect-ratio", is_flag=True, help="Keep fx = fy.")
@click.option("--fix-principal-point", is_flag=True, help="Keep (cx, cy) at the image centre.")
@click.option("--zero-tangential", is_flag=True, help="Force p1 = p2 = 0.")
@click.option("--skew", is_flag=True, default=DEFAULTS.skew,
              help="Estimate the skew γ = K[0, 1] (Zhang's 7-parameter intrinsics; OpenCV's solve refined).")
@click.option("--exclude", multiple=True, metavar="NAME", help="Leave a view out (file name or stem); repeatable.")
@click.option("--correspondences", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Calibrate from a JSON file of corner correspondences instead of images.")
@click.option("--resample", type=click.IntRange(min=0), default=resampling.DEFAULT_GROUPS, show_default=True,
              help="Jackknife groups (leave-one-group-out re-solves) for std_resampled; 0 disables.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def calibrate_cmd(images: tuple[Path, ...], board_spec: str | None, square_mm: float | None,
                  dist_model: DistortionModel | None, detector: Detector, fix_aspect_ratio: bool,
                  fix_principal_point: bool, zero_tangential: bool, skew: bool, exclude: tuple[str, ...],
                  correspondences: Path | None, resample: int, as_json: bool) -> None:
    """Calibrate a camera (Zhang, OpenCV) from chessboard IMAGES, or from --correspondences FILE.json."""
    options = CalibrationOptions(**distortion_options(dist_model), fix_aspect_ratio=fix_aspect_ratio,
                                 fix_principal_point=fix_principal_point, zero_tangential=zero_tangential,
                                 skew=skew)
    not_found: list[Detection] = []
    notes: list[str] = []
    low: list[Detection] = []
    try:
        if correspondences is not None:
            if images:
                raise click.UsageError("give either IMAGES or --correspondences, not both")
            views, size, board = load_correspondences(correspondences)
            excl = sorted(match_excluded(exclude, [v.name for v in views], "view"))
            result = calibrate(views, size, options, exclude=excl, board=board)
        else:
            if not images:
                raise click.UsageError("give IMAGE files (or --correspondences FILE.json)")
            if board_spec is None or square_mm is None:
                raise click.UsageError("--board COLSxROWS and --square-mm are needed with images")
            cols, rows = _parse_board(board_spec)
            board = Board(cols, rows, square_mm)
            # Excluded images are never read: an excluded odd one cannot trip the image-size check.
            excl = sorted(match_excluded(exclude, [p.name for p in images], "image"))
            images = tuple(p for p in images if _view_name(p) not in set(excl))
            detections = [detect_file(p, board, detector=detector) for p in images]
            unreadable = [d for d in detections if d.reason == "unreadable"]
            if unreadable:
                raise click.ClickException(unreadable[0].message)
            detections = [replace(d, name=_view_name(p)) for d, p in zip(detections, images, strict=True)]
            not_found = [d for d in detections if not d.found]
            n_found = len(detections) - len(not_found)
            hint = board_size_hint(detections, board)
            if n_found == 0:
                raise click.ClickException(
                    f"board {cols}x{rows} (inner corners) found in none of the {len(images)} images "
                    f"(first: {not_found[0].message}); " + (hint if hint else "check --board"))
            result = calibrate_detections(detections, board, options)
            result.excluded = excl
            low = low_margin_views(detections)
            notes = [n for n in (hint, low_margin_warning(detections)) if n]
    except VantageError as exc:
        raise click.ClickException(str(exc)) from exc
    doc = result_to_dict(result, not_found, notes, low, resample)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        _print_table(doc)


@click.command("crossval")
@_view_inputs
@click.option("--correspondences", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Cross-validate from a JSON file of corner correspondences instead of images.")
@click.option("--grid", "columns", type=click.IntRange(min=4, max=200), default=crossval.GRID_COLUMNS,
              show_default=True, help="Grid points across the image width of the maps.")
def crossval_cmd(images: tuple[Path, ...], board_spec: str | None, square_mm: float | None,
                 dist_model: DistortionModel | None, detector: Detector, correspondences: Path | None,
                 columns: int) -> None:
    """Cross-validate a calibration (two disjoint halves of the views) and print JSON: the halves' projection
    difference at the working distance against their predicted uncertainty, a verdict, and the per-pixel
    projection-uncertainty map of the whole set (px)."""
    options = CalibrationOptions(dist_model=dist_model or BY_DATA_MODEL)  # both halves under one model
    try:
        if correspondences is not None:
            if images:
                raise click.UsageError("give either IMAGES or --correspondences, not both")
            views, size, _ = load_correspondences(correspondences)
        else:
            if not images or board_spec is None or square_mm is None:
                raise click.UsageError("give IMAGE files with --board COLSxROWS and --square-mm "
                                       "(or --correspondences FILE.json)")
            cols, rows = _parse_board(board_spec)
            board = Board(cols, rows, square_mm)
            detections = [replace(detect_file(p, board, detector=detector), name=_view_name(p)) for p in images]
            unreadable = [d for d in detections if d.reason == "unreadable"]
            if unreadable:
                raise click.ClickException(unreadable[0].message)
            found = [d for d in detections if d.found]
            sizes = sorted({d.image_size for d in found})
            if len(sizes) != 1:
                raise click.ClickException(f"board {cols}x{rows} found in {len(found)} of {len(images)} images"
                                           + (f" of {len(sizes)} sizes; one camera gives one size" if sizes else ""))
            views, size = correspondences_from_detections(found, board), sizes[0]
        result = crossval.cross_validate(views, size, options, columns=columns)
    except VantageError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(json.dumps(result.as_dict(), indent=1))
