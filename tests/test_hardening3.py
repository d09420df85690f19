"""Hardening, round three: what an outside test of the running server still got through, each as a case
against the real API, database and files (issue items 1, 3, 5, 6, 7, 8, 9, 10).

1 bounded plans (work and memory computed before a plan starts; a deadline; a client that went away).
3 DNS rebinding: the Host check without a token. 5 CSV formula injection. 6 full disk, locked database,
read-only data folder. 7 lone surrogates, 5001-digit integers, overflows. 8 health, multipart limits.
9 two jobs of one session at the same instant. 10 conversions that cannot carry a field say so.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import anyio
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr

from tests.conftest import SCRIPT_HEADERS
from vantage.api.app import create_app
from vantage.api.routes.plan import bounded_plan
from vantage.core import planner
from vantage.core.plan_cell import cell_from_dict, plan_cell
from vantage.settings import Settings

RAIL = {"start_mm": [-840, -1050, 385], "direction": [1, 0, 0], "length_mm": 1330, "step_mm": 70}

# --- 1: every plan has a bound on its work, computed before it starts ----------------------------------------

#: (case, cell body, the limit the 422 names)
PLAN_CASES = [
    ("999 stops", {"path": {"stops": 999}}, "VANTAGE_PLAN_MAX_MEMORY_MB"),
    ("200 stops x 2000 candidates", {"path": {"stops": 200}, "candidates": {"rail": {**RAIL, "step_mm": 0.7}}},
     "VANTAGE_PLAN_MAX_WORK"),
    ("2000x2000 corners", {"board": {"cols": 2000, "rows": 2000, "square_mm": 0.1}}, "VANTAGE_PLAN_MAX_MEMORY_MB"),
    ("a grid of 1e300 candidates", {"candidates": {"grid": {"x_mm": [0, 1e300, 1], "y_mm": [0, 1e300, 1],
                                                            "z_mm": [0, 0, 1]}}}, "VANTAGE_PLAN_MAX_CANDIDATES"),
    ("a rail of 1e600 candidates", {"candidates": {"rail": {**RAIL, "length_mm": 1e300, "step_mm": 1e-300}}},
     "VANTAGE_PLAN_MAX_CANDIDATES"),
]


@pytest.mark.parametrize(("cell", "limit"), [c[1:] for c in PLAN_CASES], ids=[c[0] for c in PLAN_CASES])
def test_a_plan_past_its_bounds_is_refused_before_it_starts(client: TestClient, cell: dict, limit: str,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    started: list[int] = []
    monkeypatch.setattr("vantage.core.plan_cell.scenario_cell", lambda *a: started.append(1))  # nothing built
    response = client.post(client.app.url_path_for("plan_cell"), json=cell)
    assert response.status_code == 422, response.text
    assert limit in response.json()["detail"] and response.json()["error"] == "PlanTooLargeError"
    assert not started


def test_the_bounds_are_settings(migrated: Settings) -> None:
    tight = migrated.model_copy(update={"plan_max_candidates": 5})
    with TestClient(create_app(tight), headers=dict(SCRIPT_HEADERS)) as c:
        response = c.post("/api/v1/plan", json={"candidates": {"rail": RAIL}})
    assert response.status_code == 422 and "makes 20 candidates, at most 5" in response.json()["detail"], response.text


def test_a_plan_past_its_deadline_stops_with_a_503(migrated: Settings) -> None:
    hurried = migrated.model_copy(update={"plan_timeout_s": 1e-9})
    with TestClient(create_app(hurried), headers=dict(SCRIPT_HEADERS)) as c:
        response = c.post("/api/v1/plan", json={"candidates": {"rail": RAIL}})
    assert response.status_code == 503, response.text
    assert "VANTAGE_PLAN_TIMEOUT_S" in response.json()["detail"] and "0 of 20 candidates" in response.json()["detail"]
    assert int(response.headers["retry-after"]) > 0


def test_a_plan_stops_between_batches_once_it_is_no_longer_wanted() -> None:
    cell_file = cell_from_dict({"candidates": {"rail": {**RAIL, "step_mm": 5}}})  # 267 candidates: 5 batches
    batches: list[int] = []

    def cancelled() -> bool:
        batches.append(1)
        return len(batches) > 2

    with pytest.raises(planner.PlanStoppedError, match="after 128 of 267 candidates: its client went away"):
        plan_cell(cell_file, 4, planner.PlanBudget(cancelled=cancelled))


def test_the_batch_shrinks_to_the_memory_bound_and_the_numbers_stay_the_same() -> None:
    cell_file = cell_from_dict({"candidates": {"rail": RAIL}, "path": {"stops": 12}})
    whole = plan_cell(cell_file, 4)
    assert planner.PlanBudget(max_memory_mb=0.6).admit(20, 12, 88) == 1
    one_by_one = plan_cell(cell_file, 4, planner.PlanBudget(max_memory_mb=0.6))
    assert one_by_one["candidates"] == whole["candidates"] and one_by_one["best"] == whole["best"]


class _GoneRequest:
    """A request whose client goes away while its plan runs."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.polls = 0

    async def is_disconnected(self) -> bool:
        self.polls += 1
        return self.polls > 1


