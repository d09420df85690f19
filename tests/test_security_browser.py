"""The Content-Security-Policy does not break the pages: Debian's Chromium loads them without a violation.

Runs Vantage with uvicorn on a free loopback port in a thread and drives /usr/bin/chromium through
Playwright (never a downloaded browser). Skips when Chromium is not installed.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import uvicorn
from pydantic import SecretStr

from tests.test_openapi_fuzz import _seed
from tests.test_security import TOKEN
from vantage.api.app import create_app
from vantage.settings import Settings

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed (apt-get install chromium)"),
]
# Records every violation the page reports, before any page script runs (init scripts are not subject to CSP).
RECORD_VIOLATIONS = """
window.__csp = [];
document.addEventListener("securitypolicyviolation",
  (e) => window.__csp.push(`${e.violatedDirective} blocked ${e.blockedURI || "inline"}`));
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(settings: Settings) -> Iterator[str]:
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60  # bounds a failure to start (it starts in well under a second idle)
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("uvicorn did not start within 60 s")
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)


@pytest.fixture
def live_url(migrated: Settings, db_factory) -> Iterator[str]:
    _seed(db_factory)
    yield from _serve(migrated)


@pytest.fixture
def guarded_url(migrated: Settings, db_factory) -> Iterator[str]:
    _seed(db_factory)
    yield from _serve(migrated.model_copy(update={"token": SecretStr(TOKEN)}))


@pytest.fixture
def browser() -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.mark.parametrize("path", ["/", "/placements", "/upload", "/sessions/1"])
def test_pages_load_without_csp_violations(live_url: str, browser, path: str) -> None:
    page = browser.new_page()
    messages: list[str] = []
    errors: list[str] = []
    page.on("console", lambda m: messages.append(f"{m.type}: {m.text}"))
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.add_init_script(RECORD_VIOLATIONS)
    response = page.goto(live_url + path, wait_until="networkidle")
    assert response is not None and response.status == 200
    assert "default-src 'self'" in response.headers["content-security-policy"]
    violations = page.evaluate("window.__csp")
    csp_console = [m for m in messages if "Content Security Policy" in m]
    assert violations == [] and csp_console == [], (violations, csp_console)
    assert errors == []
    if path == "/sessions/1":
        # plotly.js ran under the policy and drew the ΔY chart
        page.wait_for_selector("#dy-chart .main-svg", timeout=60_000)
    page.close()


def test_an_inline_script_would_be_blocked(live_url: str, browser) -> None:
    """The check above can fail: a script injected into a page is refused and reported."""
    page = browser.new_page()
    messages: list[str] = []
    page.on("console", lambda m: messages.append(m.text))
    page.add_init_script(RECORD_VIOLATIONS)
    page.goto(live_url + "/", wait_until="networkidle")
    # the violation event is dispatched asynchronously: wait for it (the 60 s only bound a script that ran)
    page.evaluate("""() => new Promise((resolve) => {
        document.addEventListener("securitypolicyviolation", () => resolve(), {once: true});
        setTimeout(resolve, 60000);
        const s = document.createElement("script"); s.textContent = "window.__ran = 1";
        document.body.appendChild(s); })""")
    assert page.evaluate("window.__ran") is None
    assert any("script-src" in v for v in page.evaluate("window.__csp"))
    page.close()


def test_login_then_the_pages_own_requests_pass_the_csrf_check(guarded_url: str, browser, tmp_path) -> None:
    """A real browser logs in, then sends what session.js and upload.js send: Chromium's own Origin header
    and the X-Requested-With header get the requests to the routes; without the header they are refused."""
    page = browser.new_page()
    page.goto(guarded_url + "/upload")
    assert page.url.startswith(guarded_url + "/login?next=")
    page.fill("#token", TOKEN)
    page.click("#login-form button")
    page.wait_for_url(guarded_url + "/upload")
    put = """async (headers) => { const r = await fetch("/api/v1/sessions/1/locations/LOC1/excluded", {
               method: "PUT", headers: {"Content-Type": "application/json", ...headers},
               body: JSON.stringify({stops: ["01"]}), credentials: "same-origin"});
             return [r.status, (await r.json()).error]; }"""
    # 422 from the route itself: the seeded location has no calibration from images to re-solve.
    assert page.evaluate(put, {"X-Requested-With": "vantage"}) == [422, "InvalidInputError"]
    assert page.evaluate(put, {}) == [403, "CsrfError"]
    # upload.js: a file that is no zip reaches the import route, which names the problem.
    junk = tmp_path / "not-a-session.zip"
    junk.write_bytes(b"this is not a zip")
    page.set_input_files("#archive", str(junk))
    page.click("#upload-button")
    # (a selector, not wait_for_function: Playwright evaluates its predicate with eval, which the CSP refuses)
    page.wait_for_selector("#upload-error:not(:empty)", timeout=60_000)
    message = page.text_content("#upload-error") or ""
    assert "zip" in message and "CSRF" not in message and "token" not in message, message
    page.close()
