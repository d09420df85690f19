"""The security headers on every response (README "Access and security"): a Content-Security-Policy that
allows nothing from other origins and no inline or eval'd JavaScript, and X-Content-Type-Options,
Referrer-Policy and X-Frame-Options. Vendor pages served verbatim (Swagger UI, ReDoc, the Rerun web viewer)
get the SHA-256 hashes of exactly the inline scripts they contain.
"""

from __future__ import annotations

import hashlib
import re
from base64 import b64encode

from starlette.datastructures import Headers, MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send


def _policy(**directives: str) -> str:
    return "; ".join(f"{name.replace('_', '-')} {value}" for name, value in directives.items())


_BASE = {
    "default_src": "'self'",
    # 'wasm-unsafe-eval' lets the Rerun web viewer compile its WebAssembly; it allows no JavaScript eval.
    "script_src": "'self' 'wasm-unsafe-eval'",
    # plotly.js sets inline style attributes on the charts it draws.
    "style_src": "'self' 'unsafe-inline'",
    "img_src": "'self' data: blob:",
    "font_src": "'self' data:",
    "connect_src": "'self'",
    "worker_src": "'self' blob:",
    "frame_src": "'self'",
    "frame_ancestors": "'self'",
    "form_action": "'self'",
    "base_uri": "'none'",
    "object_src": "'none'",
}
#: Every page and API response: nothing from other origins, no inline or eval'd JavaScript.
CONTENT_SECURITY_POLICY = _policy(**_BASE)
#: Swagger UI and ReDoc load their assets from this server (api/routes/docs.py), so the base policy holds.
_DOCS = _BASE
#: Vendor HTML we serve verbatim, with inline scripts we did not write but trust: FastAPI's Swagger UI and
#: ReDoc pages and the Rerun web viewer's index.html. Each response gets the
#: SHA-256 hashes of exactly the inline scripts it contains, so no other inline script can run there.
VENDOR_HTML: tuple[tuple[str, dict[str, str]], ...] = (
    ("/viewer/", _BASE), ("/docs", _DOCS), ("/redoc", _DOCS),
)
STATIC_HEADERS = (
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"same-origin"),
    (b"x-frame-options", b"SAMEORIGIN"),
)
_INLINE_SCRIPT = re.compile(rb"<script(?P<attrs>[^>]*)>(?P<body>.*?)</script\s*>", re.S | re.I)


def inline_script_hashes(html: bytes) -> list[str]:
    """CSP source expressions ('sha256-…') of every inline <script> element of `html`, in order."""
    hashes = []
    for match in _INLINE_SCRIPT.finditer(html):
        if re.search(rb"\bsrc\s*=", match["attrs"], re.I):
            continue
        digest = b64encode(hashlib.sha256(match["body"]).digest()).decode()
        hashes.append(f"'sha256-{digest}'")
    return list(dict.fromkeys(hashes))


def vendor_policy(directives: dict[str, str], html: bytes) -> str:
    hashes = " ".join(inline_script_hashes(html))
    return _policy(**{**directives, "script_src": f"{directives['script_src']} {hashes}".strip()})


class SecurityHeadersMiddleware:
    """Adds Content-Security-Policy, X-Content-Type-Options, Referrer-Policy and X-Frame-Options to every
    HTTP response (headers a route set itself are kept)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope["path"]
        vendor = next((d for prefix, d in VENDOR_HTML if path == prefix.rstrip("/") or path.startswith(prefix)),
                      None)
        held: Message | None = None
        chunks: list[bytes] = []

        def add_headers(message: Message, policy: str) -> None:
            headers = MutableHeaders(scope=message)
            headers.setdefault("content-security-policy", policy)
            for name, value in STATIC_HEADERS:
                headers.setdefault(name.decode(), value.decode())

        async def send_with_headers(message: Message) -> None:
            nonlocal held
            if message["type"] == "http.response.start":
                content_type = Headers(raw=message.get("headers", [])).get("content-type", "")
                if vendor is not None and content_type.startswith("text/html"):
                    held = message  # hashed once the whole (small, static) page is here
                    return
                add_headers(message, CONTENT_SECURITY_POLICY)
                await send(message)
                return
            if held is not None and message["type"] == "http.response.body":
                chunks.append(message.get("body", b""))
                if message.get("more_body", False):
                    return
                assert vendor is not None
                html = b"".join(chunks)
                add_headers(held, vendor_policy(vendor, html))
                await send(held)
                await send({"type": "http.response.body", "body": html})
                return
            await send(message)

        await self.app(scope, receive, send_with_headers)