def test_a_client_that_goes_away_stops_its_plan(client: TestClient) -> None:
    request = _GoneRequest(client.app)
    seen = threading.Event()

    def work(budget: planner.PlanBudget) -> dict:
        deadline = time.monotonic() + 30  # the condition comes within one poll (0.25 s); this only bounds a failure
        while not (budget.cancelled and budget.cancelled()) and time.monotonic() < deadline:
            seen.wait(0.01)
        budget.checkpoint(0, 1)
        return {}

    async def run() -> None:
        await bounded_plan(request, work)  # type: ignore[arg-type]

    with pytest.raises(planner.PlanStoppedError, match="client went away"):
        anyio.run(run)


# --- 3: DNS rebinding: without a token the server answers only to its own Host -------------------------------

#: (case, Host header, answered): TestClient's server is ("testserver", 80).
HOST_CASES = [
    ("the test server", "testserver", True),
    ("loopback name", "localhost", True),
    ("loopback address", "127.0.0.1", True),
    ("loopback v6", "[::1]", True),
    ("a foreign name", "evil.example", False),
    ("a foreign name on the port", "evil.example:80", False),
    ("loopback on another port", "127.0.0.1:8001", False),
    ("a subdomain of localhost", "localhost.evil.example", False),
    ("garbage", "[::1", False),
]


@pytest.mark.parametrize(("host", "answered"), [c[1:] for c in HOST_CASES], ids=[c[0] for c in HOST_CASES])
def test_without_a_token_only_own_hosts_are_answered(client: TestClient, db_factory, migrated, host: str,
                                                     answered: bool) -> None:
    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    listing = client.get("/api/v1/sessions", headers={"Host": host})
    origin = f"http://{host}"
    rename = client.patch(f"/api/v1/sessions/{sid}", json={"name": "renamed"},
                          headers={"Host": host, "Origin": origin})
    if answered:
        assert listing.status_code == 200 and rename.status_code == 200, (listing.text, rename.text)
        return
    assert listing.status_code == 421 and rename.status_code == 421, (listing.text, rename.text)
    assert "VANTAGE_ALLOWED_HOSTS" in listing.json()["detail"]
    with db_factory() as db:
        from vantage.store.models import Session as SessionRow
        assert db.get(SessionRow, sid).name != "renamed"


def test_allowed_hosts_are_a_setting(migrated: Settings) -> None:
    proxied = migrated.model_copy(update={"allowed_hosts": "vantage.lab.example, other.example:8443"})
    with TestClient(create_app(proxied), headers=dict(SCRIPT_HEADERS)) as c:
        assert c.get("/api/v1/sessions", headers={"Host": "vantage.lab.example"}).status_code == 200
        assert c.get("/api/v1/sessions", headers={"Host": "other.example:8443"}).status_code == 200
        assert c.get("/api/v1/sessions", headers={"Host": "other.example:80"}).status_code == 421


def test_the_viewer_page_never_writes_a_foreign_host(db_factory, migrated: Settings) -> None:
    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    token = "s3cret-token-for-the-tests-0123456789"
    guarded = migrated.model_copy(update={"token": SecretStr(token)})
    with TestClient(create_app(guarded)) as c:
        page = c.get(f"/sessions/{sid}/viewer", headers={"Host": "evil.example", "Authorization": f"Bearer {token}"})
    assert page.status_code == 200, page.text
    from urllib.parse import quote

    recording = f"/api/v1/sessions/{sid}/recording.rrd"
    assert f'href="http://testserver{recording}"' in page.text and quote(f"http://testserver{recording}", safe="/") \
        in page.text
    assert "evil.example" + recording not in page.text and "evil.example/api" not in page.text


# --- 5: CSV formula injection ---------------------------------------------------------------------------------

#: (case, session name as typed, its cell in placements.csv)
FORMULA_CASES = [
    ("equals", '=HYPERLINK("http://evil.example","x")', '\'=HYPERLINK("http://evil.example","x")'),
    ("plus", "+cmd|' /C calc'!A0", "'+cmd|' /C calc'!A0"),
    ("minus", "-2+3", "'-2+3"),
    ("at", "@SUM(A1:A9)", "'@SUM(A1:A9)"),
    ("tab", "\t=1+1", "'\t=1+1"),
    ("carriage return", "\r=1+1", "'\r=1+1"),
    ("plain text", "rail 2 (LOC1 = reference)", "rail 2 (LOC1 = reference)"),
]


