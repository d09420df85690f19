"""MATLAB `cameraParameters` exported as JSON (`jsonencode(toStruct(cameraParams))`) or as CSV.

JSON: the struct fields of `toStruct` (= `saveobj`), as `jsonencode` writes them (matrices as lists
of rows, a 1×N vector as a flat list, an M×2×P array as [M][2][P] nesting):

- `K` (R2022b and newer) = [[fx s cx] [0 fy cy] [0 0 1]], or `IntrinsicMatrix` (older) = Kᵀ =
  [[fx 0 0] [s fy 0] [cx cy 1]]. One of them is required; if both are present they must agree.
- `RadialDistortion` [k1 k2] or [k1 k2 k3], `TangentialDistortion` [p1 p2] (required; the same
  formulas and order as OpenCV's k1 k2 p1 p2 k3).
- `ImageSize` [rows cols] = [height width] (required).
- `RotationVectors`, `TranslationVectors` (P×3, optional but together), `WorldUnits` (e.g. "mm"),
  `EstimateSkew`, `NumRadialDistortionCoefficients`, `EstimateTangentialDistortion`,
  `ReprojectionErrors` (M×2×P px, optional). Other fields (`WorldPoints`, `Version`) are ignored.

Pixel origin: MATLAB puts the centre of the top-left pixel at (1, 1), OpenCV and Vantage at (0, 0),
so cx_vantage = cx_matlab − 1 and cy likewise (what MATLAB's own `cameraIntrinsicsToOpenCV` does).

Extrinsics: MATLAB writes points as row vectors, [x y z] = [X Y Z]·R + t, so its
`RotationMatrices(:,:,i)` is R_opencvᵀ. But `RotationVectors` are not the Rodrigues vectors of
those matrices: `rotationMatrixToVector(R)` takes the vector of Rᵀ (and `rotationVectorToMatrix`
transposes back), so each `RotationVectors` row *is* OpenCV's rvec of cam_from_board, and
`TranslationVectors` rows are OpenCV's tvec, in `WorldUnits`.

CSV (a Vantage layout, one line per matrix row, no quoting): `field,v1,v2,...` with the same field
names; a matrix field repeats on consecutive lines, one per row; `WorldUnits` holds a word;
booleans are `true`/`false`. A first line starting with `field` is a header.
`ReprojectionErrors` (3-D) has no CSV form.
"""

from __future__ import annotations

import csv
import io
import json
from typing import Any, Literal

import numpy as np

from vantage.core.camera_model import CameraModel, DistortionModel, ViewPose
from vantage.core.formats._common import (
    DEFAULT_LENGTH_UNIT,
    as_int,
    as_matrix,
    as_vector,
    check_representable,
    mm_per_unit,
    require,
)
from vantage.errors import InvalidInputError

#: MATLAB WorldUnits spellings → Vantage length units.
_WORLD_UNITS: dict[str, str] = {
    "mm": "mm", "millimeter": "mm", "millimeters": "mm", "millimetre": "mm", "millimetres": "mm",
    "cm": "cm", "centimeter": "cm", "centimeters": "cm", "centimetre": "cm", "centimetres": "cm",
    "m": "m", "meter": "m", "meters": "m", "metre": "m", "metres": "m",
}
_CARRIED = (0, 1, 2, 3, 4)


def _unit_of(struct: dict[str, Any], length_unit: str | None, where: str) -> str:
    if "WorldUnits" not in struct or struct["WorldUnits"] in (None, ""):
        return length_unit or DEFAULT_LENGTH_UNIT
    word = struct["WorldUnits"]
    unit = _WORLD_UNITS.get(str(word).strip().lower()) if isinstance(word, str) else None
    if unit is None:
        raise InvalidInputError(f"{where}: field 'WorldUnits' is {word!r}; expected one of {sorted(_WORLD_UNITS)}")
    if length_unit is not None and length_unit != unit:
        raise InvalidInputError(
            f"{where}: field 'WorldUnits' says {word!r} but the length unit given is {length_unit!r}"
        )
    return unit


