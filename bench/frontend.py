"""Benchmarks 9 and 10: what a session page costs on the wire, and how fast the CLI starts.

Top-level imports stay light (see bench/run.py).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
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
