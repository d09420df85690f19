"""Errors on pages answer as pages: the site's layout naming the problem, with the same 4xx status.

A request is a page request when its path is not the API's (README "HTTP API": /api/…, /openapi.json) and the
client asks for HTML (a browser following a link or submitting a form sends ``Accept: text/html``). Scripts and
the API keep the JSON errors of `vantage.api.errors` (and FastAPI's own), which these handlers fall back to.

The placements page is answered with its own form again, the user's input kept, and the message beside the
field it concerns (found from the validation error's location, or from the field name the domain error's
message starts with: ``"board filter '11 by 8': …"``, ``"date_from: …"``).
"""

from __future__ import annotations

import inspect
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, Response
from fastapi.templating import Jinja2Templates
from starlette.exceptions import HTTPException as StarletteHTTPException

from vantage import __version__
from vantage.api.errors import status_for
from vantage.api.security import API_PREFIXES
from vantage.errors import VantageError

Handler = Callable[[Request, Any], Response | Awaitable[Response]]
#: Query fields of the placements form, in the order the form shows them.
PLACEMENT_FIELDS = ("camera", "board", "date_from", "date_to", "max_error_mm", "min_abs_delta_y_mm",
                    "max_abs_delta_y_mm", "q", "sort", "desc", "page")
TITLES = {400: "Bad request", 401: "Unauthorized", 403: "Forbidden", 404: "Not found", 405: "Method not allowed",
          409: "Conflict", 413: "Too large", 422: "Cannot use this input"}


def wants_page(request: Request) -> bool:
    return not request.url.path.startswith(API_PREFIXES) and "text/html" in request.headers.get("accept", "")


def _validation_messages(exc: RequestValidationError) -> list[tuple[str | None, str]]:
    """(query or path field, sentence) per error of a request FastAPI could not parse."""
    out = []
    for error in exc.errors():
        loc = [str(x) for x in error.get("loc", ())]
        name = loc[-1] if len(loc) >= 2 else None
        given = error.get("input")
        shown = f" (got {given!r})" if isinstance(given, str | int | float) else ""
        out.append((name, f"{name or 'request'}: {error.get('msg', 'invalid')}{shown}"))
    return out


def _field_of(message: str) -> str | None:
    """The placements field a domain error's message is about: the field name it starts with."""
    head = message.split(":", 1)[0].split()
    return next((name for name in PLACEMENT_FIELDS if head and head[0] == name), None)


def _render(request: Request, template: str, status_code: int, **context: object) -> HTMLResponse:
    templates: Jinja2Templates = request.app.state.templates
    return templates.TemplateResponse(request, template, {"version": __version__, **context},
                                     status_code=status_code)


def _placements_form(request: Request, status: int, messages: list[tuple[str | None, str]]) -> HTMLResponse:
    from vantage.services.placements import COLUMNS, SORT_KEYS

    params = dict(request.query_params)
    errors = {name: text for name, text in messages if name in PLACEMENT_FIELDS}
    general = [text for name, text in messages if name not in PLACEMENT_FIELDS]
    return _render(request, "placements.html", status, rows=[], total=0, page=1, page_size=1, pages=1, flt=None,
                   sort=params.get("sort", "date"), desc=params.get("desc", "true") != "false", sort_keys=SORT_KEYS,
                   columns=COLUMNS, query=request.url.query, params=params, errors=errors, form_errors=general)


def error_page(request: Request, status: int, messages: list[tuple[str | None, str]]) -> HTMLResponse:
    """The HTML answer to a failed page request: the placements form again, or the error page."""
    if request.url.path == request.app.url_path_for("placements_page") and status == 422:
        return _placements_form(request, status, messages)
    return _render(request, "error.html", status, status=status, title=TITLES.get(status, "Error"),
                   messages=[text for _, text in messages], path=request.url.path,
                   query=request.url.query)


async def _respond(handler: Handler, request: Request, exc: Exception) -> Response:
    """What an installed handler answers (Starlette allows plain and async ones)."""
    out = handler(request, exc)
    return await out if inspect.isawaitable(out) else out


def install(app: FastAPI) -> None:
    """Wrap the JSON handlers installed so far (vantage.api.errors, FastAPI's) with the page variant."""
    json_domain: Handler = app.exception_handlers[VantageError]
    json_validation: Handler = app.exception_handlers[RequestValidationError]
    json_http: Handler = app.exception_handlers[StarletteHTTPException]

    async def domain(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, VantageError)
        if not wants_page(request):
            return await _respond(json_domain, request, exc)
        message = str(exc)
        return error_page(request, status_for(exc), [(_field_of(message), message)])

    async def validation(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, RequestValidationError)
        if not wants_page(request):
            return await _respond(json_validation, request, exc)
        return error_page(request, 422, _validation_messages(exc))

    async def http(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, StarletteHTTPException)
        if not wants_page(request) or exc.status_code < 400:
            return await _respond(json_http, request, exc)
        detail = exc.detail if exc.status_code != 404 or exc.detail != "Not Found" else (
            f"there is no page at {request.url.path}")
        response = error_page(request, exc.status_code, [(None, str(detail))])
        for name, value in (exc.headers or {}).items():
            response.headers[name] = value
        return response

    app.add_exception_handler(VantageError, domain)
    app.add_exception_handler(RequestValidationError, validation)
    app.add_exception_handler(StarletteHTTPException, http)
