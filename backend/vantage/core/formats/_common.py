"""Helpers every format module shares: length units, field access that names what is missing,
and the check that a model's distortion fits what a format can carry.

Nothing here guesses: a missing field or a value of the wrong kind raises `InvalidInputError`
naming the field and the file format.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.camera_model import DIST_FREE, CameraModel, DistortionModel
from vantage.errors import InvalidInputError, quoted

#: Millimetres per unit of length that files may use for translations and square sizes.
MM_PER_UNIT: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
#: Lengths are millimetres unless the caller says otherwise (README "Conventions": mm everywhere).
DEFAULT_LENGTH_UNIT = "mm"

_OPENCV_NAMES = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")


def mm_per_unit(unit: str) -> float:
    """Millimetres in one `unit` ("mm", "cm" or "m")."""
    try:
        return MM_PER_UNIT[unit]
    except KeyError:
        raise InvalidInputError(f"length unit {unit!r} is not one of {sorted(MM_PER_UNIT)}") from None


def require(mapping: Mapping[str, Any], key: str, where: str) -> Any:
    """`mapping[key]`, or an error naming the missing field and where it was expected."""
    if not isinstance(mapping, Mapping):
        raise InvalidInputError(f"{where}: expected a mapping of fields, got {type(mapping).__name__}")
    if key not in mapping or mapping[key] is None:
        raise InvalidInputError(f"{where}: required field '{key}' is missing")
    return mapping[key]


def as_float(value: Any, field: str, where: str) -> float:
    """A finite float from a number (not a bool), or an error naming `field`."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInputError(f"{where}: field '{field}' must be a number, got {quoted(value)}")
    out = float(value)
    if not np.isfinite(out):
        raise InvalidInputError(f"{where}: field '{field}' must be finite, got {out}")
    return out


def as_int(value: Any, field: str, where: str) -> int:
    """An integer (floats with an integral value pass), or an error naming `field`."""
    number = as_float(value, field, where)
    if number != int(number):
        raise InvalidInputError(f"{where}: field '{field}' must be an integer, got {quoted(value)}")
    return int(number)


def as_vector(value: Any, field: str, where: str, sizes: Sequence[int] | None = None) -> NDArray[np.float64]:
    """A flat float vector from a list of numbers; `sizes` lists the accepted lengths."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]  # MATLAB's jsonencode writes a 1×1 array as a bare number
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise InvalidInputError(f"{where}: field '{field}' must be a list of numbers, got {quoted(value)}")
    try:
        vec = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{where}: field '{field}' must be a list of numbers, got {quoted(value)}") from None
    vec = vec.ravel()
    if sizes is not None and vec.size not in sizes:
        expected = " or ".join(str(s) for s in sizes)
        raise InvalidInputError(f"{where}: field '{field}' has {vec.size} values, expected {expected}")
    if not np.all(np.isfinite(vec)):
        raise InvalidInputError(f"{where}: field '{field}' contains NaN or inf")
    return vec


def as_matrix(value: Any, field: str, where: str, cols: int) -> NDArray[np.float64]:
    """An (n, cols) float matrix from a list of rows, or from one flat row of `cols` values."""
    if isinstance(value, (list, tuple)) and len(value) == 0:
        return np.zeros((0, cols))
    try:
        mat = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{where}: field '{field}' must be rows of {cols} numbers") from None
    if mat.ndim == 1 and mat.size == cols:
        mat = mat.reshape(1, cols)  # one view: MATLAB's jsonencode writes a 1×3 matrix as a flat list
    if mat.ndim != 2 or mat.shape[1] != cols:
        raise InvalidInputError(
            f"{where}: field '{field}' must be rows of {cols} numbers, got shape {list(mat.shape)}"
        )
    if not np.all(np.isfinite(mat)):
        raise InvalidInputError(f"{where}: field '{field}' contains NaN or inf")
    return mat


def model_for_coefficients(dist: NDArray[np.float64], where: str, field: str) -> DistortionModel:
    """The Vantage model that carries every coefficient of an OpenCV-order vector of 4, 5 or 8.

    Formats that do not record which coefficients were estimated get the full model of their
    vector length: 4 → k1k2p1p2, 5 → k1k2p1p2k3, 8 → rational.
    """
    by_length: dict[int, DistortionModel] = {4: "k1k2p1p2", 5: "k1k2p1p2k3", 8: "rational"}
    if dist.size not in by_length:
        raise InvalidInputError(
            f"{where}: field '{field}' has {dist.size} coefficients; Vantage represents 4, 5 or 8 "
            "(k1 k2 p1 p2 [k3 [k4 k5 k6]]); thin-prism and tilt terms are not supported"
        )
    return by_length[dist.size]


def check_representable(model: CameraModel, carried: Sequence[int], fmt: str) -> None:
    """Raise unless every non-zero distortion coefficient of `model` is among the `carried` indices
    (OpenCV order) of format `fmt`, so that a writer never drops a coefficient silently."""
    dropped = [i for i, c in enumerate(model.dist) if c != 0.0 and i not in carried]
    if dropped:
        names = ", ".join(f"{_OPENCV_NAMES[i]}={model.dist[i]:.6g}" for i in dropped)
        raise InvalidInputError(
            f"{fmt} cannot carry distortion coefficient(s) {names} of model {model.dist_model}; "
            f"it carries only {' '.join(_OPENCV_NAMES[i] for i in carried)}"
        )


def check_no_skew(model: CameraModel, fmt: str) -> None:
    """Raise if `model` has a non-zero skew and format `fmt` has no field for it."""
    if model.skew != 0.0:
        raise InvalidInputError(f"{fmt} has no skew parameter; the model's skew is {model.skew:.6g} px")


def free_coefficients(model: DistortionModel) -> tuple[int, ...]:
    """Indices (OpenCV order) that `model` leaves free."""
    return DIST_FREE[model]
