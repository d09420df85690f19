"""Browser-test support: a real uvicorn on 127.0.0.1 and Debian's Chromium driven by Playwright.

`live_server` serves `create_app` on a free loopback port in a thread against the test database
(`migrated` settings); `chromium_page` launches /usr/bin/chromium (never a downloaded browser) and
skips with the reason when it is not installed (`apt-get install -y chromium`). Import the fixtures
into a test module: ``from tests.browser_support import chromium_page, live_server  # noqa: F401``.

For a module of tests that share one server and one browser (an import takes seconds): `module_server`
(its own migrated data dir) and `module_browser`, with `watched_page(browser)` giving a page that records
its JavaScript errors and console errors, and `unexpected_errors(page, server)` listing those that are
not the Rerun viewer's known offline fetches.

`hold_jobs_at(prefix)` holds the live server's jobs (they run in this process) right after their progress wrote
a step starting with `prefix`, until the test releases them: a page reading the job then sees it running in that
step however fast the machine is against the page's poll.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from vantage.api.app import create_app
from vantage.jobs.progress import Progress
from vantage.settings import Settings
from vantage.store import migrate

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


@contextmanager
def serve(settings: Settings) -> Iterator[LiveServer]:
    """uvicorn serving the app for `settings` (already migrated) on 127.0.0.1:<free port> in a thread."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning",
                                           lifespan="on"))
    thread = threading.Thread(target=server.run, name="uvicorn-live-server", daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError(f"uvicorn did not start on 127.0.0.1:{port}")
        time.sleep(0.05)
    try:
        yield LiveServer(f"http://127.0.0.1:{port}", settings)
    finally:
        server.should_exit = True
        thread.join(timeout=20)


@pytest.fixture
def live_server(migrated: Settings) -> Iterator[LiveServer]:
    """uvicorn serving the app on 127.0.0.1:<free port> in a background thread; stopped after the test."""
    with serve(migrated) as server:
        yield server


@pytest.fixture(scope="module")
def module_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """Like `live_server`, shared by the tests of one module, on its own migrated data dir (and database)."""
    url = os.environ.get("VANTAGE_TEST_DATABASE_URL")
    settings = Settings(data_dir=tmp_path_factory.mktemp("live") / "data", database_url=url or None)
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    with serve(settings) as server:
        yield server


def _require_chromium() -> None:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing: install Debian's browser with `apt-get install -y chromium`")


@pytest.fixture
def chromium_page(tmp_path: Path) -> Iterator[Any]:
    """A Playwright page in Debian's headless Chromium (1280×800), with its console lines in `page.console_lines`."""
    _require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.console_lines = []
            page.on("console", lambda msg: page.console_lines.append(f"{msg.type}: {msg.text}"))
            yield page
        finally:
            browser.close()


@pytest.fixture(scope="module")
def module_browser() -> Iterator[Any]:
    """Debian's headless Chromium, shared by the tests of one module (each test opens its own page)."""
    _require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


#: Hosts the embedded Rerun web viewer fetches from (web fonts, its update check, its telemetry); Vantage runs
#: offline, so these fail, and their failures are not Vantage's errors.
VIEWER_OFFLINE_HOSTS = ("fonts.googleapis.com", "fonts.gstatic.com", "api.github.com", "tel.rerun.io")


@dataclass
class Problem:
    kind: str  # "pageerror" (an uncaught exception) or "console" (console.error, failed resource loads)
    text: str
    url: str = ""  # the script or resource the console names

    def __str__(self) -> str:
        return f"{self.kind}: {self.text.splitlines()[0] if self.text else ''} [{self.url}]"


@dataclass
class WatchedPage:
    page: Any
    problems: list[Problem] = field(default_factory=list)


@contextmanager
def watched_page(browser: Any, **context_options: Any) -> Iterator[WatchedPage]:
    """A new 1280×800 page whose uncaught exceptions and console errors are collected in `.problems`."""
    context = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True, **context_options)
    page = context.new_page()
    watched = WatchedPage(page)
    page.on("pageerror", lambda exc: watched.problems.append(Problem("pageerror", str(exc))))
    page.on("console", lambda msg: watched.problems.append(Problem("console", msg.text, msg.location.get("url", "")))
            if msg.type == "error" else None)
    try:
        yield watched
    finally:
        context.close()