@pytest.mark.parametrize(("name", "cell"), [c[1:] for c in FORMULA_CASES], ids=[c[0] for c in FORMULA_CASES])
def test_placements_csv_never_starts_a_cell_with_a_formula(client: TestClient, db_factory, migrated, name: str,
                                                           cell: str) -> None:
    import csv
    import io

    from tests.factories import make_synthetic_session

    make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2"), name=name)
    response = client.get("/api/v1/placements.csv")
    assert response.status_code == 200, response.text
    rows = list(csv.DictReader(io.StringIO(response.text, newline="")))
    assert rows and {r["session"] for r in rows} == {cell}
    numbers = [r["d_mm"] for r in rows] + [r["delta_y_mean_mm"] for r in rows if r["delta_y_mean_mm"]]
    assert all(float(v) == float(v) for v in numbers)  # numbers, negative ones too, stay numbers


# --- 7: lone surrogates, 5001-digit integers, overflows: 422, and one line from the CLI --------------------------

BIG = "1" * 5001

#: (case, method, url (session id as {sid}), raw JSON body, what the 422 names)
ODD_INPUT_CASES = [
    ("surrogate in a name", "PATCH", "/api/v1/sessions/{sid}", '{"name": "a\\ud800b"}', "name"),
    ("surrogate in notes", "PATCH", "/api/v1/sessions/{sid}", '{"notes": "\\udfff"}', "notes"),
    ("surrogate in a cell name", "POST", "/api/v1/plan", '{"name": "\\ud800"}', "name"),
    ("surrogate in a cell key", "POST", "/api/v1/plan", '{"board": {"\\ud800": 1}}', "surrogate"),
    ("grid step 1e-300", "POST", "/api/v1/plan",
     '{"candidates": {"grid": {"x_mm": [0, 1, 1e-300], "y_mm": [0, 0, 1], "z_mm": [0, 0, 1]}}}',
     "VANTAGE_PLAN_MAX_CANDIDATES"),
    ("averaging_n 10**400", "POST", "/api/v1/plan", '{"averaging_n": 1' + "0" * 400 + "}", "averaging_n"),
    ("corner noise 1e300", "POST", "/api/v1/plan", '{"corner_noise_px": 1e300}', "corner_noise_px"),
    ("tracker noise 1e300", "POST", "/api/v1/plan", '{"tracker": {"noise_mm": 1e300}}', "tracker.noise_mm"),
]


@pytest.mark.parametrize(("method", "url", "body", "needle"), [c[1:] for c in ODD_INPUT_CASES],
                         ids=[c[0] for c in ODD_INPUT_CASES])
def test_odd_input_is_a_422(client: TestClient, db_factory, migrated, method: str, url: str, body: str,
                            needle: str) -> None:
    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    response = client.request(method, url.format(sid=sid), content=body.encode(),
                              headers={"content-type": "application/json"})
    assert response.status_code == 422, response.text
    assert needle in response.text
    with db_factory() as db:
        from vantage.store.models import Session as SessionRow
        assert db.get(SessionRow, sid).name == "synthetic rail"


def _session_json_with(folder, text_change) -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                data = p.read_bytes()
                z.writestr(p.relative_to(folder).as_posix(),
                           text_change(data.decode()).encode() if p.name == "session.json" else data)
    return buf.getvalue()


def test_a_5001_digit_integer_in_session_json_is_a_422(client: TestClient, simulated) -> None:
    folder, _ = simulated(locations=2, stops=4)
    body = _session_json_with(folder, lambda t: t.replace("{", '{"x": ' + BIG + ",", 1))
    response = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", body, "application/zip")})
    assert response.status_code == 422 and "more than 4300 digits" in response.json()["detail"], response.text
    assert client.get("/api/v1/sessions").json() == []


def test_a_5001_digit_integer_in_an_extensions_session_json_is_a_422(client: TestClient, db_factory,
                                                                      migrated) -> None:
    import io
    import zipfile

    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("session.json", '{"locations": [], "x": ' + BIG + "}")
    response = client.post(f"/api/v1/sessions/{sid}/extend", files={"archive": ("x.zip", buf.getvalue(),
                                                                                "application/zip")})
    assert response.status_code == 422 and "more than 4300 digits" in response.json()["detail"], response.text


def _cli(args: list[str], env: dict[str, str]):
    from click.testing import CliRunner

    from vantage.cli.main import cli
    from vantage.settings import get_settings

    get_settings.cache_clear()  # the settings of `env`, not those an earlier test read
    try:
        return CliRunner().invoke(cli, args, env=env)
    finally:
        get_settings.cache_clear()


