"""Browser-test support: a real uvicorn on 127.0.0.1 and Debian's Chromium driven by Playwright.

`live_server` serves `create_app` on a free loopback port in a thread against the test database
(`migrated` settings); `chromium_page` launches /usr/bin/chromium (never a downloaded browser) and
skips with the reason when it is not installed (`apt-get install -y chromium`). Import the fixtures
into a test module: ``from tests.browser_support import chromium_page, live_server  # noqa: F401``.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from vantage.api.app import create_app
from vantage.settings import Settings

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@dataclass(frozen=True)
class LiveServer:
    url: str  # http://127.0.0.1:<port>, no trailing slash
    settings: Settings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def live_server(migrated: Settings) -> Iterator[LiveServer]:
    """uvicorn serving the app on 127.0.0.1:<free port> in a background thread; stopped after the test."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(migrated), host="127.0.0.1", port=port, log_level="warning",
                                           lifespan="on"))
    thread = threading.Thread(target=server.run, name="uvicorn-live-server", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"uvicorn did not start on 127.0.0.1:{port}")
        time.sleep(0.05)
    try:
        yield LiveServer(f"http://127.0.0.1:{port}", migrated)
    finally:
        server.should_exit = True
        thread.join(timeout=20)


@pytest.fixture
def chromium_page(tmp_path: Path) -> Iterator[Any]:
    """A Playwright page in Debian's headless Chromium (1280×800), with its console lines in `page.console_lines`."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's browser with `apt-get install -y chromium`")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.console_lines = []  # type: ignore[attr-defined]
            page.on("console", lambda msg: page.console_lines.append(f"{msg.type}: {msg.text}"))  # type: ignore[attr-defined]
            yield page
        finally:
            browser.close()
