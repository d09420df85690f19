"""A page of another origin cannot write to a Vantage without a token (the default loopback set-up).

Debian's Chromium opens a page of another origin — another port of 127.0.0.1, served by a plain HTTP
server (Chromium's local-network-access check already stops public pages from reaching loopback; a local
page, a dev server or another tool's UI, is not stopped) — that posts, as a drive-by page would,
`no-cors` form data to the import and extend routes of a live Vantage: the browser sends them (a "simple
request" needs no preflight) and Vantage answers 403, storing nothing. The same posts from a page of
Vantage itself (a same-origin Origin) reach the routes.
"""

from __future__ import annotations

import base64
import io
import threading
import zipfile
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest
from sqlalchemy import func, select

from tests.browser_support import chromium_page, live_server  # noqa: F401
from tests.factories import make_synthetic_session
from vantage.store.db import make_engine, make_session_factory
from vantage.store.models import Session as SessionRow
from vantage.store.models import TrackerReading

pytestmark = pytest.mark.browser

ATTACK = """async ([target, sessionId, zipB64]) => {
  const bytes = Uint8Array.from(atob(zipB64), (c) => c.charCodeAt(0));
  const form = () => { const f = new FormData(); f.append("archive", new Blob([bytes]), "t.zip"); return f; };
  const out = [];
  const send = async (url, init) => {
    try { await fetch(url, {mode: "no-cors", method: "POST", ...init}); out.push("sent"); }
    catch (e) { out.push(String(e)); }
  };
  await send(`${target}/api/v1/sessions/${sessionId}/extend`, {body: form()});
  await send(`${target}/api/v1/sessions/import`, {body: form()});
  await send(`${target}/api/v1/sessions/import`, {body: "x", headers: {"Content-Type": "text/plain"}});
  return out.join(",");
}"""


def _tracker_zip() -> str:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("tracker.csv", "stop,x_mm,y_mm,z_mm\n01,500,1200,300\n02,540,1200,325\n")
    return base64.b64encode(buf.getvalue()).decode()


def _state(url: str) -> tuple[int, list[tuple[str, float]]]:
    engine = make_engine(url)
    try:
        with make_session_factory(engine)() as db:
            n = int(db.scalar(select(func.count()).select_from(SessionRow)))
            return n, sorted((t.stop_id, t.x_mm) for t in db.scalars(select(TrackerReading)))
    finally:
        engine.dispose()


def _post_from(page: Any, page_url: str, target: str, session_id: int) -> list[int]:
    """From a page at `page_url`, post the attack to `target`; return the statuses Vantage answered, as the
    browser saw them (the page itself cannot read them: no-cors)."""
    statuses: list[int] = []
    page.on("response", lambda r: statuses.append(r.status) if r.url.startswith(target + "/api/") else None)
    page.goto(page_url)
    with page.expect_response(lambda r: "text/plain" in r.request.headers.get("content-type", "")):
        assert page.evaluate(ATTACK, [target, session_id, _tracker_zip()]) == "sent,sent,sent"
    return statuses


class _ElsewherePage(BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        body = b"<!doctype html><title>elsewhere</title><p>a page of another origin"
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def elsewhere() -> Iterator[str]:
    """The URL of a page on another origin: a plain HTTP server on another loopback port."""
    server = ThreadingHTTPServer(("127.0.0.1", 0), _ElsewherePage)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/drive-by.html"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=10)


def test_a_page_of_another_origin_cannot_import_or_rewrite_readings(live_server, chromium_page,  # noqa: F811
                                                                     elsewhere: str) -> None:
    settings = live_server.settings
    engine = make_engine(settings.resolved_database_url)
    session_id = make_synthetic_session(make_session_factory(engine), settings.data_dir,
                                        locations=("LOC1", "LOC2")).session_id
    engine.dispose()
    before = _state(settings.resolved_database_url)
    assert _post_from(chromium_page, elsewhere, live_server.url, session_id) == [403, 403, 403]
    assert _state(settings.resolved_database_url) == before  # no session, no rewritten reading

    # The same requests from a page of Vantage carry its own Origin and reach the routes.
    answered = _post_from(chromium_page, live_server.url + "/upload", live_server.url, session_id)
    assert answered[0] == 202 and 403 not in answered, answered