CLI_CASES = [
    ("plan: a surrogate", "plan", '{"name": "\\ud800"}', "lone surrogate"),
    ("plan: 5001 digits", "plan", '{"averaging_n": ' + BIG + "}", "more than 4300 digits"),
    ("plan: 999 stops", "plan", '{"path": {"stops": 999}}', "VANTAGE_PLAN_MAX_MEMORY_MB"),
    ("plan: noise 1e300", "plan", '{"corner_noise_px": 1e300}', "corner_noise_px"),
    ("simulate: 5001 digits", "simulate", '{"path": {"stops": ' + BIG + "}}", "more than 4300 digits"),
]


@pytest.mark.parametrize(("command", "cell", "needle"), [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES])
def test_the_cli_prints_one_line_not_a_traceback(tmp_path, command: str, cell: str, needle: str) -> None:
    path = tmp_path / "cell.json"
    path.write_text(cell, encoding="utf-8")
    args = ["plan", str(path)] if command == "plan" else ["simulate", str(tmp_path / "out"), "--scenario", str(path)]
    result = _cli(args, {"VANTAGE_DATA_DIR": str(tmp_path / "data")})
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and needle in lines[0], result.output
    assert "Traceback" not in result.output


def test_import_dir_prints_one_line_for_a_5001_digit_session_json(tmp_path, simulated) -> None:
    import shutil

    folder, _ = simulated(locations=2, stops=4)
    copy = tmp_path / "session"
    shutil.copytree(folder, copy)
    manifest = copy / "session.json"
    manifest.write_text(manifest.read_text().replace("{", '{"x": ' + BIG + ",", 1))
    result = _cli(["import", str(copy)], {"VANTAGE_DATA_DIR": str(tmp_path / "data"), "VANTAGE_DATABASE_URL": ""})
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "more than 4300 digits" in lines[0], result.output


# --- 10: a conversion that cannot carry a field says so --------------------------------------------------------

_OPENCV_WITH_BOARD = """%YAML:1.0
---
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 25.
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 800., 0., 319.5, 0., 800., 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0.1, -0.05, 0., 0., 0. ]
"""
_KALIBR_FULL = """cam0:
  T_cam_imu:
  - [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975]
  - [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768]
  - [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949]
  - [0.0, 0.0, 0.0, 1.0]
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, 0.1]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  timeshift_cam_imu: 0.0013
  camera_model: pinhole
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  resolution: [752, 480]
  rostopic: /stereo/left/image_raw
"""
_MRCAL_POSED = """{
    'lensmodel':  'LENSMODEL_OPENCV4',
    'intrinsics': [ 800.0, 801.0, 319.5, 239.5, 0.1, -0.05, 0.0, 0.0,],
    'extrinsics': [ 0.1, -0.2, 0.05, 100.0, 20.0, -5.0,],
    'imagersize': [ 640, 480,],
}
"""

#: (case, IN's name and text, --to, OUT's name, lines "not carried" must name, lines it must not)
CONVERT_CASES = [
    ("opencv board into opencv: carried", "cal.yml", _OPENCV_WITH_BOARD, "opencv", "out.yml", [],
     ["board geometry"]),
    ("opencv board into ros", "cal.yml", _OPENCV_WITH_BOARD, "ros", "out.yaml",
     ["board geometry (board_width 9, board_height 6, square_size 25 mm)"], []),
    ("kalibr into kalibr", "chain.yaml", _KALIBR_FULL, "kalibr", "out.yaml",
     ["Kalibr T_cam_imu", "Kalibr T_cn_cnm1", "Kalibr timeshift_cam_imu"], ["rostopic"]),
    ("kalibr into mrcal", "chain.yaml", _KALIBR_FULL, "mrcal", "out.cameramodel",
     ["Kalibr T_cam_imu", "Kalibr rostopic '/stereo/left/image_raw'"], []),
    ("mrcal poses into mrcal", "cam.cameramodel", _MRCAL_POSED, "mrcal", "out.cameramodel",
     ["mrcal extrinsics rt_cam_ref [0.1, -0.2, 0.05, 100, 20, -5] (written as identity)"], []),
    ("mrcal poses into opencv", "cam.cameramodel", _MRCAL_POSED, "opencv", "out.yml",
     ["mrcal extrinsics rt_cam_ref"], []),
]


@pytest.mark.parametrize(("name", "text", "to", "out", "named", "not_named"), [c[1:] for c in CONVERT_CASES],
                         ids=[c[0] for c in CONVERT_CASES])
def test_convert_names_every_field_it_cannot_carry(tmp_path, name: str, text: str, to: str, out: str,
                                                   named: list[str], not_named: list[str]) -> None:
    import json

    from vantage.core.formats import read_file_board

    src = tmp_path / name
    src.write_text(text)
    result = _cli(["convert", str(src), str(tmp_path / out), "--to", to, "--json"], {})
    assert result.exit_code == 0, result.output
    lost = json.loads(result.output)["not_carried"]
    for needle in named:
        assert any(needle in line for line in lost), (needle, lost)
    for needle in not_named:
        assert not any(needle in line for line in lost), (needle, lost)
    written = (tmp_path / out).read_text()
    if name == "cal.yml" and to == "opencv":  # carried: the converted file keeps the board the original states
        board = read_file_board(written.encode(), "opencv")
        assert board is not None and (board.cols, board.rows, board.square_mm) == (9, 6, 25.0)
    if to == "kalibr":
        assert "/stereo/left/image_raw" in written


