"""Benchmarks 11, 12, 18 and 19: what a session page costs on the wire, how fast the CLI starts, and — in
Debian's headless Chromium — the bytes of the demo's session page before its 3D panel is opened and the time to
its headline against a static page of the same size from the same server.

Top-level imports stay light (see bench/run.py).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from typing import Any
from urllib.parse import urljoin, urlsplit

from bench.common import interleave, result, summary

#: What Chromium sends (and so what the dashboard's users get).
BROWSER_ENCODINGS = "gzip, deflate, br, zstd"


class _Links(HTMLParser):
    """Same-origin URLs a page loads by itself: scripts, stylesheets, icons, iframes."""

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        url = a.get("src") if tag in ("script", "iframe", "img") else (
            a.get("href") if tag == "link" and a.get("rel") in ("stylesheet", "icon", "shortcut icon") else None)
        parts = urlsplit(url or "")
        if url and parts.hostname in (None, "127.0.0.1", "localhost"):  # this server (url_for makes them absolute)
            self.urls.append(parts.path + (f"?{parts.query}" if parts.query else ""))


def _fetch(server: Any, path: str, headers: dict[str, str]) -> tuple[int, dict[str, str], int, bytes]:
    """(status, headers, bytes on the wire — status line, headers and the body as sent —, body as sent)."""
    conn = server.connection()
    try:
        conn.request("GET", path, headers=headers)
        r = conn.getresponse()
        body = r.read()  # http.client does not decode Content-Encoding: these are the bytes sent
        head = {k.lower(): v for k, v in r.getheaders()}
        wire = len(f"HTTP/1.1 {r.status} {r.reason}\r\n") + sum(len(k) + len(v) + 4 for k, v in r.getheaders()) + 2
        return r.status, head, wire + len(body), body
    finally:
        conn.close()


def _decoded(body: bytes, encoding: str | None) -> bytes:
    if not encoding:
        return body
    if encoding == "gzip":
        import gzip

        return gzip.decompress(body)
    if encoding == "br":
        import brotli

        return brotli.decompress(body)
    if encoding == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompressobj().decompress(body)
    raise ValueError(f"unexpected Content-Encoding {encoding}")


def page_resources(server: Any, page: str) -> list[str]:
    """The session page and everything it loads: its scripts and styles, the embedded Rerun viewer's page, its
    JavaScript and WebAssembly, and the recording the viewer fetches (the `url` parameter of its iframe)."""
    seen = [page]
    status, head, _, body = _fetch(server, page, {"Accept-Encoding": "identity"})
    if status != 200:
        raise RuntimeError(f"GET {page} answered {status}")
    links = _Links()
    links.feed(body.decode())
    for url in links.urls:
        path = urljoin(page, url.replace("&amp;", "&"))
        seen.append(path)
        if urlsplit(path).path == "/viewer/":
            recording = re.search(r"[?&]url=([^&]+)", path)
            if recording:
                from urllib.parse import unquote

                seen.append(urlsplit(unquote(recording.group(1))).path)
            seen += ["/viewer/re_viewer.js", "/viewer/re_viewer_bg.wasm"]
    return list(dict.fromkeys(seen))


def transfer(server: Any, paths: list[str], encodings: str,
             validators: dict[str, str] | None = None) -> tuple[int, dict[str, int], dict[str, str]]:
    """Bytes on the wire for GETs of `paths` (total, per path) and the ETags seen. With `validators` (path →
    ETag) each request is conditional, as a browser's revisit is; a path whose response was marked
    `immutable` is not requested again (a browser serves it from its cache)."""
    total, per, etags = 0, {}, {}
    for path in paths:
        etag = (validators or {}).get(path)
        if etag == "immutable":
            per[path] = 0
            continue
        headers = {"Accept-Encoding": encodings, **({"If-None-Match": etag} if etag else {})}
        status, head, wire, body = _fetch(server, path, headers)
        if status not in (200, 304):
            raise RuntimeError(f"GET {path} answered {status}")
        if status == 200:
            _decoded(body, head.get("content-encoding"))  # must decode: the encoding is real
        per[path] = wire
        total += wire
        if "immutable" in head.get("cache-control", ""):
            etags[path] = "immutable"
        elif "etag" in head:
            etags[path] = head["etag"]
    return total, per, etags


def bench_page_weight(ctx: Any) -> dict[str, Any]:
    """Bytes a browser receives for a session page (HTML, CSS, JS, plotly.js, the Rerun viewer's JS and wasm, the
    recording): first visit with a browser's Accept-Encoding against the same requests uncompressed (what the
    server sent before it compressed, for every visit), and a revisit with the validators of the first."""
    from bench.fixtures import data_dir, stored_session
    from bench.server import Server

    s = ctx.sizes
    settings = data_dir(ctx.root, "page-weight")
    sid = stored_session(settings, s.weight_locations, s.weight_views)
    server = Server(settings.data_dir)
    try:
        paths = page_resources(server, f"/sessions/{sid}")
        identity, identity_per, _ = transfer(server, paths, "identity")
        first, first_per, validators = transfer(server, paths, BROWSER_ENCODINGS)
        revisit, revisit_per, _ = transfer(server, paths, BROWSER_ENCODINGS, validators)
    finally:
        server.stop()
        shutil.rmtree(settings.data_dir, ignore_errors=True)
    mib = 2**20
    return result(11, f"bytes transferred for a session page ({s.weight_locations} locations × {s.weight_views} "
                  "views): first visit, browser encodings", first / identity, "× uncompressed", "<= 0.5",
                  f"the same {len(paths)} requests uncompressed, {identity / mib:.1f} MiB (what every visit cost "
                  "before)", 1, None, uncompressed_mib=round(identity / mib, 2), first_visit_mib=round(first / mib, 2),
                  revisit_mib=round(revisit / mib, 3), revisit_ratio=round(revisit / identity, 4),
                  per_resource_kib={p: [round(identity_per[p] / 1024, 1), round(first_per[p] / 1024, 1),
                                        round(revisit_per[p] / 1024, 1)] for p in paths},
                  per_resource_columns="uncompressed, first visit, revisit (KiB)")


#: Commands whose start-up is measured, with the baseline `python -c pass` in the same rounds.
STARTUP_COMMANDS = {"--help": ["--help"], "--version": ["--version"], "calibrate --help": ["calibrate", "--help"],
                    "convert --help": ["convert", "--help"]}


def bench_cli_startup(ctx: Any) -> dict[str, Any]:
    """`vantage --help` as a fresh process (python -m vantage.cli.main) against `python -c pass`, interleaved."""
    s = ctx.sizes

    def run(args: list[str]) -> None:
        subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    base = [sys.executable, "-m", "vantage.cli.main"]
    pairs = {name: interleave(lambda a=args: run([*base, *a]), lambda: run([sys.executable, "-c", "pass"]),
                              s.startup_repeats) for name, args in STARTUP_COMMANDS.items()}
    main = pairs["--help"]
    st = summary(main.ratios())
    return result(12, "CLI start-up, `vantage --help` as a new process", st["median"], "× python -c pass", "<= 10",
                  f"`python -c pass`, median {summary(main.baseline_s)['median'] * 1e3:.0f} ms", s.startup_repeats, st,
                  median_ms={name: round(summary(p.candidate_s)["median"] * 1e3, 1) for name, p in pairs.items()},
                  ratio={name: round(summary(p.ratios())["median"], 2) for name, p in pairs.items()})


# --- 18 and 19: the demo's session page in headless Chromium --------------------------------------------------

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
#: Where the static copy of the page is served from by the same server (`static_app`).
STATIC_PREFIX = "/bench-static"


def demo_data(root: Path) -> tuple[Path, int]:
    """A data dir holding the `make demo` session (6 locations × 8 stops, rendered and imported once by
    `vantage.cli.sessions.seed_demo` in a subprocess, then kept in `root/demo-data`); (data dir, session id)."""
    data = root / "demo-data"
    marker = data / "bench-demo.json"
    if marker.exists():
        return data, int(json.loads(marker.read_text())["session_id"])
    shutil.rmtree(data, ignore_errors=True)
    data.mkdir(parents=True)
    code = "from vantage.cli.sessions import seed_demo; print('DEMO', seed_demo())"
    proc = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, VANTAGE_DATA_DIR=str(data),
                                                                  VANTAGE_DATABASE_URL=""),
                          capture_output=True, text=True, check=True)
    sid = int(next(line.split()[1] for line in proc.stdout.splitlines() if line.startswith("DEMO ")))
    marker.write_text(json.dumps({"session_id": sid}))
    return data, sid


def static_app() -> Any:
    """The app, with the directory VANTAGE_BENCH_STATIC served under /bench-static: the baseline page comes from
    the same server (same middleware, same compression) as the page it is compared with."""
    from fastapi.staticfiles import StaticFiles

    from vantage.api.app import create_app

    app = create_app()
    app.mount(STATIC_PREFIX, StaticFiles(directory=os.environ["VANTAGE_BENCH_STATIC"]), name="bench_static")
    return app


def static_twin(html: str) -> str:
    """The page without any script (no chart, no plotly.js), padded with a comment to the same number of bytes:
    what a static page of the same size costs to show, headline (`elementtiming="headline"`) included."""
    bare = re.sub(r"<script\b[^>]*>.*?</script>", "", html, flags=re.S)
    pad = len(html.encode()) - len(bare.encode()) - len("<!---->")
    return bare.replace("</body>", f"<!--{'x' * max(pad, 0)}--></body>")


#: Resolves with the render time (ms from navigation start) of the element marked elementtiming="headline"
#: (rejects when none is painted within 5 minutes).
HEADLINE_MS = """() => new Promise((resolve, reject) => {
  setTimeout(() => reject(new Error("no element with elementtiming=headline painted in 300 s")), 300000);
  new PerformanceObserver((list) => {
    const e = list.getEntries().find((x) => x.identifier === "headline");
    if (e) resolve(e.renderTime || e.loadTime);
  }).observe({ type: "element", buffered: true });
})"""

#: Resolves after two animation frames.
NEXT_FRAMES = "() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))"

#: Bytes received for the document and every resource so far (transferSize: headers and encoded body).
BYTES_SO_FAR = """() => performance.getEntriesByType("navigation").concat(performance.getEntriesByType("resource"))
  .reduce((n, e) => n + e.transferSize, 0)"""


def headline_ms(browser: Any, url: str) -> float:
    """Milliseconds from navigation start to the paint of the headline, in a fresh context (nothing cached)."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        page = context.new_page()
        page.goto(url, wait_until="commit", timeout=300_000)
        return float(page.evaluate(HEADLINE_MS))
    finally:
        context.close()


