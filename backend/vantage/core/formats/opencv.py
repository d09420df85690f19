"""OpenCV calibration files (YAML, XML, JSON) through `cv2.FileStorage`, in the layout of OpenCV's
`samples/cpp/calibration.cpp` (`saveCameraParams`).

Fields: `calibration_time` (text), `nframes`, `image_width`, `image_height` (px), `board_width`,
`board_height` (inner corners), `square_size` (file length unit), `flags` (OpenCV CALIB_* bits),
`camera_matrix` (3×3, px), `distortion_coefficients` (4, 5 or 8 × 1, OpenCV order),
`avg_reprojection_error` (RMS px), `per_view_reprojection_errors` (nframes × 1, RMS px) and
`extrinsic_parameters` (nframes × 6: rvec (rad) | tvec (file length unit), cam_from_board).
Vantage adds `view_names` (a sequence of strings) so view names survive a round trip; OpenCV ignores it.

Pixel origin: OpenCV's, the centre of the top-left pixel is (0, 0) — the same as Vantage's.
Length unit: translations and `square_size` are in whatever unit the calibration used; the file does
not say. The caller states it (`length_unit`, default mm); OpenCV's own sample uses 0.025 = metres.
Older layouts are read too: OpenCV's camera_calibration tutorial before 3.0 (`Camera_Matrix`,
`image_Width`, …) and its current one (`nr_of_frames`) — see `LEGACY_KEYS`. Refused, saying what
the file is: the tutorial's fisheye output (`fisheye_model: 1`) and stereo_calib's files.
Distortion model: from `flags` when present (CALIB_RATIONAL_MODEL → rational, CALIB_ZERO_TANGENT_DIST
and CALIB_FIX_K3 → the smaller models), else the full model of the coefficient count.
"""

from __future__ import annotations

import re
import time
from typing import Any, Literal

import cv2
import numpy as np

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel, DistortionModel, ViewPose
from vantage.core.formats._common import (
    DEFAULT_LENGTH_UNIT,
    as_float,
    as_int,
    mm_per_unit,
    model_for_coefficients,
)
from vantage.errors import InvalidInputError

Kind = Literal["yaml", "xml", "json"]
_SUFFIX: dict[str, str] = {"yaml": ".yml", "xml": ".xml", "json": ".json"}

#: CALIB_* bits that say which distortion coefficients were estimated (OpenCV calib3d values).
_FLAGS_OF_MODEL: dict[DistortionModel, int] = {
    "k1k2": cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3,
    "k1k2p1p2": cv2.CALIB_FIX_K3,
    "k1k2p1p2k3": 0,
    "rational": cv2.CALIB_RATIONAL_MODEL,
}
_MODEL_BITS = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3 | cv2.CALIB_RATIONAL_MODEL
_UNSUPPORTED_BITS = {
    "CALIB_THIN_PRISM_MODEL": getattr(cv2, "CALIB_THIN_PRISM_MODEL", 0),
    "CALIB_TILTED_MODEL": getattr(cv2, "CALIB_TILTED_MODEL", 0),
}


def _where(kind: str) -> str:
    return f"OpenCV {kind} file"


def _open(text: str) -> cv2.FileStorage:
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as exc:
        first = str(exc.__cause__ or exc).strip().splitlines()[0] if str(exc.__cause__ or exc).strip() else ""
        raise InvalidInputError(f"OpenCV file could not be parsed by cv2.FileStorage: {first}") from None
    if not fs.isOpened():
        raise InvalidInputError("OpenCV file could not be opened by cv2.FileStorage (not YAML/XML/JSON)")
    return fs


def _node(fs: cv2.FileStorage, key: str, where: str, required: bool) -> Any:
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        if required:
            raise InvalidInputError(f"{where}: required field '{key}' is missing")
        return None
    return node


def _number(fs: cv2.FileStorage, key: str, where: str, required: bool = True) -> float | None:
    node = _node(fs, key, where, required)
    if node is None:
        return None
    if not (node.isInt() or node.isReal()):
        raise InvalidInputError(f"{where}: field '{key}' must be a number")
    return as_float(node.real(), key, where)


#: Most values an opencv-matrix may declare (rows × cols × channels); checked before `FileNode.mat()`
#: allocates what the header claims (100000 × 100000 would be 80 GB).
MAX_MATRIX_VALUES = 1_000_000


