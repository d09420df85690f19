"""A real uvicorn serving the app for the HTTP benchmarks (the placements API, the page weight)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class Server:
    """A real uvicorn serving the app on 127.0.0.1 in a subprocess."""

    def __init__(self, data: Path, app: str = "vantage.api.app:create_app", env: dict[str, str] | None = None) -> None:
        """`app`: the factory uvicorn calls (module:function); `env`: more environment for the server process."""
        self.port = _free_port()
        env = dict(os.environ, VANTAGE_DATA_DIR=str(data), VANTAGE_DATABASE_URL="", **(env or {}))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", app, "--factory", "--host", "127.0.0.1",
             "--port", str(self.port), "--log-level", "warning", "--no-access-log"], env=env, cwd=BENCH_DIR.parent)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if self.get("/api/v1/health")[0] == 200:
                    return
            except OSError:
                time.sleep(0.2)
        self.stop()
        raise RuntimeError("uvicorn did not answer /api/v1/health within 120 s")

    def connection(self):
        import http.client

        return http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)

    def get(self, path: str, conn: Any = None) -> tuple[int, bytes]:
        c = conn or self.connection()
        c.request("GET", path)
        r = c.getresponse()
        body = r.read()
        if conn is None:
            c.close()
        return r.status, body

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
