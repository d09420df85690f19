"""Validators and cache rules for every GET: ETags, 304 Not Modified, and Cache-Control for our static files.

- A 200 answer to GET or HEAD that carries an ETag (files: Starlette's FileResponse makes one from size
  and mtime) is answered 304 when the request's If-None-Match names it.
- A 200 answer without one (pages, JSON) of at most `MAX_HASHED_BYTES` gets an ETag from a hash of its
  body, and the same 304 rule; answers marked `no-store` are left alone.
- ETags are sent weak (``W/"…"``): the compression middleware outside this one changes the bytes on the
  wire but not the content, which is what a weak validator promises.
- Our own files under /static/ (not versioned in their URL) get ``Cache-Control: no-cache`` when the route
  set none, so a browser revalidates them (a 304 costs a few hundred bytes) instead of guessing their
  freshness. Versioned and content-addressed URLs set ``immutable`` themselves (plotly.js, the API-docs
  assets, /images/<sha256>).
"""

from __future__ import annotations

import hashlib

from starlette.datastructures import Headers, MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_HASHED_BYTES = 8 * 2**20
#: Headers a 304 keeps (RFC 9110 §15.4.5): the validators and what caches need; never a body's length or type.
_KEPT_ON_304 = frozenset({"etag", "cache-control", "expires", "vary", "content-location", "date",
                          "content-security-policy", "x-content-type-options", "referrer-policy", "x-frame-options"})


def weak(etag: str) -> str:
    return etag if etag.startswith("W/") else f"W/{etag}"


def etag_matches(if_none_match: str | None, etag: str) -> bool:
    """RFC 9110 weak comparison of `etag` against an If-None-Match header value."""
    if not if_none_match:
        return False
    if if_none_match.strip() == "*":
        return True
    bare = etag.removeprefix("W/")
    return any(tag.strip().removeprefix("W/") == bare for tag in if_none_match.split(","))


def body_etag(body: bytes) -> str:
    return f'W/"{hashlib.blake2b(body, digest_size=16).hexdigest()}"'


class ValidatorsMiddleware:
    """ETags, conditional GET (304) and /static/ revalidation; see the module docstring."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in ("GET", "HEAD"):
            await self.app(scope, receive, send)
            return
        if_none_match = Headers(scope=scope).get("if-none-match")
        is_static = scope["path"].startswith("/static/")
        start: Message | None = None  # held while the body is hashed
        chunks: list[bytes] = []
        mode = "pass"  # "pass": forward; "drop": 304 sent, swallow the body; "hash": collect, then decide

        async def send_304(message: Message, etag: str) -> None:
            headers = [(k, v) for k, v in message.get("headers", []) if k.decode("latin-1").lower() in _KEPT_ON_304]
            headers = [(k, v) for k, v in headers if k.lower() != b"etag"] + [(b"etag", etag.encode("latin-1"))]
            await send({"type": "http.response.start", "status": 304, "headers": headers})
            await send({"type": "http.response.body", "body": b""})

        async def wrapped(message: Message) -> None:
            nonlocal start, mode
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                if is_static and "cache-control" not in headers:
                    headers["cache-control"] = "no-cache"
                if message["status"] != 200:
                    if message["status"] == 304 and (etag := headers.get("etag")) is not None:
                        headers["etag"] = weak(etag)  # StaticFiles answers If-None-Match itself
                    await send(message)
                    return
                if (etag := headers.get("etag")) is not None:
                    headers["etag"] = weak(etag)
                    if etag_matches(if_none_match, etag):
                        mode = "drop"
                        await send_304(message, weak(etag))
                        return
                    await send(message)
                    return
                length = headers.get("content-length")
                if ("no-store" not in headers.get("cache-control", "") and length is not None
                        and length.isdigit() and int(length) <= MAX_HASHED_BYTES):
                    mode, start = "hash", message
                    return
                await send(message)
                return
            if message["type"] != "http.response.body" or mode == "pass":
                await send(message)
                return
            if mode == "drop":
                return
            chunks.append(message.get("body", b""))
            if message.get("more_body", False):
                return
            assert start is not None
            body = b"".join(chunks)
            etag = body_etag(body)
            if etag_matches(if_none_match, etag):
                await send_304(start, etag)
                return
            MutableHeaders(scope=start)["etag"] = etag
            await send(start)
            await send({"type": "http.response.body", "body": body})

        await self.app(scope, receive, wrapped)
