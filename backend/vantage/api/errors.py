"""The one place domain errors become HTTP responses: JSON `{detail, error}` with a 4xx."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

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


def install(app: FastAPI) -> None:
    app.add_exception_handler(VantageError, _handle)
