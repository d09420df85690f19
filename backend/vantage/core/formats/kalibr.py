"""Kalibr camchain YAML (`camchain.yaml` / `camchain-imucam.yaml`).

Per camera `camN`: `camera_model` (only "pinhole" is representable), `intrinsics` [fu fv pu pv] (px),
`distortion_model` ("radtan": `distortion_coeffs` [k1 k2 r1 r2] = OpenCV's k1 k2 p1 p2; "none":
no coefficients), `resolution` [width height] (px). Pixel origin: OpenCV's (Kalibr detects corners
with OpenCV and projects with the same origin).

Not representable, rejected with the field named: other camera models (omni, ds, eucm),
`equidistant` and `fov` distortion, k3 or k4..k6 on writing, skew on writing. Not carried (ignored on
reading, absent on writing): `T_cam_imu`, `T_cn_cnm1`, `timeshift_cam_imu`, `cam_overlaps`, per-view
extrinsics and RMS. `rostopic` is ignored on reading and written as `/cam0/image_raw` (Kalibr's
camera-IMU calibration refuses a camchain without it; edit it to the bag's topic). A file with several
cameras needs the camera named.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vantage.core.camera_model import CameraModel
from vantage.core.formats import _yaml
from vantage.core.formats._common import as_int, as_vector, check_no_skew, check_representable, require
from vantage.errors import InvalidInputError

_WHERE = "Kalibr camchain file"


def cameras(chain: dict[str, Any]) -> list[str]:
    """Names of the camera entries (`cam0`, `cam1`, …) of a parsed camchain."""
    return sorted(k for k in chain if k.startswith("cam") and k[3:].isdigit())


def read(text: str, camera: str | None = None) -> CameraModel:
    """The camera model of camera `camera` (default: the only one) of a Kalibr camchain text."""
    chain = _yaml.loads(text, _WHERE)
    if not isinstance(chain, dict):
        raise InvalidInputError(f"{_WHERE}: expected a mapping of cameras (cam0: ...)")
    names = cameras(chain)
    if not names:
        raise InvalidInputError(f"{_WHERE}: required field 'cam0' is missing (no camN entries)")
    if camera is None:
        if len(names) > 1:
            raise InvalidInputError(f"{_WHERE}: holds cameras {names}; name the one to read")
        camera = names[0]
    if camera not in chain:
        raise InvalidInputError(f"{_WHERE}: camera '{camera}' is not in the file (it has {names})")
    where = f"{_WHERE}, {camera}"
    cam = chain[camera]
    projection = require(cam, "camera_model", where)
    if projection != "pinhole":
        raise InvalidInputError(f"{where}: field 'camera_model' is {projection!r}; Vantage represents only 'pinhole'")
    fu, fv, pu, pv = as_vector(require(cam, "intrinsics", where), "intrinsics", where, sizes=(4,))
    model_name = require(cam, "distortion_model", where)
    if model_name == "radtan":
        coeffs = as_vector(require(cam, "distortion_coeffs", where), "distortion_coeffs", where, sizes=(4,))
    elif model_name == "none":
        if cam.get("distortion_coeffs"):
            raise InvalidInputError(f"{where}: field 'distortion_coeffs' must be empty for distortion_model 'none'")
        coeffs = np.zeros(4)
    else:
        raise InvalidInputError(
            f"{where}: field 'distortion_model' is {model_name!r}; Vantage represents 'radtan' and 'none' "
            "(equidistant and fov are different lens models)"
        )
    width, height = as_vector(require(cam, "resolution", where), "resolution", where, sizes=(2,))
    return CameraModel(
        fx=float(fu), fy=float(fv), cx=float(pu), cy=float(pv), dist=np.concatenate([coeffs, [0.0]]),
        dist_model="k1k2p1p2", image_size=(as_int(width, "resolution", where), as_int(height, "resolution", where)),
    )


def write(model: CameraModel, camera: str = "cam0", rostopic: str | None = None) -> str:
    """`model` as a one-camera Kalibr camchain (pinhole-radtan), with the image topic `rostopic`
    (default `/<camera>/image_raw`) that Kalibr's camera-IMU tools need to find the camera's images."""
    check_representable(model, (0, 1, 2, 3), "Kalibr radtan")
    check_no_skew(model, "Kalibr pinhole")
    entry = {
        "camera_model": "pinhole",
        "intrinsics": [model.fx, model.fy, model.cx, model.cy],
        "distortion_model": "radtan",
        "distortion_coeffs": [float(x) for x in model.dist[:4]],
        "resolution": [model.image_size[0], model.image_size[1]],
        "rostopic": rostopic or f"/{camera}/image_raw",
    }
    return _yaml.dumps({camera: entry})
