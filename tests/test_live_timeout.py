"""The live Rerun stream (`vantage_viewer.live`) waits at most VANTAGE_RERUN_TIMEOUT_S on an endpoint that
accepts connections and never answers, once, and the import goes on without it.

Without the handshake check the SDK connects to such an endpoint and its disconnect (and the process's exit)
waits for ever; each call here runs on a thread joined with a generous bound, so a hang fails the test
rather than stalling it.
"""

from __future__ import annotations

import logging
import socket
import threading
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.conftest import SCRIPT_HEADERS
from tests.sessions_support import wait_for_job
from vantage.api.app import create_app
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.settings import Settings
from vantage_viewer import live as live_mod
from vantage_viewer.live import LiveStream

HANG_BOUND_S = 60.0  # far above the 0.3 s timeout: only a hang reaches it
#: The bound of a whole import (seconds idle, minutes on a loaded machine) and its server's shutdown: a hang on
#: the silent endpoint lasts for ever, so the bound only has to stay above the slowest machine's honest run.
IMPORT_BOUND_S = 600.0


@pytest.fixture
def silent_url() -> Iterator[str]:
    """A TCP endpoint that accepts every connection and never sends a byte."""
    server = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        server.settimeout(0.1)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except TimeoutError:
                continue
            except OSError:
                return

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield f"rerun+http://127.0.0.1:{server.getsockname()[1]}/proxy"
    stop.set()
    thread.join(timeout=5)
    for conn in held:
        conn.close()
    server.close()


def _bounded(fn: Callable[[], Any], bound_s: float = HANG_BOUND_S) -> None:
    thread = threading.Thread(target=fn, daemon=True)
    thread.start()
    thread.join(bound_s)
    assert not thread.is_alive(), f"{fn} still waits on the silent endpoint after {bound_s:g} s"


def test_a_silent_endpoint_is_tried_once_and_dropped(silent_url, monkeypatch, caplog) -> None:
    probes: list[str] = []
    real_probe = live_mod.probe

    def counted(url: str, timeout_s: float) -> None:
        probes.append(url)
        real_probe(url, timeout_s)

    monkeypatch.setattr(live_mod, "probe", counted)
    camera = CameraModel(fx=800.0, fy=800.0, cx=320.0, cy=240.0, dist=np.zeros(5), dist_model="k1k2p1p2k3",
                         image_size=(640, 480))
    stream = LiveStream(silent_url, session_id=7, board=Board(9, 6, 20.0), timeout_s=0.3)

    def use() -> None:
        stream.log_location("LOC1", camera)
        stream.log_location("LOC2", camera)
        stream.flush()
        stream.close()

    with caplog.at_level(logging.WARNING, logger="vantage_viewer.live"):
        _bounded(use)
    assert probes == [silent_url]  # once: later calls do not try again
    assert stream.dropped is not None and "did not answer within 0.3 s" in stream.dropped
    assert not isinstance(stream.rec, live_mod.rr.RecordingStream)  # the SDK never connected to it
    warnings = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    assert len(warnings) == 1 and silent_url in warnings[0], warnings
    assert [loc.label for loc in stream.session.locations] == ["LOC1", "LOC2"]  # the calls still did their part


def test_the_probe_names_a_refused_and_a_silent_endpoint() -> None:
    with socket.create_server(("127.0.0.1", 0)) as unused:
        port = unused.getsockname()[1]
    with pytest.raises(OSError):
        live_mod.probe(f"rerun+http://127.0.0.1:{port}/proxy", 0.3)  # nobody listens: refused at once
    with socket.create_server(("127.0.0.1", 0)) as server:
        url = f"rerun+http://127.0.0.1:{server.getsockname()[1]}/proxy"  # the backlog accepts; nobody answers
        with pytest.raises(TimeoutError, match="did not answer within 0.3 s"):
            live_mod.probe(url, 0.3)


@pytest.mark.slow  # a real import
def test_an_import_streaming_to_a_silent_endpoint_goes_on(silent_url, migrated: Settings, simulated,
                                                          caplog) -> None:
    settings = migrated.model_copy(update={"rerun_url": silent_url, "rerun_timeout_s": 0.3})
    zip_path = simulated()[1]
    outcome: dict[str, Any] = {}

    def run() -> None:
        with TestClient(create_app(settings), headers=dict(SCRIPT_HEADERS)) as client:
            r = client.post("/api/v1/sessions/import",
                            files={"archive": (zip_path.name, zip_path.read_bytes(), "application/zip")})
            outcome["job"] = wait_for_job(client, r.json()["job_url"])

    with caplog.at_level(logging.WARNING, logger="vantage_viewer.live"):
        _bounded(run, IMPORT_BOUND_S)  # the import, and the server's shutdown after it
    assert outcome["job"]["status"] == "done", outcome
    dropped = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    assert len(dropped) == 1 and "did not answer within 0.3 s" in dropped[0], dropped
