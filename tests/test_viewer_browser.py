"""The session's 3D page in a real browser: the Rerun web viewer, served by Vantage itself, renders the scene, and
the status line over it goes once the recording has arrived."""

from __future__ import annotations

import io
import time

import numpy as np
import pytest
from PIL import Image

from tests.browser_support import chromium_page, live_server  # noqa: F401
from tests.conftest import ARTIFACTS_DIR
from tests.factories import make_synthetic_session

pytestmark = pytest.mark.browser


def test_session_viewer_page_renders_the_scene(live_server, chromium_page, db_factory) -> None:  # noqa: F811
    synthetic = make_synthetic_session(db_factory, live_server.settings.data_dir)
    page = chromium_page
    fetched: dict[str, int] = {}
    page.on("response", lambda r: fetched.__setitem__(r.url.split("?")[0], r.status))
    page.goto(f"{live_server.url}/sessions/{synthetic.session_id}/viewer", wait_until="load")
    frame = page.frame_locator("#rerun-viewer")
    canvas = frame.locator("#the_canvas_id")
    canvas.wait_for(state="visible", timeout=90_000)  # shown once the wasm app has started
    rrd_url = f"{live_server.url}/api/v1/sessions/{synthetic.session_id}/recording.rrd"
    deadline = time.monotonic() + 60
    while fetched.get(rrd_url) != 200 and time.monotonic() < deadline:
        page.wait_for_timeout(250)
    assert fetched.get(rrd_url) == 200, f"the viewer did not load the recording; fetched {fetched}"
    assert fetched.get(f"{live_server.url}/viewer/re_viewer_bg.wasm") == 200
    # the status line over the viewer goes once the viewer has the whole recording (viewer.js)
    page.locator(".rerun-loading").wait_for(state="hidden", timeout=60_000)
    # The .rrd is decoded and drawn under software GL in its own time: screenshots until the scene shows.
    # A loading screen or an empty viewer is nearly flat; the scene (frustums, boards, images, charts) is not.
    deadline = time.monotonic() + 120
    while True:
        png = canvas.screenshot(timeout=120_000)
        pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64)
        colours = len(np.unique(pixels.reshape(-1, 3).astype(np.uint8), axis=0))
        if (pixels.std() > 12 and colours > 300) or time.monotonic() > deadline:
            break
        page.wait_for_timeout(500)
    # (its page is busy drawing under software GL: a read of its text may wait for a frame to finish)
    assert "Rerun has crashed" not in frame.locator("body").inner_text(timeout=120_000)
    ARTIFACTS_DIR.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS_DIR / "viewer_session.png").write_bytes(png)
    assert pixels.shape[0] > 300 and pixels.shape[1] > 600
    assert pixels.std() > 12 and colours > 300, (pixels.std(), colours, page.console_lines[-20:])