def _intrinsics(struct: dict[str, Any], where: str) -> np.ndarray:
    """K (3×3, MATLAB's 1-based pixel origin) from `K` or `IntrinsicMatrix`ᵀ."""
    K = None
    if struct.get("K") is not None:
        K = as_matrix(struct["K"], "K", where, cols=3)
        if K.shape != (3, 3):
            raise InvalidInputError(f"{where}: field 'K' must be 3×3, got {list(K.shape)}")
    if struct.get("IntrinsicMatrix") is not None:
        M = as_matrix(struct["IntrinsicMatrix"], "IntrinsicMatrix", where, cols=3)
        if M.shape != (3, 3):
            raise InvalidInputError(f"{where}: field 'IntrinsicMatrix' must be 3×3, got {list(M.shape)}")
        if K is not None and not np.allclose(K, M.T, rtol=1e-12, atol=1e-9):
            raise InvalidInputError(
                f"{where}: fields 'K' and 'IntrinsicMatrix' disagree (K must equal IntrinsicMatrix')"
            )
        K = M.T
    if K is None:
        raise InvalidInputError(
            f"{where}: required field 'K' (or 'IntrinsicMatrix' in releases before R2022b) is missing"
        )
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        name = "K" if struct.get("K") is not None else "IntrinsicMatrix"
        raise InvalidInputError(
            f"{where}: field '{name}' is not an intrinsic matrix (expected zeros and a 1 where K has them)"
        )
    return K


def _flag(struct: dict[str, Any], key: str, where: str) -> bool | None:
    if key not in struct or struct[key] is None:
        return None
    value = struct[key]
    if isinstance(value, bool):
        return value
    if value in (0, 1):
        return bool(value)
    raise InvalidInputError(f"{where}: field '{key}' must be true or false, got {value!r}")


def _distortion(struct: dict[str, Any], where: str) -> tuple[np.ndarray, DistortionModel]:
    radial = as_vector(require(struct, "RadialDistortion", where), "RadialDistortion", where, sizes=(2, 3))
    tangential = as_vector(require(struct, "TangentialDistortion", where), "TangentialDistortion", where, sizes=(2,))
    n_radial = radial.size
    if struct.get("NumRadialDistortionCoefficients") is not None:
        n = as_int(struct["NumRadialDistortionCoefficients"], "NumRadialDistortionCoefficients", where)
        if n not in (2, 3) or (n == 2 and n_radial == 3 and radial[2] != 0):
            raise InvalidInputError(
                f"{where}: field 'NumRadialDistortionCoefficients' is {n} but 'RadialDistortion' has {n_radial} values"
            )
        n_radial = n
    tangential_free = bool(_flag(struct, "EstimateTangentialDistortion", where)) or bool(np.any(tangential != 0))
    k3 = radial[2] if radial.size == 3 else 0.0
    dist = np.array([radial[0], radial[1], tangential[0], tangential[1], k3])
    model: DistortionModel = "k1k2p1p2k3" if n_radial == 3 else ("k1k2p1p2" if tangential_free else "k1k2")
    return dist, model


def _reprojection(struct: dict[str, Any], n_views: int, where: str) -> tuple[float | None, list[float | None]]:
    """Overall and per-view RMS (px) from `ReprojectionErrors` (M×2×P), OpenCV's definition."""
    raw = struct.get("ReprojectionErrors")
    if raw is None or (isinstance(raw, list) and len(raw) == 0):
        return None, [None] * n_views
    try:
        errors = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{where}: field 'ReprojectionErrors' must be an M×2×P array of numbers") from None
    if errors.ndim == 2 and n_views == 1:
        errors = errors[:, :, None]
    if errors.ndim != 3 or errors.shape[1] != 2 or errors.shape[2] != n_views:
        raise InvalidInputError(
            f"{where}: field 'ReprojectionErrors' has shape {list(errors.shape)}, expected [M, 2, {n_views}]"
        )
    if not np.all(np.isfinite(errors)):
        raise InvalidInputError(f"{where}: field 'ReprojectionErrors' contains NaN or inf")
    sq = (errors**2).sum(axis=1)  # (M, P) squared pixel distances
    return float(np.sqrt(sq.mean())), [float(np.sqrt(sq[:, i].mean())) for i in range(n_views)]


