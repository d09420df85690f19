"""Reading and validating the small CSV tables users bring: locations (d, ΔY) and stop points (x, y, z).

Stdlib `csv` only, so the core stays numpy/scipy/cv2; the web import can call the same functions on an
uploaded file's text. Every error is an `InvalidInputError` whose one-line message names the source,
the line (the header is line 1) and what was expected, e.g.
``tracker.csv line 5 (stop '04'): y_mm 'abc' is not a number; expected mm``.

Tables:

* locations — columns ``location,d_cm,dY_mm`` (d: distance from the reference location in cm, as the
  paper prints it; ΔY in mm), or the paper's prediction tables (``location,reference_dY_mm,d_cm,...,
  measured_dY_mm``), whose reference location is not a row: it is added as ``REF`` at d = 0.
* points — columns ``stop,x_mm,y_mm,z_mm`` (camera-frame board centres or tracker readings), one row per
  stop, stop ids compared as text (``07`` and ``7`` differ).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from vantage.core.prediction import MM_PER_CM, LocationDeltaY
from vantage.errors import InvalidInputError

LOCATION_COLUMNS = ("location", "d_cm", "dY_mm")
PAPER_COLUMNS = ("location", "reference_dY_mm", "d_cm", "measured_dY_mm")
POINT_COLUMNS = ("stop", "x_mm", "y_mm", "z_mm")
#: Label given to the reference location of a paper-format table (its ΔY_r is a column, not a row).
PAPER_REFERENCE_LABEL = "REF"
#: Metre check: every |coordinate| below this (mm) …
METRE_ABS_LIMIT_MM = 10.0
#: … and every axis spanning less than this (mm) means the values look like metres, not mm.
METRE_SPREAD_LIMIT_MM = 5.0


def _read_rows(source: str | Path, text: str | None) -> tuple[str, list[str], list[tuple[int, dict[str, str]]]]:
    """(name, header, [(line number, row)]) from a path, or from `text` named `source`."""
    name = Path(source).name if text is None else str(source)
    if text is None:
        try:
            text = Path(source).read_text(encoding="utf-8-sig")
        except OSError as exc:
            raise InvalidInputError(f"{name}: cannot read the file ({exc.strerror})") from exc
        except UnicodeDecodeError as exc:
            raise InvalidInputError(f"{name}: not a UTF-8 text CSV file") from exc
    reader = csv.reader(io.StringIO(text.lstrip("\ufeff")))
    header: list[str] | None = None
    rows: list[tuple[int, dict[str, str]]] = []
    for cells in reader:
        line = reader.line_num
        if not cells or all(not c.strip() for c in cells):
            continue
        cells = [c.strip() for c in cells]
        if header is None:
            header = cells
            continue
        if len(cells) != len(header):
            raise InvalidInputError(
                f"{name} line {line}: {len(cells)} cells, the header has {len(header)} ({','.join(header)})"
            )
        rows.append((line, dict(zip(header, cells, strict=True))))
    if header is None:
        raise InvalidInputError(f"{name}: the file is empty; expected a header line")
    return name, header, rows


def _require(name: str, header: list[str], columns: tuple[str, ...]) -> None:
    missing = [c for c in columns if c not in header]
    if missing:
        raise InvalidInputError(
            f"{name} line 1: missing column(s) {', '.join(missing)}; expected {','.join(columns)}, "
            f"got {','.join(header)}"
        )


def _number(name: str, line: int, key: str, row: dict[str, str], column: str, unit: str) -> float:
    raw = row[column]
    where = f"{name} line {line}" + (f" ({key})" if key else "")
    try:
        value = float(raw)
    except ValueError:
        raise InvalidInputError(f"{where}: {column} {raw!r} is not a number; expected {unit}") from None
    if not math.isfinite(value):
        raise InvalidInputError(f"{where}: {column} is {raw!r}; expected a finite number of {unit}")
    return value


def read_locations(source: str | Path, text: str | None = None) -> list[LocationDeltaY]:
    """Locations (label, d in mm from the reference, ΔY in mm) from a locations CSV (module docstring).

    `source` is a path, or a display name when `text` holds the CSV. Labels must be unique and
    non-empty; d and ΔY finite numbers.
    """
    name, header, rows = _read_rows(source, text)
    paper = "dY_mm" not in header and all(c in header for c in PAPER_COLUMNS)
    _require(name, header, PAPER_COLUMNS if paper else LOCATION_COLUMNS)
    out: list[LocationDeltaY] = []
    seen: dict[str, int] = {}
    ref_value: tuple[int, float] | None = None
    for line, row in rows:
        label = row["location"]
        if not label:
            raise InvalidInputError(f"{name} line {line}: empty location label; expected e.g. LOC2")
        if label in seen:
            raise InvalidInputError(f"{name} line {line}: location {label!r} repeats line {seen[label]}")
        seen[label] = line
        key = f"location {label!r}"
        d_mm = _number(name, line, key, row, "d_cm", "cm") * MM_PER_CM
        delta_y = _number(name, line, key, row, "measured_dY_mm" if paper else "dY_mm", "mm")
        if paper:
            ref = _number(name, line, key, row, "reference_dY_mm", "mm")
            if ref_value is not None and ref != ref_value[1]:
                raise InvalidInputError(
                    f"{name} line {line}: reference_dY_mm {ref} differs from {ref_value[1]} on line "
                    f"{ref_value[0]}; expected one reference per table"
                )
            ref_value = (line, ref)
        out.append(LocationDeltaY(label, d_mm, delta_y))
    if not out:
        raise InvalidInputError(f"{name}: no data rows; expected one row per location")
    if paper and ref_value is not None:
        if PAPER_REFERENCE_LABEL in seen:
            raise InvalidInputError(f"{name}: a row is labelled {PAPER_REFERENCE_LABEL!r}, the name kept for the "
                                    "reference of a paper-format table")
        out.insert(0, LocationDeltaY(PAPER_REFERENCE_LABEL, 0.0, ref_value[1]))
    return out


@dataclass(frozen=True)
class StopPoints:
    """Points per stop from one table: `stops` (n,) ids, `points_mm` (n, 3) mm, `lines` (n,) file lines."""

    source: str
    stops: tuple[str, ...]
    points_mm: NDArray[np.float64]
    lines: tuple[int, ...]


def looks_like_metres(points_mm: NDArray[np.float64]) -> bool:
    """True when (n, 3) values meant as mm look like metres: all |v| < 10 and every axis spans < 5."""
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    if p.size == 0:
        return False
    spread = p.max(axis=0) - p.min(axis=0)
    return bool(np.all(np.abs(p) < METRE_ABS_LIMIT_MM) and np.all(spread < METRE_SPREAD_LIMIT_MM))


def check_stop(name: str, line: int, stop: str, seen: dict[str, int], expected: str) -> None:
    """Refuse an empty or repeated stop id at `line` of file `name` (naming the earlier line), else record it
    in `seen` (stop → line)."""
    if not stop:
        raise InvalidInputError(f"{name} line {line}: empty stop id; expected e.g. 01")
    if stop in seen:
        raise InvalidInputError(f"{name} line {line}: stop {stop!r} repeats line {seen[stop]}; expected {expected}")
    seen[stop] = line


def read_points(source: str | Path, text: str | None = None, *, check_metres: bool = True,
                strict_columns: bool = False) -> StopPoints:
    """Stop points (x, y, z in mm) from a ``stop,x_mm,y_mm,z_mm`` CSV.

    Raises `InvalidInputError` on a missing column, an empty or repeated stop id, text or NaN/inf in a
    coordinate, no rows, or (with `check_metres`) values that look like metres.
    """
    name, header, rows = _read_rows(source, text)
    _require(name, header, POINT_COLUMNS)
    extra = [c for c in header if c not in POINT_COLUMNS]
    if strict_columns and extra:
        raise InvalidInputError(f"{name} line 1: unexpected column(s) {', '.join(extra)}; expected exactly "
                                f"{','.join(POINT_COLUMNS)}")
    stops: list[str] = []
    pts: list[list[float]] = []
    lines: list[int] = []
    seen: dict[str, int] = {}
    for line, row in rows:
        stop = row["stop"]
        check_stop(name, line, stop, seen, "one row per stop")
        key = f"stop {stop!r}"
        pts.append([_number(name, line, key, row, c, "mm") for c in POINT_COLUMNS[1:]])
        stops.append(stop)
        lines.append(line)
    if not stops:
        raise InvalidInputError(f"{name}: no data rows; expected one row per stop")
    points = np.array(pts, dtype=np.float64)
    if check_metres and looks_like_metres(points):
        span = (points.max(axis=0) - points.min(axis=0)).max()
        raise InvalidInputError(
            f"{name}: every coordinate is below {METRE_ABS_LIMIT_MM:g} in magnitude and the stops span only "
            f"{span:.3g}; these look like metres, expected millimetres (multiply by 1000)"
        )
    return StopPoints(name, tuple(stops), points, tuple(lines))