def _check_declared_size(node: Any, key: str, where: str) -> None:
    if not node.isMap():
        return  # not an opencv-matrix: mat() returns None and the caller says so
    rows, cols, data = node.getNode("rows"), node.getNode("cols"), node.getNode("data")
    if not (rows.isInt() and cols.isInt()):
        raise InvalidInputError(f"{where}: field '{key}' must be an opencv-matrix with integer rows and cols")
    declared = rows.real() * cols.real()
    if rows.real() < 0 or cols.real() < 0 or declared > MAX_MATRIX_VALUES:
        raise InvalidInputError(f"{where}: field '{key}' declares {rows.real():.0f}×{cols.real():.0f} values; "
                                f"at most {MAX_MATRIX_VALUES} are accepted")
    if data.empty() or (data.isSeq() and data.size() < declared):
        raise InvalidInputError(f"{where}: field '{key}' declares {rows.real():.0f}×{cols.real():.0f} values "
                                f"but its data has {0 if data.empty() else data.size()}")


def _matrix(fs: cv2.FileStorage, key: str, where: str, required: bool = True) -> np.ndarray | None:
    node = _node(fs, key, where, required)
    if node is None:
        return None
    _check_declared_size(node, key, where)
    try:
        mat = node.mat()
    except cv2.error:  # data that is not numbers ("nan", "Infinity": YAML's are .nan and .inf)
        raise InvalidInputError(f"{where}: field '{key}' holds values that are not finite numbers") from None
    if mat is None:
        raise InvalidInputError(f"{where}: field '{key}' must be an opencv-matrix")
    mat = np.asarray(mat, dtype=np.float64)
    if not np.all(np.isfinite(mat)):
        raise InvalidInputError(f"{where}: field '{key}' contains NaN or inf")
    return mat


def _model_from_flags(flags: int | None, n_coeffs: int, where: str) -> DistortionModel:
    dist = np.zeros(n_coeffs)
    by_count = model_for_coefficients(dist, where, "distortion_coefficients")
    if flags is None:
        return by_count
    for name, bit in _UNSUPPORTED_BITS.items():
        if bit and flags & bit:
            raise InvalidInputError(f"{where}: field 'flags' has {name}, a distortion model Vantage cannot represent")
    if flags & cv2.CALIB_RATIONAL_MODEL:
        if n_coeffs != 8:
            raise InvalidInputError(
                f"{where}: field 'flags' says CALIB_RATIONAL_MODEL but 'distortion_coefficients' has {n_coeffs} values"
            )
        return "rational"
    if n_coeffs == 8:
        return "rational"
    if flags & cv2.CALIB_ZERO_TANGENT_DIST:
        return "k1k2" if flags & cv2.CALIB_FIX_K3 or n_coeffs == 4 else by_count
    if flags & cv2.CALIB_FIX_K3 or n_coeffs == 4:
        return "k1k2p1p2"
    return "k1k2p1p2k3"


def read(text: str, length_unit: str | None = None) -> CameraModel:
    """The camera model in an OpenCV FileStorage text (YAML, XML or JSON).

    `length_unit` ("mm", "cm", "m"; default mm) is the unit of the file's translations; they are
    returned in mm. Raises `InvalidInputError` naming the missing or malformed field.
    """
    scale = mm_per_unit(length_unit or DEFAULT_LENGTH_UNIT)
    fs = _open(modern_keys(text))
    where = _where("calibration")
    try:
        refuse_other_layouts(fs, where)
        width = as_int(_number(fs, "image_width", where), "image_width", where)
        height = as_int(_number(fs, "image_height", where), "image_height", where)
        K = _matrix(fs, "camera_matrix", where)
        assert K is not None
        if K.shape != (3, 3):
            raise InvalidInputError(f"{where}: field 'camera_matrix' must be 3×3, got {K.shape[0]}×{K.shape[1]}")
        if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            raise InvalidInputError(
                f"{where}: field 'camera_matrix' must be [[fx s cx] [0 fy cy] [0 0 1]], got {K.tolist()}"
            )
        dist_mat = _matrix(fs, "distortion_coefficients", where)
        assert dist_mat is not None
        dist = dist_mat.ravel()
        flags_value = _number(fs, "flags", where, required=False)
        flags = None if flags_value is None else as_int(flags_value, "flags", where)
        dist_model = _model_from_flags(flags, dist.size, where)
        rms = _number(fs, "avg_reprojection_error", where, required=False)
        views = _read_views(fs, where, scale)
    finally:
        fs.release()
    return CameraModel(
        fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]), skew=float(K[0, 1]),
        dist=dist, dist_model=dist_model, image_size=(width, height), rms_px=rms, views=views,
    )


