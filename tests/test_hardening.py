"""Hardening, round two: what an outside test of the running server still got through — a hostile page, a
hostile file, a careless user — each as a case against the real API, database and processes (the upload
cases of the same round are rows of `tests/test_bad_input.py`'s matrix).

1 YAML alias bombs and huge quoted values; blocking work on the event loop. 2 cross-origin writes without
a token. 4 non-finite numbers in and out. 5 lengths, depths, integers and sizes past what the database or
the parsers take. 6 detection workers outliving a killed server. 7 ids handed out twice. 8 board and
camera rows left behind. 9 PNGs with bytes after IEND.
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from sqlalchemy import func, select, text

from tests.conftest import SCRIPT_HEADERS
from tests.factories import make_synthetic_session
from tests.sessions_support import wait_for_job
from vantage.api.app import create_app
from vantage.core.camera_model import CameraModel
from vantage.core.formats import _yaml, write_model
from vantage.errors import InvalidInputError
from vantage.services import calibrations
from vantage.services.cleanup import collect_garbage
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine
from vantage.store.files import image_dimensions
from vantage.store.models import BoardSpec, Camera, CameraLocation, TrackerReading
from vantage.store.models import Session as SessionRow

#: An error body, a detail quoting input included, stays below this many bytes (a message is at most 2000
#: characters, `vantage.errors.MAX_MESSAGE_CHARS`).
SMALL_BODY = 2600
MODEL = CameraModel(fx=800.0, fy=801.0, cx=319.5, cy=239.5, dist=np.array([0.1, -0.05, 0.0, 0.0, 0.01]),
                    dist_model="k1k2p1p2k3", image_size=(640, 480))


def _strict_json(body: str) -> object:
    """json.loads that refuses NaN and Infinity, as JSON.parse in a browser does."""
    def refuse(name: str) -> None:
        raise ValueError(f"not JSON: {name}")
    return json.loads(body, parse_constant=refuse)


def _seeded(db_factory, data_dir: Path) -> int:
    return make_synthetic_session(db_factory, data_dir, locations=("LOC1", "LOC2")).session_id


def _add_location(client: TestClient, session_id: int, data: bytes | str, fmt: str | None, name: str = "cal.yaml",
                  **form: str):
    fields = {"label": "LOC7", "d_mm": "100", **({"format": fmt} if fmt else {}), **form}
    return client.post(f"/api/v1/sessions/{session_id}/locations", data=fields,
                       files={"file": (name, data if isinstance(data, bytes) else data.encode())})


# --- 1: YAML aliases, quoted values, the event loop ---------------------------------------------------------


def _alias_bomb(levels: int) -> str:
    """`a0: &a0 [x × 10]`, then each level a list of ten aliases of the one before: 10**levels leaves."""
    lines = ["a0: &a0 [" + ",".join(["x"] * 10) + "]"]
    lines += [f"a{i}: &a{i} [" + ",".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def _ros_with(value_yaml: str, field: str = "distortion_coefficients") -> str:
    text = write_model(MODEL, "ros")
    return re.sub(rf"^{field}:.*?(?=^\w)", f"{field}: {value_yaml}\n", text, count=1, flags=re.M | re.S)


def test_a_yaml_alias_bomb_is_refused_without_expanding_it() -> None:
    bomb = _alias_bomb(9)  # 10**9 leaves once expanded; ≈ 400 bytes of text
    assert len(bomb) < 600
    with pytest.raises(InvalidInputError, match=r"line 2: alias \*'a0' refused: YAML aliases are not accepted"):
        _yaml.loads(bomb)
    # Anchors alone (no alias) are harmless and still read; nesting is bounded.
    assert _yaml.loads("a: &x 1\n") == {"a": 1}
    with pytest.raises(InvalidInputError, match="nested deeper than 32 levels"):
        _yaml.loads("[" * 1000 + "]" * 1000)


@pytest.mark.parametrize("fmt", ["ros", "kalibr"])
def test_an_alias_bomb_upload_is_a_small_422(client, db_factory, migrated, fmt: str) -> None:
    session_id = _seeded(db_factory, migrated.data_dir)
    bomb = _alias_bomb(5) + ("camera_matrix: {rows: 3, cols: 3, data: *a4}\ndistortion_model: plumb_bob\n"
                             if fmt == "ros" else "cam0: {intrinsics: *a4}\n")
    response = _add_location(client, session_id, bomb, fmt)
    assert response.status_code == 422, response.text[:500]
    assert "YAML aliases are not accepted" in response.json()["detail"]
    assert len(response.content) < SMALL_BODY
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(CameraLocation)) == 2


@pytest.mark.slow  # set-up > 3 CPU-s (the edit loop's budget); `make test` and CI run it
def test_error_messages_quote_at_most_a_few_hundred_characters(client, db_factory, migrated) -> None:
    session_id = _seeded(db_factory, migrated.data_dir)
    huge = "[" + ", ".join(["'abc'"] * 200_000) + "]"  # a 1.4 MB list of strings where numbers belong
    response = _add_location(client, session_id, _ros_with(f"{{rows: 1, cols: 5, data: {huge}}}"), "ros")
    assert response.status_code == 422
    detail = response.json()["detail"]
    assert "must be a list of numbers, got ['abc', 'abc'" in detail and "..." in detail
    assert len(response.content) < SMALL_BODY
    # FastAPI's own 422 echoes the offending input: cut too.
    response = client.put(f"/api/v1/sessions/{session_id}/locations/LOC1/excluded", json={"stops": "x" * 1_000_000})
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "stops"]
    assert len(response.content) < SMALL_BODY


def test_adding_a_location_from_a_file_runs_off_the_event_loop(client, db_factory, migrated, monkeypatch) -> None:
    """While the service parses (held here until the health check has answered), the server still answers:
    a route doing the work on the event loop would hold the health check until the service gave up."""
    session_id = _seeded(db_factory, migrated.data_dir)
    entered, health_answered = threading.Event(), threading.Event()
    seen: dict[str, bool] = {}
    real = calibrations.add_location_from_calibration

    def held(*args, **kwargs):
        entered.set()
        seen["health answered while the parse ran"] = health_answered.wait(timeout=60)
        return real(*args, **kwargs)

    monkeypatch.setattr(calibrations, "add_location_from_calibration", held)
    result: dict[str, int] = {}
    poster = threading.Thread(target=lambda: result.update(
        status=_add_location(client, session_id, write_model(MODEL, "ros"), "ros").status_code))
    poster.start()
    assert entered.wait(timeout=60)
    assert client.get("/api/v1/health").status_code == 200
    health_answered.set()
    poster.join(timeout=120)
    assert seen == {"health answered while the parse ran": True}
    assert result["status"] == 422  # a model without per-view extrinsics: refused by the real service


# --- 2: cross-origin writes without a token ----------------------------------------------------------------


def _tracker_only_zip(stops: list[str]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("tracker.csv", "stop,x_mm,y_mm,z_mm\n" + "".join(f"{s},{500 + 40 * k},1200,{300 + 25 * k}\n"
                                                                     for k, s in enumerate(stops)))
    return buf.getvalue()


EVIL = "http://evil.example"
CSRF_CASES = [
    # (id, headers, refused)
    ("cross-origin-form", {"Origin": EVIL}, True),
    ("cross-origin-referer-only", {"Referer": EVIL + "/page.html"}, True),
    ("opaque-origin", {"Origin": "null"}, True),
    ("other-port-of-this-host", {"Origin": "http://testserver:8001"}, True),
    ("cross-origin-even-with-the-header", {"Origin": EVIL, "X-Requested-With": "vantage"}, True),
    ("no-origin-no-header", {}, True),
    ("script-with-the-header", {"X-Requested-With": "vantage"}, False),
    ("same-origin-form", {"Origin": "http://testserver"}, False),
    ("same-origin-referer", {"Referer": "http://testserver/upload"}, False),
]


@pytest.mark.parametrize(("headers", "refused"), [c[1:] for c in CSRF_CASES], ids=[c[0] for c in CSRF_CASES])
def test_state_changing_requests_without_a_token_follow_the_same_origin_rule(
        migrated, db_factory, headers: dict[str, str], refused: bool) -> None:
    session_id = _seeded(db_factory, migrated.data_dir)
    with db_factory() as db:
        before = sorted((t.stop_id, t.x_mm) for t in db.scalars(select(TrackerReading)))
    with TestClient(create_app(migrated)) as bare:  # no default headers: exactly what the case sends
        extend = bare.post(f"/api/v1/sessions/{session_id}/extend", headers=headers,
                           files={"archive": ("t.zip", _tracker_only_zip(["01", "02"]), "application/zip")})
        job = wait_for_job(bare, extend.json()["job_url"]) if extend.status_code == 202 else None
        requests = [
            extend,
            bare.post("/api/v1/sessions/import", headers=headers, files={"archive": ("s.zip", b"not a zip")}),
            bare.post("/api/v1/sessions/import", headers={**headers, "Content-Type": "text/plain"}, content=b"x"),
            bare.put(f"/api/v1/sessions/{session_id}/locations/LOC1/excluded", headers=headers,
                     json={"stops": []}),
            bare.delete("/api/v1/sessions/987654", headers=headers),
        ]
        statuses = [r.status_code for r in requests]
        if refused:
            assert statuses == [403] * 5, [r.text for r in requests]
            assert {r.json()["error"] for r in requests} == {"CsrfError"}
        else:
            assert 403 not in statuses, [r.text for r in requests]
            assert job is not None and job["status"] == "done", job["error"]
    with db_factory() as db:
        after = sorted((t.stop_id, t.x_mm) for t in db.scalars(select(TrackerReading)))
    assert (after == before) is refused  # the extension rewrote readings 01 and 02 only when let through


def test_bearer_scripts_need_no_header(migrated, db_factory) -> None:
    token = "a-token-for-the-hardening-tests-0123456789"
    session_id = _seeded(db_factory, migrated.data_dir)
    with TestClient(create_app(migrated.model_copy(update={"token": SecretStr(token)}))) as guarded:
        response = guarded.put(f"/api/v1/sessions/{session_id}/locations/LOC1/excluded", json={"stops": []},
                               headers={"Authorization": f"Bearer {token}"})
        assert response.status_code == 202, response.text
        guarded.headers["Authorization"] = f"Bearer {token}"  # the script polls its job the same way
        assert wait_for_job(guarded, response.json()["job_url"])["status"] == "done"


# --- 4: non-finite numbers ------------------------------------------------------------------------------


def test_a_stored_non_finite_figure_is_sent_as_null(client, db_factory, migrated) -> None:
    """Rows written before input was checked (or an undefined derived figure) never reach a reader as NaN or
    Infinity: the report API and the page's embedded report are strict JSON."""
    session_id = _seeded(db_factory, migrated.data_dir)
    with db_factory() as db, db.begin():
        loc = db.scalars(select(CameraLocation).where(CameraLocation.label == "LOC2")).one()
        loc.delta_y_mean_mm, loc.rms_px = float("inf"), float("nan")
    response = client.get(f"/api/v1/sessions/{session_id}/report")
    assert response.status_code == 200, response.text[:300]
    report = _strict_json(response.text)
    assert isinstance(report, dict)
    page = client.get(f"/sessions/{session_id}")
    assert page.status_code == 200
    embedded = re.search(r'<script id="report-data" type="application/json">(.*?)</script>', page.text, re.S)
    assert embedded is not None
    _strict_json(embedded.group(1))