def from_struct(struct: Any, length_unit: str | None = None, where: str = "MATLAB cameraParameters") -> CameraModel:
    """The camera model of a `toStruct(cameraParams)` dict (JSON-decoded); translations → mm.

    `length_unit` is used when the struct has no `WorldUnits`; if both are given they must agree.
    """
    if not isinstance(struct, dict):
        raise InvalidInputError(f"{where}: expected a JSON object of cameraParameters fields")
    K = _intrinsics(struct, where)
    size = as_vector(require(struct, "ImageSize", where), "ImageSize", where, sizes=(2,))
    rows, cols = as_int(size[0], "ImageSize", where), as_int(size[1], "ImageSize", where)
    dist, model = _distortion(struct, where)
    has_r = struct.get("RotationVectors") not in (None, [])
    has_t = struct.get("TranslationVectors") not in (None, [])
    if has_r != has_t:
        missing = "TranslationVectors" if has_r else "RotationVectors"
        raise InvalidInputError(
            f"{where}: field '{missing}' is missing; RotationVectors and TranslationVectors go together"
        )
    views: list[ViewPose] = []
    rms = None
    if has_r:
        rvecs = as_matrix(struct["RotationVectors"], "RotationVectors", where, cols=3)
        tvecs = as_matrix(struct["TranslationVectors"], "TranslationVectors", where, cols=3)
        if rvecs.shape != tvecs.shape:
            raise InvalidInputError(
                f"{where}: 'RotationVectors' has {rvecs.shape[0]} rows but 'TranslationVectors' {tvecs.shape[0]}"
            )
        scale = mm_per_unit(_unit_of(struct, length_unit, where))
        rms, per_view = _reprojection(struct, rvecs.shape[0], where)
        views = [ViewPose(name=f"{i + 1:02d}", rvec=rvecs[i].copy(), tvec_mm=tvecs[i] * scale, rms_px=per_view[i])
                 for i in range(rvecs.shape[0])]
    return CameraModel(
        fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]) - 1.0, cy=float(K[1, 2]) - 1.0,
        skew=float(K[0, 1]), dist=dist, dist_model=model, image_size=(cols, rows), rms_px=rms, views=views,
    )


def to_struct(
    model: CameraModel, length_unit: str = DEFAULT_LENGTH_UNIT, intrinsic_field: Literal["K", "IntrinsicMatrix"] = "K"
) -> dict[str, Any]:
    """`model` as a `toStruct`-shaped dict: `intrinsic_field` "K" (R2022b+) or "IntrinsicMatrix" (older).

    Raises if the model has k4..k6 (MATLAB's cameraParameters has no rational model).
    """
    check_representable(model, _CARRIED, "MATLAB cameraParameters")
    if intrinsic_field not in ("K", "IntrinsicMatrix"):
        raise InvalidInputError(f"intrinsic_field must be 'K' or 'IntrinsicMatrix', got {intrinsic_field!r}")
    per_mm = 1.0 / mm_per_unit(length_unit)
    K = model.K.copy()
    K[0, 2] += 1.0
    K[1, 2] += 1.0
    three = model.dist_model in ("k1k2p1p2k3", "rational") or model.dist[4] != 0
    radial = model.dist[[0, 1, 4]] if three else model.dist[[0, 1]]
    tangential_free = model.dist_model != "k1k2" or bool(np.any(model.dist[2:4] != 0))
    struct: dict[str, Any] = {
        intrinsic_field: (K if intrinsic_field == "K" else K.T).tolist(),
        "RadialDistortion": radial.tolist(),
        "TangentialDistortion": model.dist[2:4].tolist(),
        "ImageSize": [model.image_size[1], model.image_size[0]],
        "RotationVectors": [v.rvec.tolist() for v in model.views],
        "TranslationVectors": [(v.tvec_mm * per_mm).tolist() for v in model.views],
        "WorldPoints": [],
        "WorldUnits": length_unit,
        "EstimateSkew": model.skew != 0.0,
        "NumRadialDistortionCoefficients": 3 if three else 2,
        "EstimateTangentialDistortion": tangential_free,
        "ReprojectionErrors": [],
    }
    return struct


