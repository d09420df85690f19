"""The HTML pieces of the report document (`services.report_document`): numbers as text, escaping, tables,
sections, and d (along the rail, stored in mm) in the unit the reader chose (mm or cm).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from html import escape
from typing import Any

from vantage.errors import InvalidInputError

D_UNITS = {"mm": 1.0, "cm": 10.0}  # d unit → mm per unit

#: The report as `build_report(...).model_dump(mode="json", by_alias=True)` gives it.
JSONObject = dict[str, Any]


def check_d_unit(d_unit: str) -> str:
    """`d_unit` if it is one Vantage shows d in ('mm' or 'cm'); InvalidInputError naming it otherwise."""
    if d_unit not in D_UNITS:
        raise InvalidInputError(f"unit for d must be one of {', '.join(D_UNITS)}, got {d_unit!r}")
    return d_unit



#: A length the analysis's sentences give in cm ("12.3 cm", "1.5 … 20.0 cm"): always a d along the rail.
_CM_IN_TEXT = re.compile(r"(?<![\w.])(-?\d+\.\d)((?: … )(-?\d+\.\d))? cm\b")


def d_prose(text: object, d_unit: str) -> str:
    """A sentence of the analysis (lengths along the rail written in cm, to 0.1 cm) with those lengths in
    `d_unit` ('mm': whole mm; 'cm': as written); 'mm per cm' (a slope f) and other units are left alone."""
    unit = check_d_unit(d_unit)
    if not isinstance(text, str) or unit == "cm":
        return "" if text is None else str(text)

    def to(cm: str) -> str:
        return num(float(cm) * 10.0 / D_UNITS[unit], 0)

    def convert(m: re.Match[str]) -> str:
        return f"{to(m.group(1))} … {to(m.group(3))} {unit}" if m.group(2) else f"{to(m.group(1))} {unit}"

    return _CM_IN_TEXT.sub(convert, text)


def num(value: Any, digits: int = 3, unit: str = "") -> str:
    """`value` with `digits` decimals (and ` unit`), "—" for a missing or non-finite number; never "-0.000"."""
    if value is None or isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return "—"
    text = f"{value:.{digits}f}"
    if text.startswith("-") and float(text) == 0:
        text = text[1:]
    return f"{text} {unit}" if unit else text


def esc(value: Any) -> str:
    """`value` as text, HTML-escaped."""
    return escape(str(value))


def table(head: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "", caption: str = "") -> str:
    """A table; cells are HTML already escaped by the caller."""
    cap = f"<caption>{caption}</caption>" if caption else ""
    return (f'<table class="data {cls}">{cap}<thead><tr>' + "".join(f"<th>{h}</th>" for h in head)
            + "</tr></thead><tbody>" + "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>"
                                               for r in rows) + "</tbody></table>")


def section(sid: str, title: str, body: str) -> str:
    """A document section `sid` titled `title` (escaped) around `body` (HTML)."""
    return f'<section id="{sid}"><h2>{esc(title)}</h2>{body}</section>'


class Units:
    """d in the chosen unit (from mm), with the digits that unit is shown with."""

    def __init__(self, d_unit: str) -> None:
        self.name = check_d_unit(d_unit)
        self.per = D_UNITS[d_unit]
        self.digits = 0 if d_unit == "mm" else 1

    def dv(self, mm: float | None) -> float | None:
        return None if mm is None else mm / self.per

    def d(self, mm: float | None, unit: bool = False) -> str:
        return num(self.dv(mm), self.digits, self.name if unit else "")