@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "Infinity"])
def test_non_finite_form_and_query_numbers_are_refused(client, db_factory, migrated, value: str) -> None:
    session_id = _seeded(db_factory, migrated.data_dir)
    response = _add_location(client, session_id, write_model(MODEL, "ros"), "ros", d_mm=value)
    assert response.status_code == 422 and "d_mm" in response.text
    for name in ("max_error_mm", "min_abs_delta_y_mm", "max_abs_delta_y_mm"):
        response = client.get("/api/v1/placements", params={name: value})
        assert response.status_code == 422, (name, response.text)


# --- 5: bounds at the boundary --------------------------------------------------------------------------


@pytest.mark.parametrize(("url", "needle"), [
    ("/api/v1/placements?q=" + "a" * 60_000, "at most 200 characters"),
    ("/api/v1/placements?camera=" + "%25" * 20_000, "at most 200 characters"),
    (f"/api/v1/placements?offset={2**63}", "less than or equal to 2147483647"),
    (f"/api/v1/placements?offset={2**31}", "less than or equal to 2147483647"),
    (f"/placements?page={2**62}", "less than or equal to"),
    ("/api/v1/placements?date_from=9999-12-31T23:59:59-14:00", "outside the years 1 to 9999"),
    ("/api/v1/placements?date_to=0001-01-01T00:00:00%2B14:00", "outside the years 1 to 9999"),
    (f"/api/v1/placements?board={10**30}x8", "at most 1000 inner corners"),
    ("/api/v1/placements?board=11x8@nan", "positive number of mm"),
], ids=["q-60000", "camera-wildcards", "offset-2**63", "offset-2**31", "page-2**62", "date-from-overflow",
        "date-to-underflow", "board-10**30", "board-square-nan"])
