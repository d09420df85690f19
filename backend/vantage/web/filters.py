"""Jinja2 filters: numbers with units, never a bare None."""

from __future__ import annotations

import math
from numbers import Real

from fastapi.templating import Jinja2Templates

from vantage.services.report_document import D_UNITS, check_d_unit
from vantage.services.report_html import d_prose  # the report document's own, so page and document agree

#: Decimals d is shown with in each unit (as the report document: whole mm, 0.1 cm).
D_DIGITS = {"mm": 0, "cm": 1}


def num(value: object, digits: int = 2, unit: str = "") -> str:
    """`value` with `digits` decimals and its unit; "—" for anything that is not a finite number (None, a
    field a result does not have — Jinja's Undefined —, text, NaN, inf)."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        return "—"
    text = f"{value:.{digits}f}"
    return f"{text} {unit}".rstrip() if unit else text


def d_length(value_mm: object, d_unit: str, with_unit: bool = False) -> str:
    """A distance along the rail `value_mm` (mm) in the page's unit `d_unit` ('mm' or 'cm'), as `num`."""
    unit = check_d_unit(d_unit)
    value = value_mm / D_UNITS[unit] if isinstance(value_mm, Real) and not isinstance(value_mm, bool) else None
    return num(value, D_DIGITS[unit], unit if with_unit else "")


def install(templates: Jinja2Templates) -> None:
    templates.env.filters["num"] = num
    templates.env.filters["d"] = d_length
    templates.env.filters["d_prose"] = d_prose