#: Field names of older layouts → calibration.cpp's: OpenCV's camera_calibration tutorial before 3.0
#: (`Camera_Matrix`, `image_Width`, …) and its current one (`nr_of_frames`).
LEGACY_KEYS = {
    "calibration_Time": "calibration_time", "nrOfFrames": "nframes", "nr_of_frames": "nframes",
    "image_Width": "image_width", "image_Height": "image_height", "board_Width": "board_width",
    "board_Height": "board_height", "square_Size": "square_size", "flagValue": "flags",
    "Camera_Matrix": "camera_matrix", "Distortion_Coefficients": "distortion_coefficients",
    "Avg_Reprojection_Error": "avg_reprojection_error",
    "Per_View_Reprojection_Errors": "per_view_reprojection_errors",
    "Extrinsic_Parameters": "extrinsic_parameters",
}
_NAMES = "|".join(LEGACY_KEYS)
#: A field name as a YAML key (line start, then ':'), an XML tag (<name ...> or </name>) or a JSON key.
_KEY_RE = re.compile(rf'(^[ \t]*)({_NAMES})(?=[ \t]*:)|(</?)({_NAMES})(?=[ \t/>])|(")({_NAMES})(?="[ \t]*:)',
                     re.MULTILINE)


def modern_keys(text: str) -> str:
    """`text` with the field names of older OpenCV layouts (LEGACY_KEYS) renamed to calibration.cpp's where
    they are YAML keys, XML tags or JSON keys (never inside values); a name whose modern one is already in
    the file stays as it is."""
    found = {m.group(2) or m.group(4) or m.group(6) for m in _KEY_RE.finditer(text)}
    if not found:
        return text
    modern = {m.group(2) or m.group(4) or m.group(6)
              for m in re.finditer(_KEY_RE.pattern.replace(_NAMES, "|".join(set(LEGACY_KEYS.values()))), text,
                                   re.MULTILINE)}

    def rename(m: re.Match[str]) -> str:
        prefix = m.group(1) if m.group(2) else m.group(3) if m.group(4) else m.group(5)
        name = m.group(2) or m.group(4) or m.group(6)
        return prefix + (name if LEGACY_KEYS[name] in modern else LEGACY_KEYS[name])

    return _KEY_RE.sub(rename, text)


def refuse_other_layouts(fs: cv2.FileStorage, where: str) -> None:
    """Refuse, saying what it is, an OpenCV file that is not a one-camera pinhole calibration: the
    tutorial's fisheye output (`fisheye_model: 1`), stereo_calib's intrinsics (`M1 D1 M2 D2`) or
    extrinsics (`R T R1 R2 P1 P2 Q`)."""
    node = fs.getNode("fisheye_model")
    if not node.empty() and not node.isNone() and (node.isInt() or node.isReal()) and node.real() != 0:
        raise InvalidInputError(
            f"{where}: field 'fisheye_model' is {int(node.real())}: its distortion_coefficients are the fisheye "
            "(equidistant) model's k1…k4, a projection Vantage cannot represent (read as a pinhole model it "
            "would be hundreds of px off)")
    has = {key for key in ("camera_matrix", "M1", "D1", "M2", "D2", "R", "T", "R1", "P1", "Q")
           if not fs.getNode(key).empty()}
    if "camera_matrix" not in has and {"M1", "D1"} <= has:
        raise InvalidInputError(
            f"{where}: this is a stereo intrinsics file (M1 D1 M2 D2, as OpenCV's stereo_calib writes it): two "
            "cameras and no image size. Vantage reads one camera's calibration (image_width, image_height, "
            "camera_matrix, distortion_coefficients): write each camera's file with calibration.cpp, or add "
            "those four fields for the camera you mean")
    if "camera_matrix" not in has and {"R", "T"} <= has and {"R1", "P1", "Q"} & has:
        raise InvalidInputError(
            f"{where}: this is a stereo extrinsics file (R T R1 R2 P1 P2 Q, as OpenCV's stereo_calib writes it): "
            "the pose between two cameras, no intrinsics; Vantage reads one camera's calibration file")