def bytes_before_viewer(browser: Any, url: str) -> dict[str, Any]:
    """Bytes a first visit receives for the page scrolled to its end and every chart drawn (those in closed
    sections too), the 3D panel closed."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        page = context.new_page()
        viewer: list[str] = []
        page.on("request", lambda r: viewer.append(r.url) if "/viewer/" in r.url else None)
        page.goto(url, wait_until="load", timeout=300_000)
        page.wait_for_selector("body[data-charts-ready='1']", timeout=120_000)
        at_load = int(page.evaluate(BYTES_SO_FAR))
        height = int(page.evaluate("document.body.scrollHeight"))
        for y in range(0, height + 800, 600):  # as a reader scrolls: each chart drawn as it comes into view
            page.evaluate(f"window.scrollTo(0, {y})")
            page.evaluate(NEXT_FRAMES)  # the IntersectionObserver delivers with the next frame
        page.evaluate("() => window.vantageLazy.drawAll()")  # and those in closed sections, as if each were opened
        page.wait_for_load_state("networkidle")
        return {"bytes": int(page.evaluate(BYTES_SO_FAR)), "at_load": at_load, "viewer_requests": len(viewer),
                "charts": int(page.evaluate("document.querySelectorAll('.js-plotly-plot').length"))}
    finally:
        context.close()


def _chromium_page_bench(ctx: Any) -> dict[str, Any]:
    """Both browser figures of the demo's session page, measured once per run (18 and 19 share it)."""
    if "chromium_page" in ctx.cache:
        return ctx.cache["chromium_page"]
    from playwright.sync_api import sync_playwright

    from bench.fixtures import data_dir, stored_session
    from bench.server import Server

    if ctx.quick:  # a tiny stored session instead of the demo (rendering the demo takes minutes)
        settings = data_dir(ctx.root, "chromium-page")
        data, sid = settings.data_dir, stored_session(settings, 2, 3)
    else:
        data, sid = demo_data(ctx.root)
    static = Path(ctx.root) / "chromium-static"
    static.mkdir(parents=True, exist_ok=True)
    server = Server(data, app="bench.frontend:static_app", env={"VANTAGE_BENCH_STATIC": str(static)})
    try:
        page = f"/sessions/{sid}"
        status, html = server.get(page)
        if status != 200:
            raise RuntimeError(f"GET {page} answered {status}")
        (static / "page.html").write_text(static_twin(html.decode()))
        base = f"http://127.0.0.1:{server.port}"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            try:
                weight = bytes_before_viewer(browser, base + page)
                pairs = interleave(lambda: None, lambda: None, ctx.sizes.headline_repeats,
                                   candidate_time=lambda: headline_ms(browser, base + page) / 1e3,
                                   baseline_time=lambda: headline_ms(browser, f"{base}{STATIC_PREFIX}/page.html") / 1e3)
            finally:
                browser.close()
    finally:
        server.stop()
    out = {"weight": weight, "pairs": pairs, "html_bytes": len(html), "session": "demo" if not ctx.quick else "2×3"}
    ctx.cache["chromium_page"] = out
    return out


