"""The one place domain errors become HTTP responses: JSON `{detail, error}` with a 4xx."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, IntegrityError, OperationalError, StatementError
from starlette.exceptions import HTTPException as StarletteHTTPException

from vantage.api.finite_json import FiniteJSONResponse, finite
from vantage.api.upload import PayloadTooLargeError
from vantage.errors import (
    MAX_QUOTED_CHARS,
    CalibrationError,
    ConflictError,
    DegenerateGeometryError,
    InvalidInputError,
    NotFoundError,
    UnavailableError,
    VantageError,
    quoted,
)
from vantage.faults import fault_of
from vantage.store.models import ACTIVE_JOB_INDEX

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
    if isinstance(error, UnavailableError):
        return 507 if error.insufficient_storage else 503
    return next(code for cls, code in _STATUS if isinstance(error, cls))


def headers_for(error: VantageError) -> dict[str, str]:
    """`Retry-After` (seconds) for an error the client may retry."""
    return {"Retry-After": str(error.retry_after_s)} if isinstance(error, UnavailableError) else {}


async def _handle(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, VantageError)
    body: dict[str, object] = {"detail": str(exc), "error": type(exc).__name__}
    if isinstance(exc, DegenerateGeometryError) and exc.singular_values:
        body["singular_values"] = list(exc.singular_values)
    return FiniteJSONResponse(body, status_code=status_for(exc), headers=headers_for(exc))


def _unicode_error(exc: BaseException) -> UnicodeError | None:
    seen = 0
    current: BaseException | None = exc
    while current is not None and seen < 10:
        if isinstance(current, UnicodeError):
            return current
        current = getattr(current, "orig", None) or current.__cause__ or current.__context__
        seen += 1
    return None


async def _handle_fault(request: Request, exc: Exception) -> JSONResponse:
    """A full disk, a locked database, a read-only data folder: 507/503 with a sentence and Retry-After. Text
    that cannot be stored (a lone surrogate such as "\\ud800": no UTF-8 for it): a 422. Anything else is a
    bug and stays a 500."""
    fault = fault_of(exc)
    if fault is not None:
        return await _handle(request, fault)
    bad_text = _unicode_error(exc)
    reason = str(getattr(bad_text, "reason", ""))
    if bad_text is not None and "surrogate" in reason:
        text = str(getattr(bad_text, "object", ""))[int(getattr(bad_text, "start", 0)):][:8]
        return FiniteJSONResponse({"detail": f"a text value of this request cannot be stored: {reason} "
                                   f"({quoted(text)}); send valid Unicode (no lone surrogates such as \\ud800)",
                                   "error": "InvalidInputError"}, status_code=422)
    raise exc


async def _handle_integrity(request: Request, exc: Exception) -> JSONResponse:
    """A second queued or running job of one session, stopped by the database's unique partial index (two
    requests that passed the active-job check in the same instant): 409, as the check itself answers."""
    reason = str(getattr(exc, "orig", exc))
    if ACTIVE_JOB_INDEX in reason or "UNIQUE constraint failed: job.session_id" in reason:
        return await _handle(request, ConflictError(
            "another job of this session was started at the same instant and is queued or running; wait for it "
            "to finish"))
    raise exc


async def _handle_data_error(_request: Request, exc: Exception) -> JSONResponse:
    """A value the database cannot store or compare (PostgreSQL refuses NUL bytes in text, for one): the
    request's fault, so a 422 naming the database's reason, not a 500."""
    assert isinstance(exc, DataError)
    reason = str(getattr(exc, "orig", exc)).splitlines()[0]
    return FiniteJSONResponse({"detail": f"the database cannot take a value of this request: {reason}",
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
    return FiniteJSONResponse({"detail": finite(jsonable_encoder(errors))}, status_code=422)


#: FastAPI's answer to a body it cannot decode at all (not UTF-8, so not JSON): a 400 no route documents.
_UNPARSED_BODY = "There was an error parsing the body"


async def _handle_http(request: Request, exc: Exception) -> Any:
    """Starlette's HTTP errors as they are, except a JSON body that is not even text: the same 422 as any
    other malformed body, with a sentence saying what was wrong."""
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 400 and exc.detail == _UNPARSED_BODY:
        return FiniteJSONResponse({"detail": "the request body cannot be read as JSON: it is not UTF-8 text",
                                   "error": "InvalidInputError"}, status_code=422)
    return await http_exception_handler(request, exc)


def install(app: FastAPI) -> None:
    app.add_exception_handler(StarletteHTTPException, _handle_http)
    app.add_exception_handler(VantageError, _handle)
    app.add_exception_handler(RequestValidationError, _handle_validation)
    app.add_exception_handler(DataError, _handle_data_error)
    app.add_exception_handler(IntegrityError, _handle_integrity)
    for kind in (OSError, OperationalError, StatementError, UnicodeError):
        app.add_exception_handler(kind, _handle_fault)