def read_board(text: str, length_unit: str | None = None) -> Board | None:
    """The board of an OpenCV calibration file (`board_width`, `board_height`, `square_size` in
    `length_unit`, default mm), or None when the file has none of the three fields."""
    scale = mm_per_unit(length_unit or DEFAULT_LENGTH_UNIT)
    where = _where("calibration")
    fs = _open(modern_keys(text))
    try:
        keys = ("board_width", "board_height", "square_size")
        values = {key: _number(fs, key, where, required=False) for key in keys}
    finally:
        fs.release()
    if all(v is None for v in values.values()):
        return None
    missing = [key for key, v in values.items() if v is None]
    if missing:
        raise InvalidInputError(f"{where}: board field(s) {', '.join(repr(k) for k in missing)} missing")
    width, height, square = values["board_width"], values["board_height"], values["square_size"]
    assert width is not None and height is not None and square is not None  # none is missing (above)
    cols = as_int(width, "board_width", where)
    rows = as_int(height, "board_height", where)
    return Board(cols=cols, rows=rows, square_mm=float(square) * scale)


def _read_views(fs: cv2.FileStorage, where: str, mm_per: float) -> list[ViewPose]:
    extr = _matrix(fs, "extrinsic_parameters", where, required=False)
    if extr is None:
        return []
    if extr.ndim != 2 or extr.shape[1] != 6:
        raise InvalidInputError(
            f"{where}: field 'extrinsic_parameters' must be nframes×6 (rvec | tvec), got shape {list(extr.shape)}"
        )
    n = extr.shape[0]
    nframes = _number(fs, "nframes", where, required=False)
    if nframes is not None and as_int(nframes, "nframes", where) != n:
        raise InvalidInputError(f"{where}: field 'nframes' is {int(nframes)} but 'extrinsic_parameters' has {n} rows")
    errs = _matrix(fs, "per_view_reprojection_errors", where, required=False)
    if errs is not None and errs.size != n:
        raise InvalidInputError(
            f"{where}: field 'per_view_reprojection_errors' has {errs.size} values, 'extrinsic_parameters' {n} rows"
        )
    names = [f"{i + 1:02d}" for i in range(n)]
    node = _node(fs, "view_names", where, required=False)
    if node is not None:
        if not node.isSeq() or node.size() != n or not all(node.at(i).isString() for i in range(n)):
            raise InvalidInputError(f"{where}: field 'view_names' must be a sequence of {n} strings")
        names = [node.at(i).string() for i in range(n)]
    return [
        ViewPose(name=names[i], rvec=extr[i, :3].copy(), tvec_mm=extr[i, 3:] * mm_per,
                 rms_px=None if errs is None else float(errs.ravel()[i]))
        for i in range(n)
    ]


def write(
    model: CameraModel,
    kind: Kind = "yaml",
    length_unit: str = DEFAULT_LENGTH_UNIT,
    board: Board | None = None,
    calibration_time: str | None = None,
) -> str:
    """`model` as OpenCV FileStorage text of `kind`, in calibration.cpp's layout.

    Translations (and the board's square size) are written in `length_unit`. Board fields are written
    only when `board` is given (Vantage models do not carry the board). `flags` encodes the
    distortion model. Per-view RMS is written only when every view has one.
    """
    if kind not in _SUFFIX:
        raise InvalidInputError(f"OpenCV file kind {kind!r} is not one of {sorted(_SUFFIX)}")
    per_mm = 1.0 / mm_per_unit(length_unit)
    fs = cv2.FileStorage(_SUFFIX[kind], cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("calibration_time", calibration_time or time.strftime("%c"))
    if model.views:
        fs.write("nframes", len(model.views))
    fs.write("image_width", model.image_size[0])
    fs.write("image_height", model.image_size[1])
    if board is not None:
        fs.write("board_width", board.cols)
        fs.write("board_height", board.rows)
        fs.write("square_size", board.square_mm * per_mm)
    fs.write("flags", _FLAGS_OF_MODEL[model.dist_model])
    fs.write("camera_matrix", model.K)
    fs.write("distortion_coefficients", model.dist.reshape(-1, 1))
    if model.rms_px is not None:
        fs.write("avg_reprojection_error", float(model.rms_px))
    if model.views:
        if all(v.rms_px is not None for v in model.views):
            fs.write("per_view_reprojection_errors", np.array([[v.rms_px] for v in model.views], dtype=np.float64))
        rows = np.array([np.concatenate([v.rvec, v.tvec_mm * per_mm]) for v in model.views], dtype=np.float64)
        if kind != "json":
            fs.writeComment("a set of 6-tuples (rotation vector + translation vector) for each view")
        fs.write("extrinsic_parameters", rows)
        fs.startWriteStruct("view_names", cv2.FileNode_SEQ)
        for view in model.views:
            fs.write("", view.name)
        fs.endWriteStruct()
    return fs.releaseAndGetString()