def read_json(text: str, length_unit: str | None = None) -> CameraModel:
    """The camera model of `jsonencode(toStruct(cameraParams))` text."""
    try:
        struct = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"MATLAB JSON file is not valid JSON: {exc}") from None
    return from_struct(struct, length_unit, where="MATLAB JSON file")


def write_json(model: CameraModel, length_unit: str = DEFAULT_LENGTH_UNIT,
               intrinsic_field: Literal["K", "IntrinsicMatrix"] = "K") -> str:
    """`model` as MATLAB JSON; MATLAB reads it with `cameraParameters(jsondecode(fileread(f)))`."""
    return json.dumps(to_struct(model, length_unit, intrinsic_field), indent=2) + "\n"


_MATRIX_FIELDS = {"K", "IntrinsicMatrix", "RotationVectors", "TranslationVectors"}
_VECTOR_FIELDS = {"RadialDistortion", "TangentialDistortion", "ImageSize"}


def _csv_cell(text: str) -> Any:
    word = text.strip()
    if word.lower() in ("true", "false"):
        return word.lower() == "true"
    try:
        return float(word)
    except ValueError:
        return word


def read_csv(text: str, length_unit: str | None = None) -> CameraModel:
    """The camera model of a CSV in the layout of this module's docstring."""
    where = "MATLAB CSV file"
    rows: dict[str, list[list[Any]]] = {}
    last = None
    for number, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c for c in row if c.strip() != ""]
        if not cells or (number == 1 and cells[0].strip().lower() == "field"):
            continue
        field = cells[0].strip()
        if field in rows and field != last:
            raise InvalidInputError(f"{where}: line {number}: field '{field}' appears again after other fields")
        rows.setdefault(field, []).append([_csv_cell(c) for c in cells[1:]])
        last = field
    struct: dict[str, Any] = {}
    for field, values in rows.items():
        if field in _MATRIX_FIELDS:
            struct[field] = values
        elif len(values) != 1:
            raise InvalidInputError(f"{where}: field '{field}' must be on one line, found {len(values)}")
        elif field in _VECTOR_FIELDS:
            struct[field] = values[0]
        elif len(values[0]) != 1:
            raise InvalidInputError(f"{where}: field '{field}' must hold one value, found {len(values[0])}")
        else:
            struct[field] = values[0][0]
    return from_struct(struct, length_unit, where=where)


def write_csv(model: CameraModel, length_unit: str = DEFAULT_LENGTH_UNIT,
              intrinsic_field: Literal["K", "IntrinsicMatrix"] = "K") -> str:
    """`model` as CSV (layout in this module's docstring); floats written exactly (repr)."""
    struct = to_struct(model, length_unit, intrinsic_field)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["field", "values"])
    for field, value in struct.items():
        if field in ("WorldPoints", "ReprojectionErrors"):
            continue
        if field in _MATRIX_FIELDS:
            for row in value:
                writer.writerow([field, *(repr(float(x)) for x in row)])
        elif isinstance(value, list):
            writer.writerow([field, *(repr(x) if isinstance(x, float) else x for x in value)])
        elif isinstance(value, bool):
            writer.writerow([field, "true" if value else "false"])
        else:
            writer.writerow([field, value])
    return out.getvalue()