def test_out_of_range_query_parameters_are_a_422(client, url: str, needle: str) -> None:
    response = client.get(url)
    assert response.status_code == 422, response.text[:300]
    assert needle in response.text
    assert len(response.content) < SMALL_BODY


def test_an_opencv_matrix_declaring_80_gb_is_refused_before_it_is_allocated(client, db_factory, migrated) -> None:
    session_id = _seeded(db_factory, migrated.data_dir)
    text_ = write_model(MODEL, "opencv")
    bad = re.sub(r"(camera_matrix: !!opencv-matrix\n\s+rows: )3(\n\s+cols: )3", r"\g<1>100000\g<2>100000", text_)
    assert bad != text_
    response = _add_location(client, session_id, bad, "opencv", name="cal.yml")
    assert response.status_code == 422
    assert "declares 100000×100000 values; at most 1000000 are accepted" in response.json()["detail"]


def test_an_extension_entry_name_over_255_bytes_is_a_422(client, db_factory, migrated) -> None:
    session_id = _seeded(db_factory, migrated.data_dir)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("LOC1/bursts/01/" + "f" * 300 + ".png", b"x")
    response = client.post(f"/api/v1/sessions/{session_id}/extend", files={"archive": ("e.zip", buf.getvalue())})
    assert response.status_code == 422, response.text
    assert "name too long (304 bytes in one part" in response.json()["detail"]
    assert not any((migrated.data_dir / "staging").iterdir())


