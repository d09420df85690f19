"""How `vantage serve` runs uvicorn: timeouts that bound what a slow or idle client can hold.

uvicorn has a keep-alive timeout (an idle connection between requests) but no limit on how long a
client may take to send a request's headers: 1000 connections sending a byte every few seconds hold
1000 sockets and their buffers forever (slow loris). `HeaderTimeoutProtocol` closes a connection
whose request line and headers are not complete `header_timeout_s` after it opened (or after its
previous response), with a 408. Bodies are bounded by the routes themselves (the upload size limits;
a stalled upload holds one connection, not the server).
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.h11_impl import H11Protocol

from vantage.settings import Settings

_TIMEOUT_RESPONSE = (b"HTTP/1.1 408 Request Timeout\r\ncontent-type: text/plain\r\ncontent-length: 41\r\n"
                     b"connection: close\r\n\r\nthe request headers did not arrive in time")


class HeaderTimeoutProtocol(H11Protocol):
    """uvicorn's h11 protocol, closing a connection whose request headers take over `header_timeout_s`."""

    header_timeout_s: float = 10.0

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._awaited = self.cycle  # the cycle in force when the timer was armed: a new one means headers came
        self._header_timer: asyncio.TimerHandle | None = self.loop.call_later(self.header_timeout_s,
                                                                              self._headers_late)

    def handle_events(self) -> None:
        super().handle_events()
        if self._header_timer is not None and self.cycle is not self._awaited:
            self._header_timer.cancel()
            self._header_timer = None

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():  # kept alive: the next request's headers get the same bound
            self._awaited = self.cycle
            self._header_timer = self.loop.call_later(self.header_timeout_s, self._headers_late)

    def connection_lost(self, exc: Exception | None) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None
        super().connection_lost(exc)

    def _headers_late(self) -> None:
        self._header_timer = None
        if self.cycle is self._awaited and not self.transport.is_closing():
            self.transport.write(_TIMEOUT_RESPONSE)
            self.transport.close()


def protocol_for(settings: Settings) -> type[HeaderTimeoutProtocol]:
    """`HeaderTimeoutProtocol` with VANTAGE_HEADER_TIMEOUT_S."""
    return type("VantageH11Protocol", (HeaderTimeoutProtocol,), {"header_timeout_s": settings.header_timeout_s})


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """Keyword arguments of `uvicorn.run` for `vantage serve` (README, docs/limits.md)."""
    return {"http": protocol_for(settings), "timeout_keep_alive": settings.keep_alive_s,
            "timeout_graceful_shutdown": settings.graceful_shutdown_s, "limit_concurrency": settings.max_connections,
            "h11_max_incomplete_event_size": 64 * 1024}