_CAHVOR = "C = 0.1 0.2 0.3\nA = 0 0 1\nH = 800 0 320\nV = 0 800 240\nO = 0 0 1\nR = 0 0 0\n"
_BOUGUET = ("% Intrinsic and Extrinsic Camera Parameters\n\n%-- Focal length:\nfc = [ 657.3 ; 657.7 ];\n\n"
            "%-- Principal point:\ncc = [ 303.1 ; 242.6 ];\n\nalpha_c = 0.0;\n"
            "kc = [ -0.25 ; 0.12 ; -0.0002 ; 0.00005 ; 0.0 ];\n")


@pytest.mark.parametrize(("name", "text", "kind"), [("cam.cahvor", _CAHVOR, "CAHVOR"),
                                                    ("Calib_Results.m", _BOUGUET, "Bouguet")])
@pytest.mark.parametrize("named_from", [None, "opencv"])
def test_a_file_of_another_tool_is_named_as_unsupported(tmp_path, name: str, text: str, kind: str,
                                                        named_from: str | None) -> None:
    src = tmp_path / name
    src.write_text(text)
    args = ["convert", str(src), str(tmp_path / "out.yaml"), "--to", "ros"] + (["--from", named_from] if named_from
                                                                             else [])
    result = _cli(args, {})
    assert result.exit_code == 1, result.output
    line = result.output.strip()
    assert kind in line and "does not read" in line and len(line.splitlines()) == 1, line


# --- 6: a full disk, a locked database, a read-only data folder: 507/503 with a sentence, never a 500 ------------


