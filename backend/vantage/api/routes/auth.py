"""The login form that gives a browser its session cookie when VANTAGE_TOKEN is set (see api/security.py)."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Form, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates

from vantage import __version__
from vantage.api import security

router = APIRouter(include_in_schema=False)
#: A wrong token costs this long, so guessing online is slow (the token itself must be long and random).
FAILED_LOGIN_DELAY_S = 0.5


def _token(request: Request) -> str | None:
    return security.token_of(request.app.state.settings)


def _login_page(request: Request, next_path: str, error: str | None = None, status_code: int = 200) -> HTMLResponse:
    templates: Jinja2Templates = request.app.state.templates
    return templates.TemplateResponse(
        request, "login.html", {"version": __version__, "next": next_path, "error": error}, status_code=status_code)


def _cross_origin(request: Request) -> bool:
    """A form post from another site (a browser always sends Origin on POST): refused, so no other site can
    log a browser in or out of this one."""
    has_source = "origin" in request.headers or "referer" in request.headers
    return has_source and not security.same_origin(request.headers, request.url.scheme)


@router.get("/login", response_class=HTMLResponse, name="login_page")
def login_page(request: Request, next: Annotated[str | None, Query()] = None) -> Response:
    if _token(request) is None:
        return RedirectResponse(security.safe_next(next), status_code=303)
    return _login_page(request, security.safe_next(next))


@router.post("/login", name="login")
async def login(request: Request, token: Annotated[str, Form()] = "",
                next: Annotated[str, Form()] = "/") -> Response:
    expected = _token(request)
    target = security.safe_next(next)
    if expected is None:
        return RedirectResponse(target, status_code=303)
    if _cross_origin(request):
        return JSONResponse({"detail": "login from another origin refused", "error": "CsrfError"}, status_code=403)
    if not security.tokens_match(token, expected):
        await asyncio.sleep(FAILED_LOGIN_DELAY_S)
        return _login_page(request, target, "That is not this server's token.", status_code=401)
    response = RedirectResponse(target, status_code=303)
    response.set_cookie(security.COOKIE_NAME, security.make_session_cookie(expected),
                        max_age=security.SESSION_MAX_AGE_S, path="/", httponly=True, samesite="strict",
                        secure=request.url.scheme == "https")
    return response


@router.post("/logout", name="logout")
def logout(request: Request) -> Response:
    if _cross_origin(request):
        return JSONResponse({"detail": "logout from another origin refused", "error": "CsrfError"}, status_code=403)
    response = RedirectResponse(request.app.url_path_for("login_page"), status_code=303)
    response.delete_cookie(security.COOKIE_NAME, path="/", httponly=True, samesite="strict")
    return response
