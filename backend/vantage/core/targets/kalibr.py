"""Kalibr's target file (`target.yaml`) read into a Vantage target.

Kalibr states lengths in metres; Vantage targets hold mm. The three target types Kalibr's calibrators take:

* ``aprilgrid``: tagCols, tagRows, tagSize (m, the tag's black border), tagSpacing (gap / tag side) →
  `AprilGrid`; the tag family is Kalibr's tag36h11 (`tagFamily`, when given, must name one Vantage knows).
* ``checkerboard``: targetCols, targetRows (inner corners), rowSpacingMeters, colSpacingMeters → `Board`
  (a chessboard's squares are square in Vantage: different row and column spacings are refused).
* ``circlegrid``: targetCols, targetRows, spacingMeters, asymmetricGrid → `CircleGrid`.
"""

from __future__ import annotations

from typing import Any

from vantage.core.board import Board
from vantage.core.formats import _yaml
from vantage.core.targets.types import AprilGrid, CircleGrid
from vantage.errors import InvalidInputError, quoted

KALIBR_TYPES = ("aprilgrid", "checkerboard", "circlegrid")
_FIELDS = {"aprilgrid": ("tagCols", "tagRows", "tagSize", "tagSpacing"),
           "checkerboard": ("targetCols", "targetRows", "rowSpacingMeters", "colSpacingMeters"),
           "circlegrid": ("targetCols", "targetRows", "spacingMeters")}
_OPTIONAL = {"aprilgrid": ("tagFamily", "codeOffset"), "checkerboard": (), "circlegrid": ("asymmetricGrid",)}


def _number(data: dict[str, Any], key: str, where: str, *, integer: bool = False) -> float:
    value = data[key]
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok or not value > 0:
        kind = "a positive whole number" if integer else "a positive number"
        raise InvalidInputError(f"{where}: {key} must be {kind}, got {quoted(value)}")
    return float(value)


def read_target(text: str, where: str = "target.yaml") -> Board:
    """The target of a Kalibr target file's text; errors name the file, the field and what was found."""
    data = _yaml.loads(text, where)
    if not isinstance(data, dict):
        raise InvalidInputError(f"{where}: expected a mapping of Kalibr target fields, got {type(data).__name__}")
    kind = data.get("target_type")
    if kind not in KALIBR_TYPES:
        raise InvalidInputError(f"{where}: target_type must be one of {', '.join(KALIBR_TYPES)}, got {quoted(kind)}")
    missing = [k for k in _FIELDS[kind] if k not in data]
    if missing:
        raise InvalidInputError(f"{where}: a {kind} target needs {', '.join(missing)} (missing)")
    unknown = sorted(set(data) - {"target_type", *_FIELDS[kind], *_OPTIONAL[kind]})
    if unknown:
        raise InvalidInputError(f"{where}: unknown field(s) {', '.join(map(str, unknown))} for a {kind} target")
    if kind == "aprilgrid":
        family = str(data.get("tagFamily", "tag36h11"))
        if data.get("codeOffset", 0) not in (0, None):
            raise InvalidInputError(f"{where}: codeOffset {quoted(data['codeOffset'])}: only grids whose tags "
                                    "start at id 0 are supported")
        return AprilGrid.of(int(_number(data, "tagCols", where, integer=True)),
                            int(_number(data, "tagRows", where, integer=True)),
                            1000.0 * _number(data, "tagSize", where), _number(data, "tagSpacing", where), family)
    cols = int(_number(data, "targetCols", where, integer=True))
    rows = int(_number(data, "targetRows", where, integer=True))
    if kind == "checkerboard":
        row_m, col_m = _number(data, "rowSpacingMeters", where), _number(data, "colSpacingMeters", where)
        if abs(row_m - col_m) > 1e-9 * max(row_m, col_m):
            raise InvalidInputError(f"{where}: rowSpacingMeters {row_m:g} and colSpacingMeters {col_m:g} differ; "
                                    "a Vantage chessboard has square squares")
        return Board(cols=cols, rows=rows, square_mm=1000.0 * col_m)
    asym = data.get("asymmetricGrid", False)
    if not isinstance(asym, bool):
        raise InvalidInputError(f"{where}: asymmetricGrid must be true or false, got {quoted(asym)}")
    return CircleGrid.of(cols, rows, 1000.0 * _number(data, "spacingMeters", where), asym)