def test_a_write_locked_sqlite_database_is_a_503_with_retry_after(client: TestClient, db_factory, migrated,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import sqlite3

    from tests.factories import make_synthetic_session

    if migrated.database_url:
        pytest.skip("the lock is SQLite's (a second connection holding its write lock)")
    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    monkeypatch.setattr("vantage.store.db.SQLITE_BUSY_TIMEOUT_MS", 100)  # the wait before "locked", not the lock
    client.app.state.engine.dispose()  # new connections take the short wait
    other = sqlite3.connect(migrated.data_dir / "vantage.sqlite3", timeout=0.1)
    try:
        other.execute("BEGIN IMMEDIATE")  # a real write lock, held by another connection
        response = client.patch(f"/api/v1/sessions/{sid}", json={"name": "renamed"})
    finally:
        other.rollback()
        other.close()
    assert response.status_code == 503, response.text
    assert "database is locked" in response.json()["detail"] and int(response.headers["retry-after"]) > 0
    assert client.get(f"/api/v1/sessions/{sid}").json()["name"] == "synthetic rail"


def _writes_refused(folder) -> bool:
    try:
        (folder / "probe").write_bytes(b"x")
    except OSError:
        return True
    (folder / "probe").unlink()
    return False


@pytest.fixture
def read_only_folder(tmp_path):
    """A real folder this process cannot write: mode 0555, or for root (whom modes do not stop) the immutable
    flag; skips where neither holds."""
    import os
    import shutil
    import subprocess

    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        undo = ["chmod", "755", str(folder)]
    elif shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode == 0:
        undo = ["chattr", "-i", str(folder)]
    else:
        pytest.skip("no way to make a folder read-only for this user here")
    try:
        if not _writes_refused(folder):
            pytest.skip("this file system lets the folder be written anyway")
        yield folder
    finally:
        subprocess.run(undo, check=False)


def test_starting_on_a_read_only_data_folder_is_refused_in_one_sentence(read_only_folder,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("uvicorn.run", lambda *a, **k: pytest.fail("the server started"))
    result = _cli(["serve"], {"VANTAGE_DATA_DIR": str(read_only_folder), "VANTAGE_DATABASE_URL": ""})
    assert result.exit_code == 1, result.output
    line = result.output.strip()
    assert len(line.splitlines()) == 1 and "cannot be written" in line and str(read_only_folder) in line, line
    assert "Traceback" not in result.output


def test_an_upload_into_a_read_only_data_folder_is_a_503(migrated: Settings, read_only_folder, simulated) -> None:
    import shutil

    from vantage.services.importer import staging_root

    _, zip_path = simulated(locations=2, stops=4)
    staging = staging_root(migrated)
    shutil.rmtree(staging, ignore_errors=True)
    staging.symlink_to(read_only_folder, target_is_directory=True)  # where uploads are received: read-only
    try:
        with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as c:
            response = c.post("/api/v1/sessions/import",
                              files={"archive": ("s.zip", zip_path.read_bytes(), "application/zip")})
            assert c.get("/api/v1/sessions").json() == []
    finally:
        staging.unlink()
    assert response.status_code == 503, response.text
    assert "cannot be written" in response.json()["detail"] and "retry-after" in response.headers


def test_a_job_that_meets_a_full_disk_fails_with_a_sentence() -> None:
    from vantage.jobs.runner import failure_message

    try:
        with open("/dev/full", "wb") as full:  # a real ENOSPC: writes to /dev/full always fail so
            full.write(b"x" * 65536)
            full.flush()
    except OSError as exc:
        message = failure_message(exc, "job-1")
    else:
        pytest.skip("/dev/full is not available")
    assert message.startswith("the disk of the data folder is full") and "Errno" not in message


@pytest.fixture
def tiny_disk(tmp_path):
    """A real 64 KiB file system (tmpfs); skips where this process may not mount one."""
    import subprocess

    folder = tmp_path / "tiny"
    folder.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip("cannot mount a small file system here (needs root)")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


def test_an_upload_onto_a_full_disk_is_a_507(migrated: Settings, tiny_disk, simulated) -> None:
    import shutil

    from vantage.services.importer import staging_root

    _, zip_path = simulated(locations=2, stops=4)
    assert zip_path.stat().st_size > 4 * 64 * 1024
    staging = staging_root(migrated)
    shutil.rmtree(staging, ignore_errors=True)
    staging.symlink_to(tiny_disk, target_is_directory=True)
    try:
        with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as c:
            response = c.post("/api/v1/sessions/import",
                              files={"archive": ("s.zip", zip_path.read_bytes(), "application/zip")})
            assert c.get("/api/v1/sessions").json() == []
        assert list(tiny_disk.iterdir()) == []  # the partial upload was removed
    finally:
        staging.unlink()
    assert response.status_code == 507, response.text
    assert response.json()["detail"].startswith("the disk of the data folder is full")
    assert int(response.headers["retry-after"]) > 0


# --- 8: health on its own path; every multipart field counts against VANTAGE_MAX_UPLOAD_MB ----------------------


def test_health_answers_while_every_request_thread_is_busy(client: TestClient, db_factory, migrated,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    release, entered = threading.Event(), threading.Event()

    def slow_recording(*args: Any, **kwargs: Any) -> bytes:
        entered.set()
        release.wait(60)
        return b"RRF2"

    monkeypatch.setattr("vantage.api.routes.viewer.session_recording_bytes", slow_recording)
    limiter = client.portal.call(anyio.to_thread.current_default_thread_limiter)
    tokens = limiter.total_tokens
    client.portal.call(setattr, limiter, "total_tokens", 1)  # one request thread, taken by the download below
    download = threading.Thread(target=client.get, args=(f"/api/v1/sessions/{sid}/recording.rrd",))
    answers: list[int] = []
    try:
        download.start()
        assert entered.wait(120)
        probe = threading.Thread(target=lambda: answers.append(client.get("/api/v1/health").status_code))
        probe.start()
        # bounds a failure (a health check queued behind the download waits until the release below, for ever
        # without it); it answers at once, so the bound need only stay above a loaded machine's slowest answer
        probe.join(120)
        assert answers == [200]
    finally:
        release.set()
        download.join(30)
        client.portal.call(setattr, limiter, "total_tokens", tokens)


def test_every_multipart_field_counts_against_the_upload_limit(migrated: Settings, simulated) -> None:
    _, zip_path = simulated(locations=2, stops=4)
    small = migrated.model_copy(update={"max_upload_mb": (zip_path.stat().st_size + 2**20) / 2**20})
    boundary = "vantage-test-boundary"
    body = (f'--{boundary}\r\nContent-Disposition: form-data; name="note"\r\n\r\n'.encode() + b"x" * (2 << 20)
            + f'\r\n--{boundary}\r\nContent-Disposition: form-data; name="archive"; filename="s.zip"\r\n'
              f"Content-Type: application/zip\r\n\r\n".encode() + zip_path.read_bytes()
            + f"\r\n--{boundary}--\r\n".encode())
    with TestClient(create_app(small), headers=dict(SCRIPT_HEADERS)) as c:
        # streamed without a Content-Length (chunked), so only counting the fields as they arrive can stop it
        response = c.post("/api/v1/sessions/import", content=(body[k:k + 65536] for k in range(0, len(body), 65536)),
                          headers={"content-type": f"multipart/form-data; boundary={boundary}"})
        assert response.status_code == 413, response.text
        assert "VANTAGE_MAX_UPLOAD_MB" in response.json()["detail"]
        assert c.get("/api/v1/sessions").json() == []


class _Served:
    """A real uvicorn server for `app` on a free loopback port, in a thread (context manager; `.port`)."""

    def __init__(self, app: Any, **options: Any) -> None:
        import socket

        import uvicorn

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning",
                                                    **options))
        self.thread = threading.Thread(target=self.server.run)

    def __enter__(self) -> _Served:
        self.thread.start()
        deadline = time.monotonic() + 60  # bounds a failure to start
        while not self.server.started and time.monotonic() < deadline and self.thread.is_alive():
            time.sleep(0.01)
        assert self.server.started
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(30)


def test_a_client_that_sends_its_headers_too_slowly_is_cut_off(migrated: Settings) -> None:
    import socket

    from vantage.api.serving import uvicorn_options

    loop_held, go_on = threading.Event(), threading.Event()

    async def app(scope, receive, send) -> None:
        if scope["type"] == "http":
            if scope["path"] == "/hold":  # stops the server's event loop itself (no await) until `go_on`
                loop_held.set()
                go_on.wait(60)
            await send({"type": "http.response.start", "status": 200, "headers": [(b"content-length", b"2")]})
            await send({"type": "http.response.body", "body": b"ok"})

    def connect() -> socket.socket:
        return socket.create_connection(("127.0.0.1", served.port), timeout=60)

    options = uvicorn_options(migrated.model_copy(update={"header_timeout_s": 0.5}))
    with _Served(app, lifespan="off", **options) as served, connect() as holder:
        try:
            holder.sendall(b"GET /hold HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            assert loop_held.wait(60)
            # With the loop stopped, both connections wait in the listen backlog, their bytes already sent: the
            # complete request is read before its 0.5 s can run out (asyncio runs a socket's read before a timer
            # due in the same turn), however long the test thread takes between connecting and sending.
            with connect() as slow, connect() as fine:
                slow.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # and never the blank line
                fine.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                go_on.set()
                assert fine.recv(4096).startswith(b"HTTP/1.1 200")
                answer = b""
                while chunk := slow.recv(4096):  # until the server closes the connection
                    answer += chunk
                assert answer.startswith(b"HTTP/1.1 408")
        finally:
            go_on.set()
        assert holder.recv(4096).startswith(b"HTTP/1.1 200")


# --- 9: two jobs of one session in the same instant: the database keeps one ------------------------------------


def test_the_database_keeps_one_active_job_per_session(db_factory, migrated) -> None:
    from sqlalchemy.exc import IntegrityError

    from tests.factories import make_synthetic_session
    from vantage.store.models import Job, JobStatus

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    with db_factory() as db, db.begin():
        db.add(Job(kind="extend", session_id=sid, status=JobStatus.DONE, step="done"))
        db.add(Job(kind="extend", session_id=sid, status=JobStatus.RUNNING, step="running"))
    with db_factory() as other, pytest.raises(IntegrityError), other.begin():  # a second connection, a second job
        other.add(Job(kind="resolve", session_id=sid, status=JobStatus.QUEUED, step="queued"))
    with db_factory() as db:
        from sqlalchemy import func, select
        assert db.scalar(select(func.count()).select_from(Job).where(Job.session_id == sid)) == 2


def test_an_extension_racing_another_job_gets_409_not_202(client: TestClient, db_factory, migrated,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import io
    import zipfile

    from tests.factories import make_synthetic_session
    from vantage.store.models import Job, JobStatus

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    # the race: the other request's job is in, and this request's check ran before it was (so it saw none)
    monkeypatch.setattr("vantage.services.importer.ensure_no_active_job", lambda *a, **k: None)
    with db_factory() as db, db.begin():
        db.add(Job(kind="resolve", session_id=sid, status=JobStatus.QUEUED, step="queued"))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("tracker.csv", "stop,x_mm,y_mm,z_mm\n01,0,0,0\n02,1,0,0\n03,0,1,0\n")
    response = client.post(f"/api/v1/sessions/{sid}/extend", files={"archive": ("x.zip", buf.getvalue(),
                                                                                "application/zip")})
    assert response.status_code == 409, response.text
    assert "same instant" in response.json()["detail"]
    with db_factory() as db:
        from sqlalchemy import func, select
        assert db.scalar(select(func.count()).select_from(Job).where(Job.session_id == sid)) == 1


# --- 8: a large upload refused before its body is read still gets its answer -----------------------------------


@pytest.mark.parametrize("size", [4 << 20, 24 << 20])
def test_a_large_upload_without_the_csrf_header_reads_the_403(migrated: Settings, size: int) -> None:
    import http.client
    import json

    app = create_app(migrated)
    with _Served(app) as served:
        conn = http.client.HTTPConnection("127.0.0.1", served.port, timeout=60)
        try:  # a script's upload without X-Requested-With: the whole body goes out before the answer is read
            conn.request("POST", app.url_path_for("import_session"), body=b"\0" * size,
                         headers={"Content-Type": "multipart/form-data; boundary=x"})
            response = conn.getresponse()
            assert response.status == 403
            body = json.loads(response.read())
        finally:
            conn.close()
    assert body["error"] == "CsrfError"
    assert "X-Requested-With: vantage" in body["detail"]


def test_a_body_past_the_upload_limit_is_not_read_for_a_refusal(migrated: Settings) -> None:
    import socket

    app = create_app(migrated.model_copy(update={"max_upload_mb": 1}))
    with _Served(app) as served, socket.create_connection(("127.0.0.1", served.port), timeout=30) as s:
        s.sendall(f"POST /api/v1/sessions/import HTTP/1.1\r\nHost: 127.0.0.1:{served.port}\r\n".encode()
                  + b"Content-Length: 5000000000\r\n\r\n")  # 5 GB declared, none sent: answered at once, then closed
        answer = b""
        while chunk := s.recv(4096):
            answer += chunk
    assert answer.startswith(b"HTTP/1.1 403")
    assert b"connection: close" in answer.lower()


# --- the list, items without a regression test of their own until now ------------------------------------


def test_a_job_that_meets_a_locked_database_fails_with_a_sentence(migrated: Settings) -> None:
    """Item 6: a job failed "OperationalError … database is locked"; now the sentence with its retry hint."""
    import sqlite3

    from sqlalchemy import create_engine, text
    from sqlalchemy.exc import OperationalError

    from vantage.jobs.runner import failure_message

    path = migrated.data_dir / "locked.sqlite3"
    holder = sqlite3.connect(path)
    holder.execute("CREATE TABLE t (x)")
    holder.commit()
    holder.execute("BEGIN IMMEDIATE")  # another connection's real write lock
    engine = create_engine(f"sqlite:///{path}", connect_args={"timeout": 0.05})
    try:
        with pytest.raises(OperationalError) as caught, engine.begin() as conn:
            conn.execute(text("INSERT INTO t VALUES (1)"))
    finally:
        engine.dispose()
        holder.rollback()
        holder.close()
    message = failure_message(caught.value, "job-1")
    assert message.startswith("the database is locked") and "OperationalError" not in message, message
    assert "retry" in message


def test_a_resolve_racing_another_job_gets_409_not_202(client: TestClient, db_factory, migrated,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Item 9, the re-solve's side: its check saw no job, another request's job is in: 409, not a second job."""
    from tests.factories import make_synthetic_session
    from vantage.store.models import Job, JobStatus

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    monkeypatch.setattr("vantage.services.resolve.ensure_no_active_job", lambda *a, **k: None)
    with db_factory() as db, db.begin():
        db.add(Job(kind="extend", session_id=sid, status=JobStatus.RUNNING, step="running"))
    response = client.put(client.app.url_path_for("set_excluded", session_id=sid, label="LOC1"),
                          json={"stops": ["01"]})
    assert response.status_code == 409, response.text
    assert "same instant" in response.json()["detail"]
    with db_factory() as db:
        from sqlalchemy import func, select
        assert db.scalar(select(func.count()).select_from(Job).where(Job.session_id == sid)) == 1


def test_a_lone_surrogate_in_a_stop_id_is_a_422(client: TestClient, db_factory, migrated) -> None:
    """Item 7: a stop id of an exclusion holding a lone surrogate; the 422 echoes it escaped."""
    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    response = client.put(client.app.url_path_for("set_excluded", session_id=sid, label="LOC1"),
                          content='{"stops": ["0\\ud8001"]}', headers={"Content-Type": "application/json"})
    assert response.status_code == 422, response.text
    assert "\\ud800" in response.text or "surrogate" in response.text


def test_an_export_onto_a_full_disk_is_a_507_and_leaves_no_partial_file(migrated: Settings, db_factory,
                                                                         tiny_disk) -> None:
    """Item 6, the export's side: the zip is written to the staging folder first; a full disk is a 507."""
    import shutil

    from tests.factories import make_synthetic_session
    from vantage.services.importer import staging_root

    sid = make_synthetic_session(db_factory, migrated.data_dir).session_id
    stored = sum(p.stat().st_size for p in (migrated.data_dir / "images").rglob("*") if p.is_file())
    assert stored > 2 * 64 * 1024  # its images alone (PNG: no room to compress) cannot fit the 64 KiB disk
    staging = staging_root(migrated)
    shutil.rmtree(staging, ignore_errors=True)
    staging.symlink_to(tiny_disk, target_is_directory=True)
    try:
        with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as c:
            response = c.get(c.app.url_path_for("export_session", session_id=sid))
        assert list(tiny_disk.iterdir()) == []  # the partial zip was removed
    finally:
        staging.unlink()
    assert response.status_code == 507, response.text[:300]
    assert response.json()["detail"].startswith("the disk of the data folder is full")
    assert int(response.headers["retry-after"]) > 0
