"""Camera-model files of neighbouring tools, read into and written from `CameraModel`.

Formats (conventions in docs/formats.md and each module's docstring):
``opencv`` (cv2.FileStorage YAML/XML/JSON, calibration.cpp layout), ``matlab`` (cameraParameters
as JSON or CSV), ``ros`` (camera_info YAML), ``kalibr`` (camchain YAML), ``mrcal`` (.cameramodel).

Lengths: Vantage models hold mm. A file's translations are in the file's unit: MATLAB states it
(`WorldUnits`); OpenCV and mrcal do not, so the caller says (`length_unit`, default "mm").
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.formats import _yaml, kalibr, matlab, mrcal, opencv, ros
from vantage.core.formats._common import DEFAULT_LENGTH_UNIT, MM_PER_UNIT
from vantage.core.formats.registry import (
    CALIBRATION_SUFFIXES,
    FALLBACK,
    FORMATS,
    NO,
    SURE,
    FileFormat,
    Probe,
    all_formats,
    get_format,
    register,
)
from vantage.errors import InvalidInputError

#: A registered format's name (`registry.format_names()`); checked against the registry, not by the type.
Format = str
LENGTH_UNITS: tuple[str, ...] = tuple(MM_PER_UNIT)

__all__ = ["CALIBRATION_SUFFIXES", "FORMATS", "LENGTH_UNITS", "FileFormat", "Format", "detect_format",
           "differences", "fields_not_carried", "file_fields", "get_format", "read_file_board", "read_model",
           "unsupported_kind", "variant_for", "write_model"]


# --- the built-in formats (conventions in docs/formats.md and each module's docstring) ----------------------

_MATLAB_KEYS = {"RadialDistortion", "IntrinsicMatrix", "K"}
_MATLAB_CSV_FIRST = {"field", "K", "IntrinsicMatrix", "RadialDistortion", "ImageSize"}


def _sniff_mrcal(p: Probe) -> int:
    mrcal_key = "'lensmodel'" in p.body or "'lens_model'" in p.body  # lens_model: mrcal before 2.0
    return SURE if p.body.startswith("{") and mrcal_key else NO


def _sniff_opencv(p: Probe) -> int:
    if "!!opencv-matrix" in p.text or "<opencv_storage>" in p.text:
        return SURE
    if p.json is not None and ("camera_matrix" in p.json or "distortion_coefficients" in p.json):
        return SURE  # FileStorage JSON: matrices are {"type_id": "opencv-matrix", ...}
    return FALLBACK if p.head.startswith("%YAML") else NO


def _sniff_matlab(p: Probe) -> int:
    if p.json is not None and _MATLAB_KEYS & p.json.keys():
        return SURE
    first = p.first_line.split(",", 1)[0].strip()
    return SURE if "," in p.first_line and first in _MATLAB_CSV_FIRST else NO


def _sniff_ros(p: Probe) -> int:
    data = p.yaml
    if data is not None and "camera_matrix" in data and ("distortion_model" in data
                                                          or "distortion_coefficients" in data):
        return SURE  # ROS files without distortion_model are plumb_bob (camera_calibration_parsers)
    return NO


def _sniff_kalibr(p: Probe) -> int:
    data = p.yaml
    if data is not None and any(isinstance(data[c], dict) and "intrinsics" in data[c] for c in kalibr.cameras(data)):
        return SURE
    return NO


def _read_matlab(text: str, *, length_unit: str | None, camera: str | None) -> CameraModel:
    reader = matlab.read_json if text.lstrip().startswith("{") else matlab.read_csv
    return reader(text, length_unit)


def _write_opencv(model: CameraModel, *, variant: str | None, length_unit: str, board: Board | None,
                  camera_name: str | None, **options: Any) -> str:
    kinds: dict[str, opencv.Kind] = {"yaml": "yaml", "xml": "xml", "json": "json"}
    kind = variant or "yaml"
    if kind not in kinds:
        raise InvalidInputError(f"OpenCV file kind {kind!r} is not 'yaml', 'xml' or 'json'")
    return opencv.write(model, kinds[kind], length_unit, board, **options)


def _write_matlab(model: CameraModel, *, variant: str | None, length_unit: str, board: Board | None,
                  camera_name: str | None, **options: Any) -> str:
    if variant not in (None, "json", "csv"):
        raise InvalidInputError(f"MATLAB file kind {variant!r} is not 'json' or 'csv'")
    writer = matlab.write_csv if variant == "csv" else matlab.write_json
    return writer(model, length_unit, **options)


# Registration order is the order formats are listed and sniffed in.
register(FileFormat(
    "opencv", "OpenCV FileStorage (YAML, XML, JSON; calibration.cpp layout)",
    read=lambda text, *, length_unit, camera: opencv.read(text, length_unit),
    write=_write_opencv, sniff=_sniff_opencv, media_type="application/x-yaml",
    suffixes=(".yml", ".yaml", ".xml", ".json"),
    variants={".yml": "yaml", ".yaml": "yaml", ".xml": "xml", ".json": "json"},
    cannot_carry="",  # every field of a Vantage model has one here
    read_board=lambda text, length_unit: opencv.read_board(text, length_unit)))
register(FileFormat(
    "matlab", "MATLAB cameraParameters (JSON, CSV)", read=_read_matlab, write=_write_matlab, sniff=_sniff_matlab,
    media_type="application/json", suffixes=(".json", ".csv"), variants={".json": "json", ".csv": "csv"},
    cannot_carry="the rational terms k4 k5 k6; RMS; view names"))
register(FileFormat(
    "ros", "ROS camera_info YAML",
    read=lambda text, *, length_unit, camera: ros.read(text),
    write=lambda model, *, variant, length_unit, board, camera_name, **options: ros.write(model, camera_name),
    sniff=_sniff_ros, media_type="application/x-yaml", suffixes=(".yaml", ".yml"),
    cannot_carry="a distortion model smaller than its coefficient count; per-view extrinsics; RMS"))
register(FileFormat(
    "kalibr", "Kalibr camchain YAML",
    read=lambda text, *, length_unit, camera: kalibr.read(text, camera),
    write=lambda model, *, variant, length_unit, board, camera_name, **options: kalibr.write(
        model, rostopic=options.get("rostopic")),
    sniff=_sniff_kalibr, media_type="application/x-yaml", suffixes=(".yaml", ".yml"),
    cannot_carry="skew; k3 and the rational terms; per-view extrinsics; RMS"))
register(FileFormat(
    "mrcal", "mrcal .cameramodel",
    read=lambda text, *, length_unit, camera: mrcal.read(text),
    write=lambda model, *, variant, length_unit, board, camera_name, **options: mrcal.write(model),
    sniff=_sniff_mrcal, media_type="text/plain", suffixes=(".cameramodel",), named_by=(".cameramodel",),
    cannot_carry="skew; per-view extrinsics; RMS; view names"))


# --- reading and writing through the registry ----------------------------------------------------------------


def _text(data: str | bytes, where: str) -> str:
    if isinstance(data, str):
        return data
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InvalidInputError(f"{where}: not UTF-8 text; camera-model files are text") from None


def detect_format(text_or_bytes: str | bytes, filename: str | None = None) -> Format:
    """The format of a camera-model file from its content (`filename` only for `.cameramodel`).

    A format whose `named_by` suffix `filename` has; else the first registered format whose sniffer is
    sure; else the first that takes it as a fallback (OpenCV: any `%YAML` file). Raises `InvalidInputError`
    naming the file when the content matches none of FORMATS.
    """
    name = filename or "the file"
    suffix = Path(filename).suffix.lower() if filename else ""
    formats = all_formats()
    for fmt in formats:
        if suffix and suffix in fmt.named_by:
            return fmt.name
    probe = Probe(_text(text_or_bytes, name), filename)
    fallback: str | None = None
    for fmt in formats:
        answer = fmt.sniff(probe)
        if answer == SURE:
            return fmt.name
        if answer == FALLBACK and fallback is None:
            fallback = fmt.name
    if fallback is not None:
        return fallback
    kind = unsupported_kind(probe.text)
    if kind is not None:
        raise InvalidInputError(f"{name}: looks like {kind}, which Vantage does not read (it reads "
                                f"{', '.join(FORMATS)})")
    raise InvalidInputError(
        f"{name}: could not tell its camera-model format from the content; expected one of "
        f"{', '.join(FORMATS)} (name it explicitly, e.g. --from opencv)"
    )


#: Camera-model files of other tools, told by their fields: (what it is, field names that must all appear).
_UNSUPPORTED = (
    ("a CAHVOR/CAHVORE camera model (JPL)", ("C", "A", "H", "V")),
    ("a result of Bouguet's Camera Calibration Toolbox (Calib_Results.m)", ("fc", "cc", "kc")),
)


def unsupported_kind(text: str) -> str | None:
    """What a camera-model file Vantage does not read looks like (CAHVOR, Bouguet's Calib_Results.m), or None.

    Both are `name = value` lines (CAHVOR: `C = x y z`, `A = …`; Bouguet: MATLAB `fc = [ … ];`)."""
    names = {m.group(1) for m in re.finditer(r"(?m)^\s*([A-Za-z][A-Za-z0-9_]*)\s*[=:]", text[:200_000])}
    for kind, fields in _UNSUPPORTED:
        if all(f in names for f in fields):
            return kind
    return None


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
    spec = get_format(fmt or detect_format(text, filename))
    if length_unit is not None and length_unit not in MM_PER_UNIT:
        raise InvalidInputError(f"length unit {length_unit!r} is not one of {list(MM_PER_UNIT)}")
    try:
        return spec.read(text, length_unit=length_unit, camera=camera)
    except InvalidInputError as exc:
        kind = unsupported_kind(text)
        # named with --from, but another tool's file: say what it is, not the parse error
        message = str(exc) if kind is None else (f"this looks like {kind}, not a {spec.name} file; Vantage does "
                                                 f"not read it (it reads {', '.join(FORMATS)})")
        raise InvalidInputError(f"{filename}: {message}" if filename else message) from None


def read_file_board(data: bytes, fmt: Format, *, length_unit: str | None = None) -> Board | None:
    """The calibration board a camera-model file states (OpenCV's `board_width`, `board_height`,
    `square_size` in `length_unit`, default mm), or None for a file or format without one."""
    spec = get_format(fmt)
    if spec.read_board is None:
        return None
    return spec.read_board(_text(data, f"{spec.name} file"), length_unit)


def variant_for(fmt: Format, path: str | Path) -> str | None:
    """The variant of format `fmt` a file named `path` gets by its suffix (OpenCV .xml → "xml"; None:
    the format's default)."""
    return get_format(fmt).variant_for(Path(path).suffix)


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
    (else YAML / JSON). `board` adds calibration.cpp's board fields to OpenCV files (formats without
    board fields ignore it); `camera_name` names the ROS camera (default: the model's own name, else
    "camera"; Kalibr: `cam0`). Raises `InvalidInputError` when the model has something
    the format cannot carry (a coefficient, skew), naming it, rather than dropping it.
    """
    spec = get_format(fmt)
    out_path = Path(path) if path is not None else None
    variant = kind if kind is not None or out_path is None else spec.variant_for(out_path.suffix)
    text = spec.write(model, variant=variant, length_unit=length_unit, board=board, camera_name=camera_name,
                      **options)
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


def file_fields(data: str | bytes, fmt: Format, *, length_unit: str | None = None, camera: str | None = None
                ) -> dict[str, Any]:
    """Fields of a camera-model file that a `CameraModel` does not hold, so a conversion can carry or name
    them: `board` (OpenCV's board_width, board_height, square_size as a `Board`, mm), `kalibr` (the
    camera's T_cam_imu, T_cn_cnm1, timeshift_cam_imu, cam_overlaps, rostopic present, and the other
    cameras of the chain), `mrcal` (a non-identity `extrinsics` rt_cam_ref (6,), Rodrigues rad then
    translation in the file's unit; `valid_intrinsics_region`, `optimization_inputs` when present)."""
    text = _text(data, f"{fmt} file")
    out: dict[str, Any] = {}
    if fmt == "opencv":
        board = read_file_board(text.encode(), fmt, length_unit=length_unit)
        if board is not None:
            out["board"] = board
    elif fmt == "kalibr":
        chain = _yaml.loads(text, "Kalibr camchain file")
        names = kalibr.cameras(chain) if isinstance(chain, dict) else []
        name = camera or (names[0] if len(names) == 1 else None)
        entry = chain.get(name) if isinstance(chain, dict) and name else None
        if isinstance(entry, dict):
            out["kalibr"] = {k: entry[k] for k in ("T_cam_imu", "T_cn_cnm1", "timeshift_cam_imu", "cam_overlaps",
                                                   "rostopic") if k in entry}
            out["other_cameras"] = [n for n in names if n != name]
    elif fmt == "mrcal":
        data_ = mrcal._literal(text)
        if isinstance(data_, dict):
            extr = data_.get("extrinsics")
            found: dict[str, Any] = {}
            if extr is not None and np.any(np.asarray(extr, dtype=float) != 0):
                found["extrinsics"] = [float(v) for v in extr]
            found.update({k: True for k in ("valid_intrinsics_region", "optimization_inputs")
                          if data_.get(k) is not None})
            if found:
                out["mrcal"] = found
    return out


def fields_not_carried(fields: dict[str, Any], to_fmt: Format, *, board_written: bool = False,
                       rostopic_written: str | None = None) -> list[str]:
    """One line per field of `file_fields` that a file of `to_fmt` does not hold (`board_written`: OUT got
    the board; `rostopic_written`: the topic OUT was written with)."""
    lost: list[str] = []
    board = fields.get("board")
    if board is not None and not (to_fmt == "opencv" and board_written):
        lost.append(f"board geometry (board_width {board.cols}, board_height {board.rows}, square_size "
                    f"{board.square_mm:g} mm)")
    for key, value in fields.get("kalibr", {}).items():
        if key == "rostopic":
            if to_fmt != "kalibr" or rostopic_written != value:
                lost.append(f"Kalibr rostopic {value!r}" + (f" (written as {rostopic_written!r})"
                                                             if to_fmt == "kalibr" else ""))
        else:
            lost.append(f"Kalibr {key}")
    if fields.get("other_cameras"):
        lost.append(f"the camchain's other camera(s) {', '.join(fields['other_cameras'])}")
    found = fields.get("mrcal", {})
    if "extrinsics" in found:
        rt = ", ".join(f"{v:g}" for v in found["extrinsics"])
        lost.append(f"mrcal extrinsics rt_cam_ref [{rt}]" + (" (written as identity)" if to_fmt == "mrcal" else ""))
    lost += [f"mrcal {k}" for k in ("valid_intrinsics_region", "optimization_inputs") if k in found]
    return lost