def test_request_bodies_past_16_mib_are_refused_before_they_are_read(client, db_factory, migrated) -> None:
    """A form (whose files FastAPI spools to disk) or a JSON body is read whole before a route sees it."""
    session_id = _seeded(db_factory, migrated.data_dir)
    declared = client.put(f"/api/v1/sessions/{session_id}/locations/LOC1/excluded",
                          content=b'{"stops": ["' + b"x" * (17 << 20) + b'"]}',
                          headers={"content-type": "application/json"})
    assert declared.status_code == 413 and declared.json()["error"] == "PayloadTooLargeError"

    def chunks():
        yield b"--b\r\nContent-Disposition: form-data; name=\"file\"; filename=\"c.yml\"\r\n\r\n"
        for _ in range(40):
            yield b"y" * (1 << 20)

    streamed = client.post(f"/api/v1/sessions/{session_id}/locations", content=chunks(),
                           headers={"content-type": "multipart/form-data; boundary=b"})
    assert streamed.status_code == 413 and "request body over 16 MiB" in streamed.json()["detail"]


# --- 7: ids are never reused ----------------------------------------------------------------------------


def test_the_id_of_a_deleted_session_is_never_handed_out_again(client, db_factory, migrated) -> None:
    first = _seeded(db_factory, migrated.data_dir)
    newest = _seeded(db_factory, migrated.data_dir)
    with db_factory() as db:
        newest_locations = set(db.scalars(select(CameraLocation.id).where(CameraLocation.session_id == newest)))
    assert client.delete(f"/api/v1/sessions/{newest}").status_code == 204
    again = _seeded(db_factory, migrated.data_dir)
    assert again > newest > first
    with db_factory() as db:
        again_locations = set(db.scalars(select(CameraLocation.id).where(CameraLocation.session_id == again)))
    assert min(again_locations) > max(newest_locations)
    assert client.get(f"/api/v1/sessions/{newest}").status_code == 404


