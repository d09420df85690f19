"""Who may use the server and CSRF protection (the security headers on every response: `security_headers`).

Access (README "Access and security"):

- No ``VANTAGE_TOKEN``: anyone who can reach the port may use everything, so `vantage serve` binds to a
  non-loopback address only when a token is set (`check_bind`).
- ``VANTAGE_TOKEN`` set: every request needs it, except ``OPEN_PATHS`` (the health check, the login page)
  and ``/static/`` (the pages' own CSS and JS, which hold no data). Scripts send
  ``Authorization: Bearer <token>``; browsers log in once at ``/login`` and then carry a session cookie
  ``<issued unix time>.<HMAC-SHA256(token, issued time)>`` (HttpOnly, SameSite=Strict, valid
  ``SESSION_MAX_AGE_S``). Changing the token ends every session. Tokens and signatures are compared
  with `hmac.compare_digest`. Unauthenticated page requests are redirected to the login page; API
  requests get 401 JSON ``{detail, error}``.
- CSRF: a cookie rides along with any request the browser makes, so a cookie-authenticated request that
  changes state (not GET/HEAD/OPTIONS) must also carry ``X-Requested-With: vantage`` (a page on another
  origin cannot add it without a CORS preflight, which Vantage never grants) and an ``Origin`` — or,
  lacking one, a ``Referer`` — naming this server's host and port. A bearer token is never sent by the
  browser on its own, so bearer requests need neither.
- Host check without a token (DNS rebinding: a page of ``evil.example`` whose name the attacker then points
  at 127.0.0.1 is same-origin with this server in the browser, but its requests carry ``Host:
  evil.example``): a request is answered only when its ``Host`` names the address the server is bound to,
  127.0.0.1, localhost or [::1], on the server's port, or an entry of ``VANTAGE_ALLOWED_HOSTS``
  (`host_allowed`); any other gets 421. With a token the token is the guard, and URLs the pages build
  (`own_url`) use the Host only when it passes the same check.
- The same rule without a token: with no authentication at all, any page the user opens could post to
  the server (a ``no-cors`` fetch of a form is a "simple request" the browser sends without asking), so
  a state-changing request is refused when its ``Origin``/``Referer`` names another origin, and needs
  ``X-Requested-With: vantage`` or a same-origin ``Origin``/``Referer`` (`cross_origin_refusal`).
  Scripts add the header (``curl -H 'X-Requested-With: vantage' …``).
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import ipaddress
import json
import time
from collections.abc import Awaitable, Callable, Iterable
from typing import Literal
from urllib.parse import quote, urlsplit

from pydantic import SecretStr
from starlette.datastructures import Headers
from starlette.requests import cookie_parser
from starlette.types import ASGIApp, Receive, Scope, Send

from vantage.api.security_headers import SecurityHeadersMiddleware as SecurityHeadersMiddleware
from vantage.api.security_headers import inline_script_hashes as inline_script_hashes
from vantage.errors import ConfigurationError, quoted
from vantage.settings import Settings

COOKIE_NAME = "vantage_session"
SESSION_MAX_AGE_S = 7 * 24 * 3600
CSRF_HEADER = "x-requested-with"
CSRF_HEADER_VALUE = "vantage"
MIN_TOKEN_LENGTH = 16
#: Paths that answer without a token: the health check (for load balancers and container health checks;
#: it tells the version and the database kind, nothing stored) and the login form itself.
OPEN_PATHS = frozenset({"/api/v1/health", "/login", "/favicon.ico"})
OPEN_PREFIXES = ("/static/",)
#: Paths answered as API (401 JSON) rather than as pages (redirect to the login form).
API_PREFIXES = ("/api/", "/openapi.json")
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: Plain HTML form posts cannot add the CSRF header; these still need a same-origin Origin/Referer.
CSRF_HEADER_EXEMPT = frozenset({"/logout"})
_SESSION_PURPOSE = b"vantage-session-v1:"

AuthKind = Literal["none", "bearer", "cookie"]


# --- binding -------------------------------------------------------------------------------------------


def is_loopback(host: str) -> bool:
    """True for 'localhost', 127.0.0.0/8 and ::1 (with or without brackets); False for anything else,
    including the wildcard addresses 0.0.0.0 and ::, which listen on every interface."""
    host = host.strip().strip("[]").lower()
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_bind(settings: Settings) -> None:
    """Refuse configurations that would expose the server: a non-loopback bind without a token, or a token
    too short to resist guessing. Raises `ConfigurationError` with a one-line message."""
    token = token_of(settings)
    if token is not None and len(token) < MIN_TOKEN_LENGTH:
        raise ConfigurationError(
            f"VANTAGE_TOKEN has {len(token)} characters, at least {MIN_TOKEN_LENGTH} are needed "
            "(make one with: python -c 'import secrets; print(secrets.token_urlsafe(32))')")
    if token is None and not is_loopback(settings.host):
        raise ConfigurationError(
            f"refusing to serve on {settings.host} without VANTAGE_TOKEN: anyone on the network could read and "
            "change every session; set VANTAGE_TOKEN to a long random secret, or bind to 127.0.0.1")


def token_of(settings: Settings) -> str | None:
    secret: SecretStr | None = settings.token
    value = secret.get_secret_value() if secret is not None else ""
    return value or None


# --- tokens and cookies --------------------------------------------------------------------------------


def tokens_match(given: str, token: str) -> bool:
    return hmac.compare_digest(given.encode(), token.encode())


def _signature(token: str, issued: int) -> str:
    return hmac.new(token.encode(), _SESSION_PURPOSE + str(issued).encode(), hashlib.sha256).hexdigest()


def make_session_cookie(token: str, now: float | None = None) -> str:
    """The cookie value for a browser that just gave the right token: issue time and its signature."""
    issued = int(time.time() if now is None else now)
    return f"{issued}.{_signature(token, issued)}"


def session_cookie_valid(value: str, token: str, now: float | None = None) -> bool:
    """True if `value` was made by `make_session_cookie` with this token less than SESSION_MAX_AGE_S ago."""
    issued_text, _, signature = value.partition(".")
    if not issued_text.isdigit() or len(issued_text) > 12:
        return False
    issued = int(issued_text)
    age = (time.time() if now is None else now) - issued
    if not -60 <= age <= SESSION_MAX_AGE_S:
        return False
    return hmac.compare_digest(signature.encode(), _signature(token, issued).encode())


def safe_next(path: str | None) -> str:
    """A local path to return to after login; anything that could leave this origin becomes '/'."""
    if not path or not path.startswith("/") or path.startswith("//") or "\\" in path or "\n" in path:
        return "/"
    return path


def _host_port(netloc: str, scheme: str) -> tuple[str, int] | None:
    try:
        parts = urlsplit(f"//{netloc}")
        port = parts.port
    except ValueError:
        return None
    if parts.hostname is None:
        return None
    return parts.hostname.lower(), port or (443 if scheme == "https" else 80)


def same_origin(headers: Headers, scheme: str) -> bool:
    """Whether the request's Origin (or, lacking one, its Referer) names the host and port it was sent to.

    The Host header is what the browser addressed, also behind a reverse proxy; a Host without a port means
    the default port of the Origin's scheme (a TLS-terminating proxy forwards https as http)."""
    source = headers.get("origin") or headers.get("referer")
    host = headers.get("host")
    if not source or source == "null" or not host:
        return False
    origin = urlsplit(source)
    if origin.scheme not in ("http", "https") or not origin.netloc:
        return False
    return _host_port(origin.netloc, origin.scheme) == _host_port(host, origin.scheme or scheme)


LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})


def allowed_hosts_of(settings: Settings) -> frozenset[str]:
    """VANTAGE_ALLOWED_HOSTS as lower-case entries: 'name' (any port) or 'name:port' ('[v6]:port')."""
    return frozenset(e.strip().lower() for e in settings.allowed_hosts.split(",") if e.strip())


def host_allowed(host: str | None, server: tuple[str, int | None] | None, allowed: frozenset[str] = frozenset()
                 ) -> bool:
    """Whether a request's Host header names this server (module docstring): its bound address (`server`,
    the ASGI scope's (host, port)) or a loopback name on its port, or an entry of `allowed`. A request
    without Host (HTTP/1.0; no browser sends one) passes."""
    if host is None:
        return True
    parsed = _host_port(host, "http")
    if parsed is None:
        return False
    name, port = parsed
    bracketed = f"[{name}]" if ":" in name else name
    if name in allowed or bracketed in allowed or f"{bracketed}:{port}" in allowed:
        return True
    if server is None:
        return name in LOOPBACK_NAMES
    server_name = str(server[0]).strip("[]").lower()
    return (name in LOOPBACK_NAMES or name == server_name) and (server[1] is None or port == server[1])


def own_url(scope: Scope, path: str, allowed: frozenset[str] = frozenset()) -> str:
    """The absolute URL of `path` on this server: on the request's Host when `host_allowed` takes it, else on
    the address the server is bound to (so a page never writes a foreign Host into a link)."""
    headers = Headers(scope=scope)
    scheme = scope.get("scheme", "http")
    host = headers.get("host")
    server = scope.get("server")
    if host is None or not host_allowed(host, server, allowed):
        name, port = server if server else ("127.0.0.1", None)
        name = f"[{name}]" if ":" in str(name) else str(name)
        default = 443 if scheme == "https" else 80
        host = name if port in (None, default) else f"{name}:{port}"
    return f"{scheme}://{host}{path}"


