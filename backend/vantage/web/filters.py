"""Jinja2 filters: numbers with units, never a bare None."""

from __future__ import annotations

import math

from fastapi.templating import Jinja2Templates


def num(value: float | None, digits: int = 2, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    text = f"{value:.{digits}f}"
    return f"{text} {unit}".rstrip() if unit else text


def install(templates: Jinja2Templates) -> None:
    templates.env.filters["num"] = num
