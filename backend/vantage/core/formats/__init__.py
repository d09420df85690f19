"""Camera-model files of neighbouring tools, read into and written from `CameraModel`.

Formats (conventions in docs/formats.md and each module's docstring):
``opencv`` (cv2.FileStorage YAML/XML/JSON, calibration.cpp layout), ``matlab`` (cameraParameters
as JSON or CSV), ``ros`` (camera_info YAML), ``kalibr`` (camchain YAML), ``mrcal`` (.cameramodel).

Lengths: Vantage models hold mm. A file's translations are in the file's unit: MATLAB states it
(`WorldUnits`); OpenCV and mrcal do not, so the caller says (`length_unit`, default "mm").
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.formats import _yaml, kalibr, matlab, mrcal, opencv, ros
from vantage.core.formats._common import DEFAULT_LENGTH_UNIT, MM_PER_UNIT
from vantage.errors import InvalidInputError

Format = Literal["opencv", "matlab", "ros", "kalibr", "mrcal"]
FORMATS: tuple[Format, ...] = ("opencv", "matlab", "ros", "kalibr", "mrcal")
LENGTH_UNITS: tuple[str, ...] = tuple(MM_PER_UNIT)

__all__ = ["FORMATS", "LENGTH_UNITS", "Format", "detect_format", "differences", "read_file_board", "read_model",
           "write_model"]


def _text(data: str | bytes, where: str) -> str:
    if isinstance(data, str):
        return data
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InvalidInputError(f"{where}: not UTF-8 text; camera-model files are text") from None


def detect_format(text_or_bytes: str | bytes, filename: str | None = None) -> Format:
    """The format of a camera-model file from its content (`filename` only for `.cameramodel`).

    Raises `InvalidInputError` naming the file when the content matches none of FORMATS.
    """
    name = filename or "the file"
    text = _text(text_or_bytes, name)
    head = text.lstrip()
    body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#")).strip()
    mrcal_key = "'lensmodel'" in body or "'lens_model'" in body  # lens_model: mrcal before 2.0
    if (filename or "").lower().endswith(".cameramodel") or (body.startswith("{") and mrcal_key):
        return "mrcal"
    if "!!opencv-matrix" in text or "<opencv_storage>" in text:
        return "opencv"
    if head.startswith("{"):
        try:
            data = json.loads(head)
        except json.JSONDecodeError:
            data = None
        if isinstance(data, dict):
            if "camera_matrix" in data or "distortion_coefficients" in data:
                return "opencv"  # FileStorage JSON: matrices are {"type_id": "opencv-matrix", ...}
            if {"RadialDistortion", "IntrinsicMatrix", "K"} & data.keys():
                return "matlab"
    first = head.split("\n", 1)[0].split(",", 1)[0].strip()
    if "," in head.split("\n", 1)[0] and first in {"field", "K", "IntrinsicMatrix", "RadialDistortion", "ImageSize"}:
        return "matlab"
    try:
        data = _yaml.loads(text, name)
    except InvalidInputError:
        data = None
    if isinstance(data, dict):
        if "camera_matrix" in data and ("distortion_model" in data or "distortion_coefficients" in data):
            return "ros"  # ROS files without distortion_model are plumb_bob (camera_calibration_parsers)
        if any(isinstance(data[c], dict) and "intrinsics" in data[c] for c in kalibr.cameras(data)):
            return "kalibr"
    if head.startswith("%YAML"):
        return "opencv"
    raise InvalidInputError(
        f"{name}: could not tell its camera-model format from the content; expected one of "
        f"{', '.join(FORMATS)} (name it explicitly, e.g. --from opencv)"
    )


def read_model(
    path_or_bytes: str | Path | bytes,
    fmt: Format | None = None,
    *,
    length_unit: str | None = None,
    camera: str | None = None,
    filename: str | None = None,
) -> CameraModel:
    """Read a camera model from a file path (str or Path) or from the file's bytes.

    `fmt` defaults to `detect_format`. `length_unit` ("mm", "cm", "m") is the unit of the file's
    translations (OpenCV; MATLAB only when it has no `WorldUnits`; default mm); the model returned
    holds mm. `camera` picks `camN` in a several-camera Kalibr file. Errors name the field.
    """
    if isinstance(path_or_bytes, (str, Path)):
        path = Path(path_or_bytes)
        try:
            data: bytes = path.read_bytes()
        except OSError as exc:
            raise InvalidInputError(f"{path}: cannot be read ({exc.strerror})") from None
        filename = filename or path.name
    else:
        data = path_or_bytes
    text = _text(data, filename or "camera-model file")
    fmt = fmt or detect_format(text, filename)
    if length_unit is not None and length_unit not in MM_PER_UNIT:
        raise InvalidInputError(f"length unit {length_unit!r} is not one of {list(MM_PER_UNIT)}")
    try:
        if fmt == "opencv":
            return opencv.read(text, length_unit)
        if fmt == "matlab":
            reader = matlab.read_json if text.lstrip().startswith("{") else matlab.read_csv
            return reader(text, length_unit)
        if fmt == "ros":
            return ros.read(text)
        if fmt == "kalibr":
            return kalibr.read(text, camera)
        if fmt == "mrcal":
            return mrcal.read(text)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{filename}: {exc}" if filename else str(exc)) from None
    raise InvalidInputError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")


def read_file_board(data: bytes, fmt: Format, *, length_unit: str | None = None) -> Board | None:
    """The calibration board a camera-model file states (OpenCV's `board_width`, `board_height`,
    `square_size` in `length_unit`, default mm), or None for a file or format without one."""
    if fmt != "opencv":
        return None
    return opencv.read_board(_text(data, "OpenCV file"), length_unit)


def _kind(fmt: Format, path: Path | None, kind: str | None) -> str | None:
    if kind is not None or path is None:
        return kind
    suffix = path.suffix.lower()
    if fmt == "opencv":
        return {".xml": "xml", ".json": "json", ".yml": "yaml", ".yaml": "yaml"}.get(suffix, "yaml")
    if fmt == "matlab":
        return "csv" if suffix == ".csv" else "json"
    return None


def write_model(
    model: CameraModel,
    fmt: Format,
    path: str | Path | None = None,
    *,
    length_unit: str = DEFAULT_LENGTH_UNIT,
    kind: str | None = None,
    board: Board | None = None,
    camera_name: str | None = None,
    **options: Any,
) -> str:
    """`model` as the text of format `fmt`; also written to `path` when one is given.

    `length_unit` is the unit translations are written in (OpenCV, MATLAB). `kind` picks the
    variant — OpenCV "yaml"/"xml"/"json", MATLAB "json"/"csv" — and defaults from the path's suffix
    (else YAML / JSON). `board` adds calibration.cpp's board fields to OpenCV files; `camera_name`
    names the ROS camera (default: the model's own name, else "camera"; Kalibr: `cam0`). Raises
    `InvalidInputError` when the model has something
    the format cannot carry (a coefficient, skew), naming it, rather than dropping it.
    """
    out_path = Path(path) if path is not None else None
    variant = _kind(fmt, out_path, kind)
    if fmt == "opencv":
        text = opencv.write(model, variant or "yaml", length_unit, board, **options)  # type: ignore[arg-type]
    elif fmt == "matlab":
        if variant not in (None, "json", "csv"):
            raise InvalidInputError(f"MATLAB file kind {variant!r} is not 'json' or 'csv'")
        writer = matlab.write_csv if variant == "csv" else matlab.write_json
        text = writer(model, length_unit, **options)
    elif fmt == "ros":
        text = ros.write(model, camera_name)
    elif fmt == "kalibr":
        text = kalibr.write(model)
    elif fmt == "mrcal":
        text = mrcal.write(model)
    else:
        raise InvalidInputError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
    if out_path is not None:
        out_path.write_text(text)
    return text


def differences(before: CameraModel, after: CameraModel, rtol: float = 1e-12) -> list[str]:
    """What `after` (a model read back from a written file) no longer has of `before`.

    Numbers compare to relative tolerance `rtol` (and 1e-12 absolute); each entry is one readable
    line, e.g. "13 per-view extrinsics" or "distortion model k1k2 (read back as k1k2p1p2k3)".
    """
    lost: list[str] = []

    def close(a: Any, b: Any) -> bool:
        return bool(np.allclose(np.asarray(a, float), np.asarray(b, float), rtol=rtol, atol=1e-12))

    for name in ("fx", "fy", "cx", "cy", "skew"):
        if not close(getattr(before, name), getattr(after, name)):
            lost.append(f"{name} {getattr(before, name)!r} (read back as {getattr(after, name)!r})")
    if before.image_size != after.image_size:
        lost.append(f"image size {before.image_size} (read back as {after.image_size})")
    if before.dist.size != after.dist.size or not close(before.dist, after.dist):
        if not (before.dist.size < after.dist.size and close(before.dist, after.dist[: before.dist.size])
                and not np.any(after.dist[before.dist.size:])):
            lost.append("distortion coefficients")
    if before.dist_model != after.dist_model:
        lost.append(f"distortion model {before.dist_model} (read back as {after.dist_model})")
    if before.rms_px is not None and (after.rms_px is None or not close(before.rms_px, after.rms_px)):
        lost.append("overall RMS reprojection error")
    if not close(before.rectification_or_identity(), after.rectification_or_identity()):
        lost.append("rectification matrix R (read back as "
                    + ("I" if after.rectification is None else str(after.rectification.round(6).tolist())) + ")")
    explicit_p = before.projection is not None or after.projection is not None  # else [K | 0] follows K
    if explicit_p and not close(before.projection_or_own(), after.projection_or_own()):
        lost.append("projection matrix P (read back as "
                    + ("[K | 0]" if after.projection is None else str(after.projection.round(4).tolist())) + ")")
    if before.camera_name is not None and after.camera_name != before.camera_name:
        lost.append(f"camera name {before.camera_name!r}"
                    + (f" (read back as {after.camera_name!r})" if after.camera_name is not None else ""))
    if before.views and not after.views:
        lost.append(f"{len(before.views)} per-view extrinsics")
    elif len(before.views) != len(after.views):
        lost.append(f"views: {len(before.views)} written, {len(after.views)} read back")
    elif before.views:
        pairs = list(zip(before.views, after.views, strict=True))
        if not all(close(a.rvec, b.rvec) and close(a.tvec_mm, b.tvec_mm) for a, b in pairs):
            lost.append("per-view extrinsics values")
        if [v.name for v in before.views] != [v.name for v in after.views]:
            lost.append("view names")
        if any(a.rms_px is not None and (b.rms_px is None or not close(a.rms_px, b.rms_px))
               for a, b in pairs):
            lost.append("per-view RMS")
    return lost