def cross_origin_refusal(headers: Headers, scheme: str, method: str) -> str | None:
    """Why a state-changing request without a token must be refused (CSRF), or None to let it through.

    A browser always names the sending page's origin on a POST/PUT/DELETE (``Origin``, or at least a
    ``Referer``): one naming another origin (or ``null``) is refused whatever else the request carries. A
    request naming none must carry ``X-Requested-With: vantage``, which no page of another origin can add
    without a CORS preflight (never granted); scripts send it."""
    source = headers.get("origin") or headers.get("referer")
    if source:
        if same_origin(headers, scheme):
            return None
        return (f"{method} from another origin ({quoted(source, 100)}) refused: it must come from a page of this "
                "server (CSRF protection)")
    if headers.get(CSRF_HEADER) == CSRF_HEADER_VALUE:
        return None
    return (f"{method} needs the header X-Requested-With: {CSRF_HEADER_VALUE} or a same-origin Origin "
            f"(CSRF protection); scripts: curl -H 'X-Requested-With: {CSRF_HEADER_VALUE}' ...")


# --- the middleware ------------------------------------------------------------------------------------


async def _send_json(send: Send, status: int, detail: str, error: str,
                     extra_headers: Iterable[tuple[bytes, bytes]] = ()) -> None:
    body = json.dumps({"detail": detail, "error": error}).encode()
    await send({"type": "http.response.start", "status": status, "headers": [
        (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *extra_headers]})
    await send({"type": "http.response.body", "body": body})


async def _drain(scope: Scope, receive: Receive, limit_bytes: int) -> bool:
    """Read and discard the request's body, at most about `limit_bytes` of it; True when it was read whole.

    A refusal answered before the body is read would be lost: the server closes the connection with the
    body unread, and a client still sending it sees "connection reset by peer" instead of the answer."""
    declared = Headers(scope=scope).get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit_bytes:
        return False
    seen = 0
    while True:
        message = await receive()
        if message["type"] != "http.request":  # the client went away
            return False
        seen += len(message.get("body", b""))
        if not message.get("more_body", False):
            return True
        if seen > limit_bytes:
            return False


async def _redirect(send: Send, location: str) -> None:
    await send({"type": "http.response.start", "status": 303, "headers": [
        (b"location", location.encode("latin-1")), (b"content-length", b"0"), (b"cache-control", b"no-store")]})
    await send({"type": "http.response.body", "body": b""})


class AccessMiddleware:
    """Authentication (bearer token or login cookie) and the CSRF check; see the module docstring.

    Also refuses NUL characters in the path and query string (PostgreSQL cannot store or compare them and
    SQLite's LIKE stops at them), so both backends answer the same 422. Sets ``request.state.auth`` to
    'none' (no token configured), 'bearer' or 'cookie'.
    """

    def __init__(self, app: ASGIApp, token: str | None, allowed_hosts: frozenset[str] = frozenset(),
                 drain_bytes: int = 2048 * 2**20) -> None:
        """`drain_bytes`: the most of a refused request's body read (and discarded) before the refusal is sent,
        so that a client sending it reads the answer (VANTAGE_MAX_UPLOAD_MB)."""
        self.app = app
        self.token = token
        self.allowed_hosts = allowed_hosts
        self.drain_bytes = drain_bytes

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, status: int, detail: str, error: str,
                      extra_headers: Iterable[tuple[bytes, bytes]] = ()) -> None:
        """Answer `status` after reading the request's body (`_drain`); when it could not be read whole, with
        `Connection: close`."""
        whole = await _drain(scope, receive, self.drain_bytes)
        await _send_json(send, status, detail, error, [*extra_headers, *(() if whole else [(b"connection",
                                                                                              b"close")])])

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        await self._dispatch(scope, receive, send, functools.partial(self._refuse, scope, receive, send))

    async def _dispatch(self, scope: Scope, receive: Receive, send: Send, refuse: Callable[..., Awaitable[None]]
                        ) -> None:
        path: str = scope["path"]
        if "\x00" in path or b"%00" in scope.get("query_string", b""):
            await refuse(422, "NUL characters are not allowed in the URL", "InvalidInputError")
            return
        state = scope.setdefault("state", {})
        if self.token is None:
            host = Headers(scope=scope).get("host")
            if not host_allowed(host, scope.get("server"), self.allowed_hosts):
                await refuse(421, f"this server does not answer to Host {quoted(host, 100)}: without "
                             "VANTAGE_TOKEN it answers only to the address it is bound to (127.0.0.1, localhost, "
                             "[::1] on its port) and to VANTAGE_ALLOWED_HOSTS (DNS rebinding protection)",
                             "MisdirectedRequest")
                return
            if scope["method"] not in SAFE_METHODS:
                refusal = cross_origin_refusal(Headers(scope=scope), scope.get("scheme", "http"), scope["method"])
                if refusal is not None:
                    await refuse(403, refusal, "CsrfError")
                    return
            state["auth"] = "none"
            await self.app(scope, receive, send)
            return
        if path in OPEN_PATHS or path.startswith(OPEN_PREFIXES):
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        method: str = scope["method"]
        is_api = path.startswith(API_PREFIXES)
        authorization = headers.get("authorization")
        if authorization is not None:
            scheme, _, given = authorization.partition(" ")
            if scheme.lower() != "bearer" or not tokens_match(given.strip(), self.token):
                await refuse(401, "wrong token: send Authorization: Bearer <VANTAGE_TOKEN>",
                             "Unauthorized", [(b"www-authenticate", b'Bearer error="invalid_token"')])
                return
            state["auth"] = "bearer"
            await self.app(scope, receive, send)
            return
        cookie = _cookie(headers, COOKIE_NAME)
        if cookie is None or not session_cookie_valid(cookie, self.token):
            if is_api or method not in SAFE_METHODS:
                await refuse(401, "this server needs its token: send Authorization: Bearer "
                             "<VANTAGE_TOKEN>, or log in at /login", "Unauthorized",
                             [(b"www-authenticate", b"Bearer")])
            else:
                query = scope.get("query_string", b"").decode("latin-1")
                target = path + (f"?{query}" if query else "")
                await _redirect(send, f"/login?next={quote(target, safe='')}")
            return
        if method not in SAFE_METHODS:
            if headers.get(CSRF_HEADER) != CSRF_HEADER_VALUE and path not in CSRF_HEADER_EXEMPT:
                await refuse(403, f"cookie-authenticated {method} needs the header "
                             f"X-Requested-With: {CSRF_HEADER_VALUE} (CSRF protection)", "CsrfError")
                return
            if not same_origin(headers, scope.get("scheme", "http")):
                await refuse(403, f"cookie-authenticated {method} must come from a page of this "
                             "server (Origin/Referer differs from Host)", "CsrfError")
                return
        state["auth"] = "cookie"
        await self.app(scope, receive, send)


def _cookie(headers: Headers, name: str) -> str | None:
    return cookie_parser(headers.get("cookie", "")).get(name)