def _autoincrement_tables(url: str) -> set[str]:
    engine = make_engine(url)
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT name, sql FROM sqlite_master WHERE type = 'table'")).all()
    engine.dispose()
    return {name for name, sql in rows if "AUTOINCREMENT" in (sql or "")}


def test_the_autoincrement_migration_keeps_every_row(settings: Settings) -> None:
    """On SQLite the tables are rebuilt; their rows (and the children that cascade from them) survive
    upgrade → downgrade → upgrade, and so do the foreign keys."""
    url = settings.resolved_database_url
    settings.ensure_data_dir()
    migrate.upgrade(url, "8b40b9cf5631")
    engine = make_engine(url)
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO board_spec (id, name, cols, rows, square_mm, pairing, use_outline) "
                          "VALUES (1, 'b', 9, 6, 25.0, 'x_edges', false)"))
        conn.execute(text("INSERT INTO camera (id, name) VALUES (1, 'cam')"))
        for sid in (1, 2):
            conn.execute(text('INSERT INTO "session" (id, name, notes, created_at, is_demo, status, analysis, '
                              "board_spec_id, camera_id) VALUES (:id, 's', '', '2026-12-16 10:00:00', false, "
                              "'ready', '{}', 1, 1)"), {"id": sid})
            conn.execute(text("INSERT INTO camera_location (id, session_id, label, d_mm, is_reference) "
                              "VALUES (:id, :id, 'LOC1', 0.0, true)"), {"id": sid})
            conn.execute(text('INSERT INTO "view" (location_id, stop_id, detected, excluded) '
                              "VALUES (:id, '01', true, false)"), {"id": sid})
    engine.dispose()

    def counts() -> tuple[int, int, int]:
        e = make_engine(url)
        with e.connect() as conn:
            out = tuple(int(conn.execute(text(f'SELECT count(*) FROM "{t}"')).scalar_one())
                        for t in ("session", "camera_location", "view"))
        e.dispose()
        return out

    migrate.upgrade(url)
    assert counts() == (2, 2, 2)
    sqlite = url.startswith("sqlite")
    if sqlite:
        assert {"session", "camera_location"} <= _autoincrement_tables(url)
    migrate.downgrade(url, "8b40b9cf5631")
    assert counts() == (2, 2, 2)
    if sqlite:
        assert not {"session", "camera_location"} & _autoincrement_tables(url)
    migrate.upgrade(url)
    assert counts() == (2, 2, 2)
    engine = make_engine(url)
    with engine.connect() as conn:  # the foreign keys still hold: a view of no location is refused
        with pytest.raises(Exception, match="(?i)foreign key"):
            conn.execute(text('INSERT INTO "view" (location_id, stop_id, detected, excluded) '
                              "VALUES (999, '01', true, false)"))
        conn.rollback()
    engine.dispose()


# --- 8: board and camera rows ---------------------------------------------------------------------------


def _spec_rows(db_factory) -> tuple[int, int]:
    with db_factory() as db:
        return (int(db.scalar(select(func.count()).select_from(BoardSpec))),
                int(db.scalar(select(func.count()).select_from(Camera))))


def test_deleting_a_session_deletes_its_board_and_camera(client, db_factory, migrated) -> None:
    keep = _seeded(db_factory, migrated.data_dir)
    gone = _seeded(db_factory, migrated.data_dir)
    assert _spec_rows(db_factory) == (2, 2)
    assert client.delete(f"/api/v1/sessions/{gone}").status_code == 204
    assert _spec_rows(db_factory) == (1, 1)
    with db_factory() as db:
        assert db.get(SessionRow, keep) is not None


def test_the_collection_removes_board_and_camera_rows_no_session_names(db_factory, migrated) -> None:
    """What earlier versions left behind (32 + 32 after one afternoon of failed imports) goes at the next
    collection; the rows of live sessions stay."""
    _seeded(db_factory, migrated.data_dir)
    with db_factory() as db, db.begin():
        db.add_all([BoardSpec(cols=11, rows=8, square_mm=15.0) for _ in range(3)] + [Camera(name="x")] * 1)
    assert _spec_rows(db_factory) == (4, 2)
    report = collect_garbage(db_factory, migrated.data_dir)
    assert (report.board_rows, report.camera_rows) == (3, 1)
    assert _spec_rows(db_factory) == (1, 1)