def bench_bytes_before_viewer(ctx: Any) -> dict[str, Any]:
    """Bytes a first visit to the demo's session page receives, scrolled to the end (every chart drawn), with the
    3D panel (the Rerun viewer) never opened. Absolute, against the issue's 2.5 MB."""
    m = _chromium_page_bench(ctx)
    w = m["weight"]
    return result(18, f"bytes before the 3D panel is opened, {m['session']} session page, first visit scrolled to the "
                  "end (headless Chromium)", w["bytes"] / 1e6, "MB", "<= 2.5",
                  "— (absolute; transferSize of the document and every resource)", 1, None,
                  bytes_at_load=w["at_load"], charts_drawn=w["charts"], viewer_requests=w["viewer_requests"])


def bench_time_to_headline(ctx: Any) -> dict[str, Any]:
    """Time from navigation start to the headline's paint (Element Timing) on the session page, against the same
    for a static page of the same byte size (the page without its scripts) from the same server; fresh contexts."""
    m = _chromium_page_bench(ctx)
    pairs = m["pairs"]
    st = summary(pairs.ratios())
    return result(19, f"time to the headline, {m['session']} session page (headless Chromium, nothing cached)",
                  st["median"], "× static page", "<= 3",
                  f"a static page of the same {m['html_bytes']} bytes from the same server, median "
                  f"{summary(pairs.baseline_s)['median'] * 1e3:.0f} ms", ctx.sizes.headline_repeats, st,
                  page_ms=round(summary(pairs.candidate_s)["median"] * 1e3, 1),
                  static_ms=round(summary(pairs.baseline_s)["median"] * 1e3, 1))
