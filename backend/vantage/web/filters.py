"""Jinja2 filters: numbers with units, never a bare None."""

from __future__ import annotations

import math
from numbers import Real

from fastapi.templating import Jinja2Templates


def num(value: object, digits: int = 2, unit: str = "") -> str:
    """`value` with `digits` decimals and its unit; "—" for anything that is not a finite number (None, a
    field a result does not have — Jinja's Undefined —, text, NaN, inf)."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(float(value)):
        return "—"
    text = f"{value:.{digits}f}"
    return f"{text} {unit}".rstrip() if unit else text


def install(templates: Jinja2Templates) -> None:
    templates.env.filters["num"] = num
