"""Point arrays stored as binary: N×2 pixel coordinates as little-endian float64 bytes.

A view's detected corners and reprojection residuals are the bulk of a session's rows (2 × cols·rows floats
per view). As JSON text every read parsed each float and built a Python list per point; as raw float64 the
store reads them with one `np.frombuffer`, on SQLite (BLOB) and PostgreSQL (BYTEA) alike, and NaN and ±inf
survive bit for bit (JSON text kept them on SQLite only as the non-standard tokens `NaN`/`Infinity`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import Dialect, LargeBinary, TypeDecorator

#: Byte order and width of every stored coordinate (the same bytes on every platform).
POINT_DTYPE = np.dtype("<f8")


def points_to_blob(points: Any) -> bytes:
    """(N, 2) points (a nested list or an array, any float dtype) → N·16 bytes of little-endian float64.

    Raises ValueError for anything that is not N×2 (an empty sequence is N = 0)."""
    a = np.asarray(points, dtype=POINT_DTYPE)
    if a.size == 0:
        return b""
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"a point array must be N×2, got shape {a.shape}")
    return np.ascontiguousarray(a).tobytes()


def points_from_blob(blob: bytes | memoryview) -> NDArray[np.float64]:
    """The (N, 2) float64 array of `points_to_blob`'s bytes (a read-only view of them, no copy)."""
    return np.frombuffer(blob, dtype=POINT_DTYPE).reshape(-1, 2)


class PointArray(TypeDecorator[list[Any]]):
    """An N×2 array of floats in a binary column; Python side a list of [x, y] lists, as the JSON column was.

    Assign a nested list or an array; read back nested lists (float64 exact). Readers that want numpy
    select the raw bytes instead (`type_coerce(View.corners_px, LargeBinary)`) and call `points_from_blob`.
    """

    impl = LargeBinary
    cache_ok = True

    def process_bind_param(self, value: Any, dialect: Dialect) -> bytes | None:
        return None if value is None else points_to_blob(value)

    def process_result_value(self, value: Any, dialect: Dialect) -> list[Any] | None:
        return None if value is None else points_from_blob(value).tolist()

    def compare_values(self, x: Any, y: Any) -> bool:
        """Equal when the stored bytes would be (the ORM asks on assignment; `==` of arrays is element-wise)."""
        if x is None or y is None:
            return x is y
        return points_to_blob(x) == points_to_blob(y)
