"""Simulated session zips for the service, API and browser tests, and job polling."""

from __future__ import annotations

import io
import time
import zipfile
from pathlib import Path
from typing import Any

from vantage.core.simulate import Scenario, simulate_session, with_overrides


def make_simulated_session(root: Path, locations: int = 3, stops: int = 6, burst: int | None = None,
                           path: str = "pickplace", seed: int = 4, robot: bool = False,
                           mount: str | None = None) -> tuple[Path, Path]:
    """(session folder, zip of it) of a simulated session under `root`; deterministic for the arguments."""
    folder = root / (f"sim-l{locations}-s{stops}-b{burst or 0}-{path}-{seed}{'-robot' if robot else ''}"
                     f"{'-' + mount if mount else ''}")
    zip_path = folder.with_suffix(".zip")
    if not zip_path.exists():
        scenario = with_overrides(Scenario(), locations=locations, stops=stops, burst=burst, path=path,
                                  robot=robot or None, mount=mount)
        simulate_session(scenario, folder, seed, zip_output=True, workers=1)
    return folder, zip_path


def wait_for_job(client, job_url: str, timeout_s: float = 180.0) -> dict:
    """Poll a job until it is done or failed; return its JSON."""
    deadline = time.monotonic() + timeout_s
    job: dict = {}
    while time.monotonic() < deadline:
        job = client.get(job_url).json()
        if job["status"] in ("done", "failed"):
            return job
        time.sleep(0.1)
    raise AssertionError(f"job {job_url} not finished after {timeout_s} s: {job}")


def exclude_views(client, session_id: int, label: str, stops: list[str]) -> tuple[dict, dict]:
    """Re-solve `label` with `stops` excluded through the API (202 + job) and wait for the job; return
    (the finished job, the location of the session's report afterwards)."""
    r = client.put(f"/api/v1/sessions/{session_id}/locations/{label}/excluded", json={"stops": stops})
    assert r.status_code == 202, r.text
    accepted = r.json()
    assert accepted["label"] == label and accepted["excluded"] == list(dict.fromkeys(stops)), accepted
    job = wait_for_job(client, accepted["job_url"])
    report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    return job, next(loc for loc in report["locations"] if loc["label"] == label)


def zip_of(files: dict[str, bytes | str]) -> bytes:
    """A zip archive holding `files` (name in the archive → bytes, or text written as UTF-8)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def post_extension(client: Any, session_id: int, files: dict[str, bytes | str]) -> Any:
    """POST a zip of `files` as an extension of session `session_id`; the response (202 with the job, or a 4xx)."""
    return client.post(f"/api/v1/sessions/{session_id}/extend",
                       files={"archive": ("x.zip", zip_of(files), "application/zip")})
