"""The one place domain errors become HTTP responses: JSON `{detail, error}` with a 4xx."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError

from vantage.api.upload import PayloadTooLargeError
from vantage.errors import (
    CalibrationError,
    ConflictError,
    DegenerateGeometryError,
    InvalidInputError,
    NotFoundError,
    VantageError,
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


def install(app: FastAPI) -> None:
    app.add_exception_handler(VantageError, _handle)
    app.add_exception_handler(DataError, _handle_data_error)