def stub_viewer(page: Any, server: LiveServer) -> None:
    """Serve a placeholder for the embedded Rerun viewer (/viewer/...) in `page`: under software GL the viewer keeps
    the page's main thread busy and slows every step of a test about something else ~5×."""
    stub = "<!doctype html><title>Rerun viewer (stub)</title><p>The Rerun viewer is left out of this test.</p>"
    page.route(lambda url: url.startswith(f"{server.url}/viewer/"),
               lambda route: route.fulfill(status=200, content_type="text/html", body=stub))


def is_viewer_offline_noise(problem: Problem, server: LiveServer) -> bool:
    """The Rerun viewer (its iframe under /viewer/) failing to reach the internet, or asking for its favicon."""
    host = problem.url.split("/")[2] if problem.url.count("/") >= 2 else ""
    if problem.kind == "console" and host in VIEWER_OFFLINE_HOSTS:
        return True
    viewer = f"{server.url}/viewer/"
    if problem.kind == "console" and problem.url.startswith(viewer):
        # The CSP (connect-src/style-src 'self') blocks the viewer's calls home before they fail offline.
        blocked_home = "Content Security Policy" in problem.text and any(
            h in problem.text for h in (*VIEWER_OFFLINE_HOSTS, "app.rerun.io"))
        return blocked_home or problem.text.startswith("TypeError: Failed to fetch") or problem.url.endswith(
            ("/favicon.ico", "/apple-touch-icon.png"))
    return False


def unexpected_errors(watched: WatchedPage, server: LiveServer, allow: tuple[str, ...] = ()) -> list[str]:
    """The page's JavaScript and console errors, less the viewer's offline noise and URLs starting with `allow`."""
    return [str(p) for p in watched.problems if not is_viewer_offline_noise(p, server)
            and not (p.url and p.url.startswith(allow))]


#: How long `hold_jobs_at` keeps a job when nothing releases it: only a broken test waits that long. A test's
#: own wait for the held job's outcome must be longer, so that it fails with the hold's message, not its own.
HOLD_BOUND_S = 240.0


@dataclass
class JobHold:
    """A job of this process held at its first step starting with `prefix` (see `hold_jobs_at`)."""

    prefix: str
    reached: threading.Event = field(default_factory=threading.Event)  # a job is held (its step written)
    released: threading.Event = field(default_factory=threading.Event)  # held jobs go on, later ones pass

    def arm(self) -> None:
        """Hold the next job that reaches `prefix` (after a `release`)."""
        self.reached.clear()
        self.released.clear()

    def release(self) -> None:
        self.released.set()


@contextmanager
def hold_jobs_at(prefix: str, bound_s: float = HOLD_BOUND_S) -> Iterator[JobHold]:
    """While open, a job whose progress writes a step starting with `prefix` (the write is committed: readers
    see it) waits there until `release()` — at most `bound_s` seconds, then it fails saying so. Every job of
    this process runs its progress through `Progress.__call__`, which this wraps; restored on exit."""
    hold = JobHold(prefix)
    original: Callable[..., None] = Progress.__call__

    def held(self: Progress, fraction: float, step: str | None = None, force: bool = False) -> None:
        original(self, fraction, step, force)
        if step is not None and step.startswith(hold.prefix) and not hold.released.is_set():
            hold.reached.set()
            if not hold.released.wait(bound_s):
                raise AssertionError(f"job held at {step!r} for {bound_s:g} s: the test never released it")

    Progress.__call__ = held  # type: ignore[method-assign]
    try:
        yield hold
    finally:
        hold.release()
        Progress.__call__ = original  # type: ignore[method-assign]
