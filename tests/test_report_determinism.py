"""A report is a pure function of the stored inputs and the analysis options: the same bytes after a
re-solve and its undo, after an export is imported again, and whether the import ran with 1 or 2 workers
(through the real API and job runner, on simulated sessions with bursts, so the filter study and its cost
model are in it)."""

from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from tests.conftest import SCRIPT_HEADERS
from tests.sessions_support import exclude_views, wait_for_job
from vantage.api.app import create_app

pytestmark = [pytest.mark.slow, pytest.mark.postgres]


def _import(client, data: bytes) -> int:
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")})
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    return int(r.json()["session_id"])


def _canonical(report: dict) -> bytes:
    """The report's bytes without what names the stored copy (ids, the creation time), keys sorted."""
    r = json.loads(json.dumps(report))
    for key in ("id", "created_at", "is_demo"):
        r["session"].pop(key)
    for loc in r["locations"]:
        loc.pop("id")
    return json.dumps(r, sort_keys=True, ensure_ascii=False).encode()


def test_the_same_inputs_give_the_same_report_bytes(client, simulated, migrated) -> None:
    _, zip_path = simulated(locations=4, stops=5, burst=8)
    sid = _import(client, zip_path.read_bytes())
    url = f"/api/v1/sessions/{sid}/report"
    first = client.get(url)
    assert first.status_code == 200
    report = first.json()
    assert all(loc["filters"] for loc in report["locations"])  # the filter study (and its costs) is in it
    # a re-solve and its undo: the stored inputs are the same again, so is every byte of the report
    job, changed = exclude_views(client, sid, "LOC2", ["02"])
    assert job["status"] == "done" and [v["stop"] for v in changed["views"] if v["excluded"]] == ["02"]
    assert client.get(url).content != first.content  # the exclusion did change the report
    assert exclude_views(client, sid, "LOC2", [])[0]["status"] == "done"
    again = client.get(url)
    assert again.content == first.content
    # export → import: a new session of the same inputs gives the same report (ids and time aside)
    exported = client.get(f"/api/v1/sessions/{sid}/export.zip")
    assert exported.status_code == 200
    copy = _import(client, exported.content)
    assert _canonical(client.get(f"/api/v1/sessions/{copy}/report").json()) == _canonical(report)


def test_one_and_two_workers_give_the_same_report_bytes(migrated, simulated) -> None:
    # 3 locations: the import solves them on up to `workers` threads, detects on `workers` processes and
    # runs the burst studies on `workers` threads; the order results come back in must not show
    _, zip_path = simulated(locations=3, stops=5, burst=4)
    reports = {}
    for workers in (1, 2):  # one app at a time: its job runner is the only one taking the import
        with TestClient(create_app(migrated.model_copy(update={"workers": workers})),
                        headers=dict(SCRIPT_HEADERS)) as client:
            sid = _import(client, zip_path.read_bytes())
            reports[workers] = client.get(f"/api/v1/sessions/{sid}/report").json()
    assert all(loc["filters"] for loc in reports[1]["locations"])
    assert _canonical(reports[1]) == _canonical(reports[2])
