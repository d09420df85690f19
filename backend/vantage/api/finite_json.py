"""JSON that every reader parses: NaN and ±Infinity become null.

Python's `json` writes `NaN` and `Infinity`, which are not JSON: a browser's `JSON.parse` (the session
page's embedded report) and most other readers refuse the whole document. Input never holds them (every
reader of numbers refuses non-finite values), but a derived figure can be undefined (a slope over no
distance); it is sent as null, "no value", which the pages already show as "—".
"""

from __future__ import annotations

import json
import math
from typing import Any

from fastapi.responses import JSONResponse


def finite(data: Any) -> Any:
    """`data` with every non-finite float (at any depth of dicts, lists and tuples) replaced by None."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: finite(value) for key, value in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite(value) for value in data]
    return data


def dumps(data: Any, **kwargs: Any) -> str:
    """`json.dumps(data)` that never writes NaN or Infinity (the common, all-finite case costs one pass)."""
    try:
        return json.dumps(data, allow_nan=False, **kwargs)
    except ValueError:
        return json.dumps(finite(data), allow_nan=False, **kwargs)


class FiniteJSONResponse(JSONResponse):
    """The app's default response: Starlette's JSONResponse refuses NaN with a ValueError (a 500); this
    sends null for it instead."""

    def render(self, content: Any) -> bytes:
        try:
            return super().render(content)
        except UnicodeEncodeError:  # a lone surrogate (echoed input): \\ud800 escapes are valid JSON
            return json.dumps(finite(content), allow_nan=False, ensure_ascii=True, separators=(",", ":")).encode()
        except ValueError:
            try:
                return super().render(finite(content))
            except UnicodeEncodeError:
                return json.dumps(finite(content), allow_nan=False, ensure_ascii=True,
                                  separators=(",", ":")).encode()
