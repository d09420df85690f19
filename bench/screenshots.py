"""The README's screenshots, taken from the real pages: `python -m bench.screenshots`.

Serves the `make demo` session (rendered and imported once into bench/out/demo-data, as benchmarks 18 and 19
use it) with a real uvicorn, opens the upload page, the session page and the session's report document in
Debian's headless Chromium, and writes docs/img/upload.png, session.png and report.png: the first screen of
each (1200 CSS px wide), reduced to a 64-colour palette so that each stays under 150 KB.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any

from bench.frontend import CHROMIUM, CHROMIUM_ARGS, demo_data

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "docs" / "img"
VIEWPORT = {"width": 1200, "height": 760}
MAX_BYTES = 150 * 1024


def small_png(png: bytes, colours: int = 64) -> bytes:
    """`png` reduced to a palette of `colours` (text and flat charts lose nothing visible), optimised."""
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB").quantize(colors=colours, method=Image.Quantize.MEDIANCUT)
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=True)
    return out.getvalue()


def _write(path: Path, png: bytes) -> int:
    data = small_png(png)
    if len(data) > MAX_BYTES:
        raise SystemExit(f"{path.name} is {len(data) / 1024:.0f} KB, over the {MAX_BYTES // 1024} KB the README allows")
    path.write_bytes(data)
    return len(data)


def take(base: str, session_id: int, report_html: str, out: Path) -> dict[str, int]:
    """The three screenshots of the server at `base` (http://127.0.0.1:PORT), into `out`; bytes written each."""
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    sizes: dict[str, int] = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            page: Any = browser.new_context(viewport=VIEWPORT).new_page()
            page.goto(f"{base}/upload", timeout=120_000)
            sizes["upload.png"] = _write(out / "upload.png", page.screenshot(clip={"x": 0, "y": 0, "width": 1200,
                                                                                   "height": 320}))
            page.set_viewport_size({"width": 1200, "height": 1000})  # the headline and the locations table
            page.goto(f"{base}/sessions/{session_id}", timeout=120_000)
            page.wait_for_selector("body[data-charts-ready='1']", timeout=120_000)
            page.wait_for_selector("#dy-chart .main-svg", timeout=60_000)
            sizes["session.png"] = _write(out / "session.png", page.screenshot())
            page.set_viewport_size(VIEWPORT)
            page.set_content(report_html)  # the document is self-contained: inline CSS and SVG charts
            page.evaluate("() => window.scrollTo(0, 0)")
            sizes["report.png"] = _write(out / "report.png", page.screenshot())
        finally:
            browser.close()
    return sizes


def main(argv: list[str] | None = None) -> None:
    from bench.server import Server

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="directory for the PNGs (default docs/img)")
    ap.add_argument("--work", type=Path, default=REPO / "bench" / "out", help="where the demo data dir is kept")
    args = ap.parse_args(argv)
    data, sid = demo_data(args.work)
    server = Server(data)
    try:
        status, body = server.get(f"/api/v1/sessions/{sid}/report.html?d_unit=cm")
        if status != 200:
            raise SystemExit(f"GET the report of session {sid} answered {status}")
        sizes = take(f"http://127.0.0.1:{server.port}", sid, body.decode(), args.out)
    finally:
        server.stop()
    for name, n in sizes.items():
        print(f"{args.out / name}: {n / 1024:.0f} KB")


if __name__ == "__main__":
    main()
