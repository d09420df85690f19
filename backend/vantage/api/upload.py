"""Receive an uploaded zip straight to disk, stopping as soon as it passes the size limit.

Accepts `multipart/form-data` with the zip in a file field (`archive`), or a raw `application/zip`
body. The body is never held in memory whole: chunks go from the socket to the file, written (and fsynced) in a
worker thread a MiB at a time, so a slow disk never stalls the event loop.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any, BinaryIO

from fastapi import Request
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from vantage.errors import InvalidInputError, VantageError

#: Largest request body of any other route, files included (a calibration file's 8 MiB and its form): 413
#: past it, and nothing more is read.
MAX_REQUEST_BODY_BYTES = 16 << 20
#: The zip uploads, which `receive_zip` streams to disk and stops at VANTAGE_MAX_UPLOAD_MB itself.
STREAMED_UPLOADS = re.compile(r"^/api/v1/sessions/(import|[0-9]+/extend)$")

#: Longest header line of one multipart part, bytes.
MAX_PART_HEADER = 16 << 10
#: Bytes gathered from the socket before one write to the file (in a worker thread).
WRITE_BATCH = 1 << 20


class _Writer:
    """Buffers what arrives and writes it a batch at a time off the event loop."""

    def __init__(self, out: BinaryIO) -> None:
        self.out, self.pending = out, bytearray()

    async def add(self, data: bytes) -> None:
        self.pending += data
        if len(self.pending) >= WRITE_BATCH:
            await self.flush()

    async def flush(self) -> None:
        if self.pending:
            batch, self.pending = bytes(self.pending), bytearray()
            await run_in_threadpool(self.out.write, batch)


class PayloadTooLargeError(VantageError):
    """The upload passed the configured size limit (HTTP 413)."""


def _too_large(limit: int) -> PayloadTooLargeError:
    return PayloadTooLargeError(
        f"upload exceeds the limit of {limit / 2**20:.0f} MiB (VANTAGE_MAX_UPLOAD_MB); nothing was stored"
    )


async def receive_zip(request: Request, dest: Path, max_bytes: int, field: str = "archive") -> int:
    """Write the uploaded zip to `dest` (a new file); return its size in bytes. Removes `dest` on error."""
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > max_bytes + 64 * 1024:
        raise _too_large(max_bytes)
    content_type, params = parse_options_header(request.headers.get("content-type", ""))
    try:
        with open(dest, "xb") as out:
            if content_type in (b"application/zip", b"application/x-zip-compressed", b"application/octet-stream"):
                size = await _raw(request, out, max_bytes)
            elif content_type == b"multipart/form-data" and b"boundary" in params:
                size = await _multipart(request, out, params[b"boundary"], max_bytes, field)
            else:
                raise InvalidInputError(
                    "send the session zip as multipart/form-data (field 'archive') or as an application/zip body"
                )
            await run_in_threadpool(_sync, out)
    except BaseException:
        dest.unlink(missing_ok=True)
        raise
    if size == 0:
        dest.unlink(missing_ok=True)
        raise InvalidInputError("the upload is empty; expected a zip of the session folder")
    return size


def _sync(out: BinaryIO) -> None:
    out.flush()
    os.fsync(out.fileno())


async def _raw(request: Request, out: BinaryIO, max_bytes: int) -> int:
    size = 0
    writer = _Writer(out)
    async for chunk in request.stream():
        size += len(chunk)
        if size > max_bytes:
            raise _too_large(max_bytes)
        await writer.add(chunk)
    await writer.flush()
    return size


async def _multipart(request: Request, out: BinaryIO, boundary: bytes, max_bytes: int, field: str) -> int:
    state: dict[str, Any] = {"header_field": b"", "header_value": b"", "headers": {}, "in_target": False,
                             "found": False, "size": 0, "total": 0}
    writer = _Writer(out)

    def on_part_begin() -> None:
        state["headers"] = {}
        state["in_target"] = False

    def on_header_field(data: bytes, start: int, end: int) -> None:
        state["header_field"] += data[start:end]
        on_header_bytes(end - start)

    def on_header_value(data: bytes, start: int, end: int) -> None:
        state["header_value"] += data[start:end]
        on_header_bytes(end - start)

    def on_header_bytes(n: int) -> None:  # part headers too: a 400 MiB header line would be held in memory
        state["total"] += n
        if state["total"] > max_bytes or len(state["header_field"]) + len(state["header_value"]) > MAX_PART_HEADER:
            raise _too_large(max_bytes) if state["total"] > max_bytes else InvalidInputError(
                f"a multipart part header is over {MAX_PART_HEADER} bytes")

    def on_header_end() -> None:
        state["headers"][state["header_field"].lower()] = state["header_value"]
        state["header_field"] = b""
        state["header_value"] = b""

    def on_headers_finished() -> None:
        _, opts = parse_options_header(state["headers"].get(b"content-disposition", b""))
        if opts.get(b"name") == field.encode() and not state["found"]:
            state["in_target"] = True
            state["found"] = True

    def on_part_data(data: bytes, start: int, end: int) -> None:
        state["total"] += end - start  # every field counts against the limit, not only the archive
        if state["total"] > max_bytes:
            raise _too_large(max_bytes)
        if state["in_target"]:
            state["size"] += end - start
            writer.pending += data[start:end]  # written by the loop below, off the event loop

    parser = MultipartParser(boundary, callbacks={
        "on_part_begin": on_part_begin, "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
    })
    try:
        async for chunk in request.stream():
            parser.write(chunk)
            if len(writer.pending) >= WRITE_BATCH:
                await writer.flush()
        parser.finalize()
        await writer.flush()
    except FormParserError as exc:
        raise InvalidInputError(f"malformed multipart body ({exc})") from None
    if not state["found"]:
        raise InvalidInputError(f"multipart upload has no file field {field!r}")
    return int(state["size"])


class BodyLimitMiddleware:
    """Refuse request bodies over `max_bytes` (413 JSON) on every route but the streamed zip uploads: FastAPI
    would otherwise read a form (spooling its files to disk) or a JSON body whole before a route could look
    at its size. A declared Content-Length over the limit is refused before reading; a body without one is
    counted as it arrives."""

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_REQUEST_BODY_BYTES) -> None:
        self.app, self.max_bytes = app, max_bytes

    def _detail(self) -> str:
        return f"request body over {self.max_bytes >> 20} MiB (zip uploads: VANTAGE_MAX_UPLOAD_MB)"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or STREAMED_UPLOADS.match(scope["path"]):
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length", b"")
        if declared.isdigit() and int(declared) > self.max_bytes:
            body = json.dumps({"detail": self._detail(), "error": "PayloadTooLargeError"}).encode()
            await send({"type": "http.response.start", "status": 413, "headers": [
                (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
            await send({"type": "http.response.body", "body": body})
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.max_bytes:  # FastAPI passes an HTTPException raised while reading on as is
                raise HTTPException(status_code=413, detail=self._detail())
            return message

        await self.app(scope, counted, send)
