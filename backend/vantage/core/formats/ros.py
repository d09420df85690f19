"""ROS `camera_info` YAML, as `camera_calibration_parsers` writes and reads it.

Fields: `image_width`, `image_height` (px), `camera_name`, `camera_matrix` {rows: 3, cols: 3,
data: row-major K}, `distortion_model` ("plumb_bob": 5 coefficients k1 k2 p1 p2 k3;
"rational_polynomial": 8, k1 k2 p1 p2 k3 k4 k5 k6 — OpenCV's order), `distortion_coefficients`
{rows: 1, cols: n, data}, `rectification_matrix` (3×3) and `projection_matrix` (3×4).

Pixel origin: OpenCV's (ROS's image_geometry is OpenCV). Required on reading: image size,
`camera_matrix`, `distortion_coefficients`. As ROS's own parser does, a missing `distortion_model`
is plumb_bob, and `rational_polynomial` with 5 coefficients is read as k1 k2 p1 p2 k3 (k4…k6 = 0).
`rectification_matrix`, `projection_matrix` (the rectified image, e.g. of one camera of a stereo pair)
and `camera_name` are carried in the model (`CameraModel.rectification`, `.projection`, `.camera_name`)
and written back; a model without them is written with R = I and P = [K | 0] (a monocular camera
rectified to its own K).
Lost: per-view extrinsics, RMS, and which coefficients were estimated (reading gives the full model).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vantage.core.camera_model import CameraModel
from vantage.core.formats import _yaml
from vantage.core.formats._common import as_int, as_vector, check_representable, require
from vantage.errors import InvalidInputError

_COUNT = {"plumb_bob": 5, "rational_polynomial": 8}
_WHERE = "ROS camera_info file"


def _matrix(info: dict[str, Any], key: str, rows: int, cols: int) -> np.ndarray:
    node = require(info, key, _WHERE)
    if not isinstance(node, dict):
        raise InvalidInputError(f"{_WHERE}: field '{key}' must be a mapping with rows, cols and data")
    r = as_int(require(node, "rows", f"{_WHERE}, {key}"), f"{key}.rows", _WHERE)
    c = as_int(require(node, "cols", f"{_WHERE}, {key}"), f"{key}.cols", _WHERE)
    data = as_vector(require(node, "data", f"{_WHERE}, {key}"), f"{key}.data", _WHERE, sizes=(r * c,))
    if (r, c) != (rows, cols) and not (rows == 1 and r * c == cols):
        raise InvalidInputError(f"{_WHERE}: field '{key}' is {r}×{c}, expected {rows}×{cols}")
    return data.reshape(rows, cols)


def read(text: str) -> CameraModel:
    """The camera model of a ROS camera_info YAML text."""
    info = _yaml.loads(text, _WHERE)
    if not isinstance(info, dict):
        raise InvalidInputError(f"{_WHERE}: expected a mapping of camera_info fields")
    width = as_int(require(info, "image_width", _WHERE), "image_width", _WHERE)
    height = as_int(require(info, "image_height", _WHERE), "image_height", _WHERE)
    K = _matrix(info, "camera_matrix", 3, 3)
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InvalidInputError(f"{_WHERE}: field 'camera_matrix' is not [fx s cx; 0 fy cy; 0 0 1]")
    model_name = info.get("distortion_model") or "plumb_bob"  # camera_calibration_parsers' default
    if model_name not in _COUNT:
        raise InvalidInputError(
            f"{_WHERE}: field 'distortion_model' is {model_name!r}; Vantage represents {sorted(_COUNT)} "
            "(equidistant/fisheye is a different projection)"
        )
    n = _COUNT[model_name]
    if model_name == "rational_polynomial" and _declared_count(info) == 5:
        n = 5  # ROS's parser reads k1 k2 p1 p2 k3 and leaves k4…k6 at 0
    dist = _matrix(info, "distortion_coefficients", 1, n).ravel()
    R, P = (_matrix(info, key, *shape) if info.get(key) is not None else None
            for key, shape in (("rectification_matrix", (3, 3)), ("projection_matrix", (3, 4))))
    name = info.get("camera_name")
    if name is not None and not isinstance(name, str):
        raise InvalidInputError(f"{_WHERE}: field 'camera_name' must be text, got {name!r}")
    return CameraModel(
        fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]), skew=float(K[0, 1]),
        dist=dist,  # 5 values of rational_polynomial: CameraModel pads k4…k6 with zeros
        dist_model="rational" if model_name == "rational_polynomial" else "k1k2p1p2k3",
        image_size=(width, height), rectification=R, projection=P, camera_name=name,
    )


def _declared_count(info: dict[str, Any]) -> int | None:
    """The number of values `distortion_coefficients` holds, or None when it is malformed."""
    node = info.get("distortion_coefficients")
    data = node.get("data") if isinstance(node, dict) else None
    return len(data) if isinstance(data, list) else None


def write(model: CameraModel, camera_name: str | None = None) -> str:
    """`model` as ROS camera_info YAML: plumb_bob, or rational_polynomial when k4..k6 are used.

    `camera_name` overrides the model's own (`CameraModel.camera_name`, else "camera"); R and P are the
    model's, else I and [K | 0]."""
    rational = model.dist_model == "rational" and bool(np.any(model.dist[5:] != 0))
    if not rational:
        check_representable(model, range(5), "ROS plumb_bob")
    dist = model.dist if rational else model.dist[:5]
    P = model.projection_or_own()
    info = {
        "image_width": model.image_size[0],
        "image_height": model.image_size[1],
        "camera_name": camera_name or model.camera_name or "camera",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(x) for x in model.K.ravel()]},
        "distortion_model": "rational_polynomial" if rational else "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": int(dist.size), "data": [float(x) for x in dist]},
        "rectification_matrix": {"rows": 3, "cols": 3,
                                 "data": [float(x) for x in model.rectification_or_identity().ravel()]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(x) for x in P.ravel()]},
    }
    return _yaml.dumps(info)
