"""The one place domain errors become HTTP responses: JSON `{detail, error}` with a 4xx."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError

from vantage.api.finite_json import finite
from vantage.api.upload import PayloadTooLargeError
from vantage.errors import (
    MAX_QUOTED_CHARS,
    CalibrationError,
    ConflictError,
    DegenerateGeometryError,
    InvalidInputError,
    NotFoundError,
    VantageError,
    quoted,
)

_STATUS: list[tuple[type[VantageError], int]] = [
    (PayloadTooLargeError, 413),
    (NotFoundError, 404),
    (ConflictError, 409),
    (DegenerateGeometryError, 422),
    (InvalidInputError, 422),
    (CalibrationError, 422),
    (VantageError, 400),
]


def status_for(error: VantageError) -> int:
    return next(code for cls, code in _STATUS if isinstance(error, cls))


async def _handle(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, VantageError)
    body: dict[str, object] = {"detail": str(exc), "error": type(exc).__name__}
    if isinstance(exc, DegenerateGeometryError) and exc.singular_values:
        body["singular_values"] = list(exc.singular_values)
    return JSONResponse(body, status_code=status_for(exc))


async def _handle_data_error(_request: Request, exc: Exception) -> JSONResponse:
    """A value the database cannot store or compare (PostgreSQL refuses NUL bytes in text, for one): the
    request's fault, so a 422 naming the database's reason, not a 500."""
    assert isinstance(exc, DataError)
    reason = str(getattr(exc, "orig", exc)).splitlines()[0]
    return JSONResponse({"detail": f"the database cannot take a value of this request: {reason}",
                         "error": "InvalidInputError"}, status_code=422)


def _short_input(value: Any) -> Any:
    """A request value echoed in a validation error: as it was when short, else its abbreviated repr."""
    if value is None or (isinstance(value, (bool, int, float)) and len(repr(value)) <= 40):
        return value
    if isinstance(value, str) and len(value) <= MAX_QUOTED_CHARS:
        return value
    shown = quoted(value)
    return value if shown == repr(value) and len(shown) <= MAX_QUOTED_CHARS else shown


async def _handle_validation(_request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422 for a malformed request (its list of field errors), with every echoed input cut to a few
    hundred characters: the default answer would quote a 50 MB field back whole."""
    assert isinstance(exc, RequestValidationError)
    errors = [{**e, "input": _short_input(e["input"])} if "input" in e else e for e in exc.errors()]
    return JSONResponse({"detail": finite(jsonable_encoder(errors))}, status_code=422)


def install(app: FastAPI) -> None:
    app.add_exception_handler(VantageError, _handle)
    app.add_exception_handler(RequestValidationError, _handle_validation)
    app.add_exception_handler(DataError, _handle_data_error)
