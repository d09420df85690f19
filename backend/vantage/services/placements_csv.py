"""The placements as CSV: numbers to their unit's resolution, times in ISO 8601, formula-like text defused."""

from __future__ import annotations

import csv
import io
from datetime import datetime
from typing import Any

from vantage.services.placements_columns import COLUMNS

CSV_COLUMNS = [c.name for c in COLUMNS]

#: Decimals a CSV number keeps, by the unit its column name ends in: a length to 0.001 mm (1 µm, finer than
#: any tracker Vantage reads), pixels to 0.0001 px, angles to 0.0001 deg. docs/interfaces.md states the rule.
CSV_DECIMALS = {"mm": 3, "px": 4, "deg": 4}


def csv_number(name: str, value: float) -> str:
    """`value` of column `name` (unit in its suffix: `_mm`, `_px`, `_deg`) written to its resolution
    (`CSV_DECIMALS`), fixed-point, without a negative zero; KeyError for a column of no known unit."""
    digits = CSV_DECIMALS[name.rsplit("_", 1)[-1]]
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def _csv_cell(name: str, value: object) -> object:
    # Numbers are formatted here and never pass spreadsheet_safe: "-1.250" is a number, not a formula.
    if isinstance(value, float):
        return csv_number(name, value)
    return value.isoformat() if isinstance(value, datetime) else spreadsheet_safe(value)


#: First characters that make a spreadsheet read a cell as a formula (or, for tab and CR, that a spreadsheet
#: strips before looking for one): `=HYPERLINK(…)`, `+cmd|…`, `-2+3`, `@SUM(…)`.
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def spreadsheet_safe(value: object) -> object:
    """A text cell that a spreadsheet would run as a formula, prefixed with `'` (OWASP's advice: shown as
    text, the `'` hidden by Excel, LibreOffice and Google Sheets); numbers, times and other text as they are."""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def placements_csv(rows: list[Any]) -> str:
    """`rows` (PlacementRow) as CSV with a header of COLUMNS' names; numbers to their unit's resolution
    (`csv_number`: mm to 0.001, px to 0.0001, deg to 0.0001); times in ISO 8601; text cells that
    start like a formula prefixed with `'` (`spreadsheet_safe`). Lines end in CRLF (RFC 4180), so a cell
    holding a CR or LF is quoted (with "\\n" alone Python's csv leaves a bare CR unquoted: a row split)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\r\n")
    writer.writerow(CSV_COLUMNS)
    for row in rows:
        writer.writerow(_csv_cell(name, getattr(row, name)) for name in CSV_COLUMNS)
    return out.getvalue()