# --- 6: detection workers die with their parent ---------------------------------------------------------

_POOL_SCRIPT = """
import json, multiprocessing.resource_tracker as rt, os, sys
from vantage.services import detection_pool
pool = detection_pool.pool(2)
assert sorted(pool.map(abs, [-1, -2, -3, -4])) == [1, 2, 3, 4]
print(json.dumps({"workers": sorted(pool._processes), "tracker": rt._resource_tracker._pid}), flush=True)
sys.stdin.read()  # until killed
"""


def _alive(pid: int) -> bool:
    """True while `pid` runs (a zombie nobody has reaped yet has exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def test_detection_workers_and_the_resource_tracker_exit_when_the_server_is_killed() -> None:
    with subprocess.Popen([sys.executable, "-c", _POOL_SCRIPT], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          stderr=subprocess.DEVNULL, text=True) as server:
        assert server.stdout is not None
        started = json.loads(server.stdout.readline())
        children = [*started["workers"], *([started["tracker"]] if started["tracker"] else [])]
        assert len(started["workers"]) == 2 and all(_alive(pid) for pid in children)
        server.send_signal(signal.SIGKILL)  # what the OOM killer does: no shutdown code runs
        server.wait(timeout=30)
    deadline = time.monotonic() + 60
    try:
        while any(_alive(pid) for pid in children) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [pid for pid in children if _alive(pid)] == []
    finally:
        for pid in children:  # never leave them behind, even when the test fails
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


# --- 9: PNGs with bytes after IEND ------------------------------------------------------------------------


def test_a_png_with_bytes_after_iend_is_read_and_a_truncated_one_named(tmp_path: Path) -> None:
    image = (np.repeat(np.repeat(np.indices((6, 8)).sum(axis=0) % 2, 40, 0), 40, 1) * 255).astype(np.uint8)
    png = cv2.imencode(".png", image)[1].tobytes()
    trailing = tmp_path / "01.png"
    trailing.write_bytes(png + b"metadata some tool appended" * 10)
    assert image_dimensions(trailing) == (320, 240)
    assert cv2.imdecode(np.frombuffer(trailing.read_bytes(), np.uint8), cv2.IMREAD_GRAYSCALE).shape == (240, 320)
    truncated = tmp_path / "02.png"
    truncated.write_bytes(png[: len(png) // 2])
    with pytest.raises(InvalidInputError, match=r"02.png: truncated PNG \(chunk IDAT at byte \d+ runs past the end"):
        image_dimensions(truncated)
    no_iend = tmp_path / "03.png"
    no_iend.write_bytes(png[:-12])
    with pytest.raises(InvalidInputError, match=r"03.png: truncated PNG \(it ends after \d+ bytes without an IEND"):
        image_dimensions(no_iend)
    garbage = tmp_path / "04.png"
    garbage.write_bytes(png[:33] + b"\xff" * 64)
    with pytest.raises(InvalidInputError, match="04.png: corrupt PNG"):
        image_dimensions(garbage)


@pytest.mark.slow  # set-up > 3 CPU-s (the edit loop's budget); `make test` and CI run it
def test_a_session_whose_pngs_carry_trailing_bytes_imports(client, simulated) -> None:
    folder, _ = simulated()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                data = p.read_bytes()
                z.writestr(p.relative_to(folder).as_posix(), data + b"\0trailer" if p.suffix == ".png" else data)
    response = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", buf.getvalue())})
    assert response.status_code == 202, response.text
    job = wait_for_job(client, response.json()["job_url"])
    assert job["status"] == "done", job["error"]


def test_script_headers_are_what_the_security_page_documents() -> None:
    security = (Path(__file__).resolve().parents[1] / "docs" / "security.md").read_text()
    assert "curl -H 'X-Requested-With: vantage'" in security
    assert SCRIPT_HEADERS == {"X-Requested-With": "vantage"}
