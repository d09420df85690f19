"""The figures of the four analysis use cases (import, extension, re-solve after an exclusion, added calibration)
on one demo-like session (3 locations, 6 stops, bursts, a tracker) and one robot session, through the API.

`tests/test_pipeline_equivalence.py` checks that the use cases agree with each other; the same `run_flows` run
on two checkouts (`python -m tests.pipeline_figures OUT.json` in each) shows that a refactoring of the
orchestration left every figure as it was.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tests.sessions_support import make_simulated_session, wait_for_job, zip_of

#: Keys whose values are timings, identities or times, not figures of the analysis; and the filter study's
#: recommendation (`best`, `is_best`, a location's `best_filter`): the cheapest filter within the leader's
#: noise, decided by the costs this machine measured while it ran.
NOT_FIGURES = {"cost_ms", "cost_ratio", "decode_ms", "id", "session_id", "created_at", "updated_at", "imported_at",
               "job_url", "url", "image_url", "thumbnail_url", "seconds", "elapsed_s", "best", "is_best",
               "best_filter"}


#: A bound on one job (an extension under a shared model re-solves and restudies every location), not a figure.
JOB_TIMEOUT_S = 1200.0


def _costed(parent: dict[str, Any], key: str, value: Any) -> bool:
    """Whether `parent[key]` is decided by measured costs: a filter study's `basis` (it quotes ms per frame), the
    recommended filter of the session (`filter_recommendation`, the recommendation's `filter` object)."""
    return (key == "basis" and "leader" in parent) or key == "filter_recommendation" or (
        key == "filter" and isinstance(value, dict))


def figures(doc: Any) -> Any:
    """`doc` (a report, or part of one) without timings, ids, times and URLs; floats rounded to 10 significant
    digits (same inputs through the same maths agree to the last bit; the rounding only keeps the JSON short)."""
    if isinstance(doc, dict):
        return {k: figures(v) for k, v in sorted(doc.items())
                if k not in NOT_FIGURES and not k.endswith(("_at", "_url")) and not _costed(doc, k, v)}
    if isinstance(doc, list):
        return [figures(v) for v in doc]
    if isinstance(doc, float) and math.isfinite(doc) and doc != 0.0:
        return float(f"{doc:.10g}")
    return doc


def folder_files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != "ground_truth.json"}


def report(client: Any, session_id: int) -> dict[str, Any]:
    r = client.get(f"/api/v1/sessions/{session_id}/report")
    assert r.status_code == 200, r.text
    return dict(r.json())


def import_zip(client: Any, data: bytes) -> int:
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"], JOB_TIMEOUT_S)
    assert job["status"] == "done", job
    return int(r.json()["session_id"])


def extend_zip(client: Any, session_id: int, data: bytes) -> None:
    r = client.post(f"/api/v1/sessions/{session_id}/extend", files={"archive": ("e.zip", data, "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"], JOB_TIMEOUT_S)
    assert job["status"] == "done", job


def exclude(client: Any, session_id: int, label: str, stops: list[str]) -> None:
    r = client.put(f"/api/v1/sessions/{session_id}/locations/{label}/excluded", json={"stops": stops})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"], JOB_TIMEOUT_S)
    assert job["status"] == "done", job


def add_calibration(client: Any, session_id: int, source: str, label: str, d_mm: float) -> None:
    """Add location `label` from the OpenCV export of location `source` (its model and per-view extrinsics)."""
    text = client.get(f"/api/v1/sessions/{session_id}/locations/{source}/calibration", params={"format": "opencv"})
    assert text.status_code == 200, text.text
    r = client.post(f"/api/v1/sessions/{session_id}/locations", data={"label": label, "d_mm": str(d_mm)},
                    files={"file": ("cal.yml", text.content, "application/x-yaml")})
    assert r.status_code == 201, r.text


#: The demo-like session (3 locations on the rail, 6 stops, 2-frame bursts, a tracker) and the robot one.
DEMO_LIKE = {"locations": 3, "stops": 6, "burst": 2}
ROBOT_LIKE = {"locations": 3, "stops": 8, "robot": True}


def run_flows(client: Any, make: Callable[..., tuple[Path, Path]]) -> dict[str, Any]:
    """Every use case once, each on a session of its own (`make(**kwargs)` → the simulated session's folder and
    zip); returns name → the report's figures."""
    out: dict[str, Any] = {}
    files = folder_files(make(**DEMO_LIKE)[0])
    manifest = json.loads(files["session.json"])

    sid = import_zip(client, zip_of(files))
    out["import"] = figures(report(client, sid))
    exclude(client, sid, "LOC2", ["03"])
    out["resolve"] = figures(report(client, sid))
    exclude(client, sid, "LOC2", [])
    out["resolve_back"] = figures(report(client, sid))
    add_calibration(client, sid, "LOC1", "LOC9", 900.0)
    out["add_calibration"] = figures(report(client, sid))

    first = {k: v for k, v in files.items() if k.startswith(("LOC1/", "LOC2/"))}
    first["session.json"] = json.dumps({**manifest, "locations": manifest["locations"][:2]}).encode()
    sid = import_zip(client, zip_of(first))
    ext = {k: v for k, v in files.items() if k.startswith("LOC3/")}
    ext["session.json"] = json.dumps({"format": "vantage-session/1", "locations": manifest["locations"][2:]}).encode()
    ext["tracker.csv"] = files["tracker.csv"]
    extend_zip(client, sid, zip_of(ext))
    out["extend"] = figures(report(client, sid))

    sid = import_zip(client, zip_of(folder_files(make(**ROBOT_LIKE)[0])))
    out["robot_import"] = figures(report(client, sid))
    exclude(client, sid, "LOC2", ["02"])
    out["robot_resolve"] = figures(report(client, sid))
    exclude(client, sid, "LOC2", [])
    out["robot_resolve_back"] = figures(report(client, sid))
    return out


def main(out_path: str) -> None:
    """Run the flows on a fresh data folder and SQLite database and write their figures to `out_path`."""
    import tempfile

    from fastapi.testclient import TestClient

    from vantage.api.app import create_app
    from vantage.settings import Settings
    from vantage.store import migrate

    with tempfile.TemporaryDirectory(prefix="vantage-figures-") as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", database_url=None)
        settings.ensure_data_dir()
        migrate.upgrade(settings.resolved_database_url)
        with TestClient(create_app(settings), headers={"X-Requested-With": "vantage"}) as client:
            found = run_flows(client, lambda **kwargs: make_simulated_session(Path(tmp) / "sessions", **kwargs))
    Path(out_path).write_text(json.dumps(found, indent=1, sort_keys=True))


if __name__ == "__main__":
    main(sys.argv[1])
