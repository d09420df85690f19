"""Import → job → report on simulated sessions, through the real API (TestClient runs the lifespan and
the job runner); results are compared with the core run directly on the same files and with the truth."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from sqlalchemy import func, select

from tests.sessions_support import exclude_views, wait_for_job
from vantage.core.board import Board, delta_y, labelled_corners_cam, location_displacement
from vantage.core.calibration import calibrate_detections, correspondences_from_detections
from vantage.core.detection import detect_file
from vantage.core.intrinsics import joint_calibrate, split_views
from vantage.services.analysis_options import DEFAULTS
from vantage.store.models import CameraLocation, Image, Job, Session, View

pytestmark = [pytest.mark.slow, pytest.mark.postgres]


def _upload(client, data: bytes, name: str = "session.zip"):
    return client.post("/api/v1/sessions/import", files={"archive": (name, data, "application/zip")})


def _import(client, zip_path: Path) -> tuple[int, dict]:
    response = _upload(client, zip_path.read_bytes())
    assert response.status_code == 202, response.text
    body = response.json()
    job = wait_for_job(client, body["job_url"])
    assert job["status"] == "done", job
    return body["session_id"], job


def _files_under(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.exists() else []


@pytest.fixture
def imported(imported_session):
    """The default simulated session imported through the API (once per run; each test gets a copy)."""
    return imported_session.folder, imported_session.session_id, imported_session.job


def test_import_report_equals_the_core_on_the_same_files(client, imported, db_factory) -> None:
    folder, session_id, job = imported
    assert job["progress"] == 1.0 and job["error"] is None
    report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    manifest = json.loads((folder / "session.json").read_text())
    board = Board(**{k: manifest["board"][k] for k in ("cols", "rows", "square_mm")})
    assert [loc["label"] for loc in report["locations"]] == [loc["label"] for loc in manifest["locations"]]
    # The default analysis.intrinsics is "shared": one joint calibration over every location's views.
    assert report["session"]["analysis"]["intrinsics"] == "shared" and report["intrinsics"]["mode"] == "shared"
    detections = {loc["label"]: [detect_file(p, board) for p in sorted((folder / loc["label"]).glob("*.png"))]
                  for loc in report["locations"]}
    joint = joint_calibrate({label: correspondences_from_detections(d, board) for label, d in detections.items()},
                            detections["LOC1"][0].image_size, DEFAULTS.options, board)
    for loc in report["locations"]:
        poses = split_views(joint, loc["label"])
        dys = delta_y(labelled_corners_cam(board, [r for _, r, _ in poses], [t for _, _, t in poses]))
        expected = location_displacement(dys)
        assert loc["delta_y_mean_mm"] == pytest.approx(expected.mean_mm, abs=1e-9)
        assert loc["delta_y_sum_mm"] == pytest.approx(expected.sum_mm, abs=1e-9)
        assert loc["calibration"]["fx"] == pytest.approx(joint.fx, abs=1e-9)
        assert loc["n_views"] == len(detections[loc["label"]])
        # Its own calibration is kept for the consistency check: that is the per-location solve.
        own = calibrate_detections(detections[loc["label"]], board, DEFAULTS.options)
        u = loc["uncertainty"]
        assert u["own_intrinsics"]["fx"] == pytest.approx(own.fx, abs=1e-9)
        assert u["consistency"]["flagged"] is False, u["consistency"]
        assert u["delta_y_mean_sigma_mm"] > 0 and u["std_resampled"]["method"] == "jackknife"
    assert report["recommendation"]["basis"] in ("bracket", "weighted_lsq", "two_point")
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(View)) == sum(len(x["views"]) for x in report["locations"])
        assert db.scalar(select(func.count()).select_from(Image)) == 18


def test_import_recovers_the_simulated_truth(client, imported) -> None:
    folder, session_id, _ = imported
    truth = json.loads((folder / "ground_truth.json").read_text())
    report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    for loc, true_loc in zip(report["locations"], truth["locations"], strict=True):
        # Δy error from the pose error: ~2W·δθ with δθ ≈ 1e-4 rad at these σ; 1 mm is a loose bound.
        assert loc["delta_y_mean_mm"] == pytest.approx(true_loc["delta_y_mean_mm"], abs=1.0)
        assert loc["calibration"]["fx"] == pytest.approx(truth["intrinsics"]["fx"], rel=0.01)
        reg = loc["registration"]
        assert reg is not None and not reg["degenerate"]
        assert reg["overall_mm"] < 2.0


def test_stored_files_and_no_leftovers(client, imported, migrated) -> None:
    images = _files_under(migrated.data_dir / "images")
    assert len(images) == 18 and all(p.suffix == ".png" for p in images)
    assert _files_under(migrated.data_dir / "staging") == []


def test_exclude_and_include_a_view_resolves(client, imported, db_factory) -> None:
    _, session_id, _ = imported
    before = client.get(f"/api/v1/sessions/{session_id}/report").json()["locations"][1]
    stop = before["views"][2]["stop"]
    job, body = exclude_views(client, session_id, before["label"], [stop])
    assert job["status"] == "done" and job["kind"] == "resolve", job
    assert body["n_views"] == before["n_views"] - 1
    assert body["delta_y_mean_mm"] != pytest.approx(before["delta_y_mean_mm"], abs=1e-9)
    assert next(v for v in body["views"] if v["stop"] == stop)["excluded"]
    with db_factory() as db:
        loc = db.scalar(select(CameraLocation).where(CameraLocation.label == before["label"]))
        assert loc is not None and loc.n_views == before["n_views"] - 1
    job, restored = exclude_views(client, session_id, before["label"], [])
    assert job["status"] == "done", job
    assert restored["delta_y_mean_mm"] == pytest.approx(before["delta_y_mean_mm"], abs=1e-9)
    assert restored["calibration"]["fx"] == pytest.approx(before["calibration"]["fx"], abs=1e-9)


def test_exclude_bad_requests(client, imported) -> None:
    _, session_id, _ = imported
    url = f"/api/v1/sessions/{session_id}/locations/LOC1/excluded"
    assert client.put(url, json={"stops": ["99"]}).status_code == 422
    assert "no stop(s) 99" in client.put(url, json={"stops": ["99"]}).json()["detail"]
    too_many = client.put(url, json={"stops": ["01", "02", "03", "04"]})
    assert too_many.status_code == 422 and "at least 3 needed" in too_many.json()["detail"]
    assert client.put(f"/api/v1/sessions/{session_id}/locations/LOC9/excluded", json={"stops": []}).status_code == 404


def test_calibration_export_then_import_as_a_new_location(client, imported) -> None:
    _, session_id, _ = imported
    loc2 = client.get(f"/api/v1/sessions/{session_id}/report").json()["locations"][1]
    for fmt in ("opencv", "matlab", "ros", "mrcal"):
        r = client.get(f"/api/v1/sessions/{session_id}/locations/LOC2/calibration", params={"format": fmt})
        assert r.status_code == 200 and r.text, fmt
    # Kalibr's radtan has no k3: the default model drops an undetermined k3 (these renders' lens has none), so
    # the export carries it; a model with k3 would be refused, naming it, rather than lose a fitted coefficient.
    r = client.get(f"/api/v1/sessions/{session_id}/locations/LOC2/calibration", params={"format": "kalibr"})
    assert loc2["calibration"]["dist_model"] == "k1k2p1p2" and r.status_code == 200, r.text
    exported = client.get(f"/api/v1/sessions/{session_id}/locations/LOC2/calibration", params={"format": "opencv"})
    added = client.post(f"/api/v1/sessions/{session_id}/locations",
                        files={"file": ("loc2.yml", exported.content, "application/x-yaml")},
                        data={"label": "LOC2copy", "d_mm": str(loc2["d_mm"])})
    assert added.status_code == 201, added.text
    copy = added.json()
    assert copy["calibration"]["source"] == "imported"
    assert copy["delta_y_mean_mm"] == pytest.approx(loc2["delta_y_mean_mm"], abs=1e-6)
    assert copy["overall_error_mm"] == pytest.approx(loc2["overall_error_mm"], abs=1e-6)
    again = client.post(f"/api/v1/sessions/{session_id}/locations",
                        files={"file": ("loc2.yml", exported.content)}, data={"label": "LOC2copy", "d_mm": "1"})
    assert again.status_code == 409


def test_delete_session(client, imported, db_factory, migrated) -> None:
    _, session_id, _ = imported
    assert client.delete(f"/api/v1/sessions/{session_id}").status_code == 204
    assert client.get(f"/api/v1/sessions/{session_id}").status_code == 404
    assert client.delete(f"/api/v1/sessions/{session_id}").status_code == 404
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(CameraLocation)) == 0


def _zip_with(folder: Path, replace: dict[str, bytes | None]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(folder.rglob("*")):
            rel = p.relative_to(folder).as_posix()
            if p.is_file() and rel not in replace:
                z.write(p, rel)
        for rel, data in replace.items():
            if data is not None:
                z.writestr(rel, data)
    return buf.getvalue()


def _nothing_left(client, db_factory, migrated) -> None:
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Session)) == 0
        assert db.scalar(select(func.count()).select_from(Image)) == 0
    assert _files_under(migrated.data_dir / "images") == []
    assert _files_under(migrated.data_dir / "staging") == []
    assert client.get("/api/v1/sessions").json() == []


def test_a_bad_manifest_is_a_422_at_once_and_leaves_nothing(client, simulated, db_factory, migrated) -> None:
    folder, _ = simulated()
    r = _upload(client, _zip_with(folder, {"session.json": b'{"name": "x"}'}))
    assert r.status_code == 422 and "board: missing required field" in r.json()["detail"]
    _nothing_left(client, db_factory, migrated)


def test_a_failing_job_names_the_file_and_leaves_nothing(client, simulated, db_factory, migrated) -> None:
    folder, _ = simulated()
    r = _upload(client, _zip_with(folder, {"LOC2/03.png": b"this is not an image"}))
    assert r.status_code == 202
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "failed"
    assert "LOC2" in job["error"] and "03" in job["error"] and "not a PNG" in job["error"]
    assert client.get(f"/api/v1/sessions/{r.json()['session_id']}").status_code == 404
    _nothing_left(client, db_factory, migrated)
    with db_factory() as db:
        assert db.get(Job, job["id"]).session_id is None


def test_cli_import_and_report_match_the_api(client, simulated, migrated, monkeypatch) -> None:
    from click.testing import CliRunner

    from vantage.cli.main import cli
    from vantage.settings import get_settings

    folder, zip_path = simulated()
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    if migrated.database_url:
        monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.database_url)
    get_settings.cache_clear()
    try:
        result = CliRunner().invoke(cli, ["import", str(folder)])
        assert result.exit_code == 0, result.output
        session_id = int(result.output.split("session ")[1].split()[0])
        cli_report = json.loads(CliRunner().invoke(cli, ["report", str(session_id), "--json"]).output)
    finally:
        get_settings.cache_clear()
    api_report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    assert cli_report == api_report
    dys = np.array([loc["delta_y_mean_mm"] for loc in api_report["locations"]])
    assert np.all(np.isfinite(dys))


def _comparable(report: dict) -> dict:
    """The report without what must differ between two imports (ids, timestamps)."""
    r = json.loads(json.dumps(report))
    r.pop("session")
    for loc in r["locations"]:
        loc.pop("id")
    return r


def test_export_then_import_reproduces_the_report(client, imported, tmp_path) -> None:
    _, session_id, _ = imported
    assert exclude_views(client, session_id, "LOC3", ["02"])[0]["status"] == "done"
    loc2 = client.get(f"/api/v1/sessions/{session_id}/locations/LOC2/calibration", params={"format": "opencv"})
    client.post(f"/api/v1/sessions/{session_id}/locations",
                files={"file": ("loc2.yml", loc2.content)}, data={"label": "LOC9", "d_mm": "2000"})
    original = client.get(f"/api/v1/sessions/{session_id}/report").json()
    response = client.get(f"/api/v1/sessions/{session_id}/export.zip")
    assert response.status_code == 200 and response.headers["content-type"] == "application/zip"
    with zipfile.ZipFile(io.BytesIO(response.content)) as z:
        names = set(z.namelist())
        manifest = json.loads(z.read("session.json"))
    assert {"session.json", "tracker.csv", "LOC9/calibration.yml", "LOC1/01.png"} <= names
    assert next(loc for loc in manifest["locations"] if loc["label"] == "LOC3")["exclude"] == ["02"]
    again = _upload(client, response.content)
    assert again.status_code == 202, again.text
    assert wait_for_job(client, again.json()["job_url"])["status"] == "done"
    copy = client.get(f"/api/v1/sessions/{again.json()['session_id']}/report").json()
    assert _comparable(copy) == _comparable(original)


def test_extend_a_session_with_a_location_tracker_readings_and_bursts(client, simulated, migrated) -> None:
    """Import without tracker readings, then add them, a new location and bursts: results are recomputed."""
    folder, _ = simulated()
    files = {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
    manifest = json.loads(files["session.json"])
    manifest["locations"] = manifest["locations"][:2]
    first = {k: v for k, v in files.items() if k.startswith(("LOC1/", "LOC2/"))}
    first["session.json"] = json.dumps(manifest).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for k, v in first.items():
            z.writestr(k, v)
    r = _upload(client, buf.getvalue())
    session_id = r.json()["session_id"]
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    before = client.get(f"/api/v1/sessions/{session_id}/report").json()
    assert all(loc["overall_error_mm"] is None for loc in before["locations"])

    loc3 = json.loads(files["session.json"])["locations"][2]
    ext = {k: v for k, v in files.items() if k.startswith("LOC3/")}
    ext["session.json"] = json.dumps({"format": "vantage-session/1", "locations": [loc3]}).encode()
    ext["tracker.csv"] = files["tracker.csv"]
    for k in range(3):  # a 3-frame burst at stop 01 of LOC1: the same image three times
        ext[f"LOC1/bursts/01/{k:03d}.png"] = files["LOC1/01.png"]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for k, v in ext.items():
            z.writestr(k, v)
    response = client.post(f"/api/v1/sessions/{session_id}/extend",
                           files={"archive": ("ext.zip", buf.getvalue(), "application/zip")})
    assert response.status_code == 202, response.text
    job = wait_for_job(client, response.json()["job_url"])
    assert job["status"] == "done", job
    after = client.get(f"/api/v1/sessions/{session_id}/report").json()
    assert [loc["label"] for loc in after["locations"]] == ["LOC1", "LOC2", "LOC3"]
    assert all(loc["overall_error_mm"] is not None for loc in after["locations"])
    assert after["tracker"]["n_readings"] == len(files["tracker.csv"].decode().strip().splitlines()) - 1
    loc1 = after["locations"][0]
    assert [t["n_frames"] for t in loc1["averaging"]] == [1, 2, 4, 8, 16, 32]
    assert loc1["averaging"][0]["corner_scatter_px"] is not None  # 3 frames: three 1-frame groups
    assert loc1["averaging"][2]["corner_scatter_px"] is None  # no 4-frame group in a 3-frame burst
    # LOC1's images did not change, but LOC3's views joined the shared camera model (the default
    # analysis.intrinsics): LOC1 is re-posed under it, and its ΔY moves within its σ.
    assert loc1["uncertainty"]["intrinsics_source"] == "joint solve over 18 views of 3 location(s)"
    shift = abs(loc1["delta_y_mean_mm"] - before["locations"][0]["delta_y_mean_mm"])
    assert 0 < shift < 3 * loc1["uncertainty"]["delta_y_mean_sigma_mm"], (shift, loc1["uncertainty"])
    # Excluding a view re-solves LOC1; its frame-processing study is redone only when the intrinsics it used
    # moved by more than their σ (`resolve.study_still_holds`), and otherwise kept with the model it used.
    job, resolved = exclude_views(client, session_id, "LOC1", ["02"])
    assert job["status"] == "done", job
    used_before = loc1["uncertainty"]["study_intrinsics"]
    used_after = resolved["uncertainty"]["study_intrinsics"]
    if used_after == used_before:  # kept: the rows are the same rows, made with the model recorded
        assert resolved["averaging"] == loc1["averaging"]
        assert resolved["calibration"]["fx"] != loc1["calibration"]["fx"]  # while the location was re-solved
    else:  # redone under the new model
        assert resolved["averaging"][0]["rms_px"] != loc1["averaging"][0]["rms_px"]
    assert exclude_views(client, session_id, "LOC1", [])[0]["status"] == "done"
    after = client.get(f"/api/v1/sessions/{session_id}/report").json()
    # Tracker readings alone re-run the existing studies (the rows are updated in place).
    buf_tracker = io.BytesIO()
    with zipfile.ZipFile(buf_tracker, "w") as z:
        z.writestr("tracker.csv", files["tracker.csv"])
    again = client.post(f"/api/v1/sessions/{session_id}/extend", files={"archive": ("t.zip", buf_tracker.getvalue())})
    assert wait_for_job(client, again.json()["job_url"])["status"] == "done"
    rerun = client.get(f"/api/v1/sessions/{session_id}/report").json()
    assert rerun["locations"][0]["averaging"] == after["locations"][0]["averaging"]

    def figures(report: dict) -> list:  # the filter study's figures (its costs come from the cost model)
        return list(report["locations"][0]["filters"]["rows"])

    assert figures(rerun) == figures(after) and len(figures(after)) == 10
    # a 3-frame burst: the default 8-frame candidates are left out with a note, the single-frame ones ran
    assert {r["filter"]: r["groups"] for r in figures(after)}["mean×8"] == 0
    assert {r["filter"]: r["groups"] for r in figures(after)}["gaussian σ=1 px"] == 3
    after = rerun
    # The same extension again: LOC3 exists now, so it is refused in the request, naming it; nothing changes.
    again = client.post(f"/api/v1/sessions/{session_id}/extend", files={"archive": ("ext.zip", buf.getvalue())})
    assert again.status_code == 422, again.text
    assert "LOC3" in again.json()["detail"] and "exist already" in again.json()["detail"]
    # An extension whose folder is neither a location nor declared is refused in the request as well.
    stray = io.BytesIO()
    with zipfile.ZipFile(stray, "w") as z:
        z.writestr("LOC7/bursts/01/000.png", files["LOC1/01.png"])
    again = client.post(f"/api/v1/sessions/{session_id}/extend", files={"archive": ("s.zip", stray.getvalue())})
    assert again.status_code == 422 and "folder LOC7/ is neither a location" in again.json()["detail"], again.text
    assert client.get(f"/api/v1/sessions/{session_id}/report").json() == after
    assert not [p for p in (migrated.data_dir / "staging").rglob("*") if p.is_file()]


def test_calibration_file_of_another_camera_or_board_is_refused_naming_both(client, imported) -> None:
    from tests.test_bad_input import _calibration_yml

    _, session_id, _ = imported
    url = f"/api/v1/sessions/{session_id}/locations"
    before = client.get(f"/api/v1/sessions/{session_id}/report").json()
    small = client.post(url, files={"file": ("c.yml", _calibration_yml((640, 480), (11, 8, 15.0)))},
                        data={"label": "SMALL", "d_mm": "10"})
    assert small.status_code == 422
    assert "640×480 px" in small.json()["detail"] and "1280×960 px" in small.json()["detail"]
    board = client.post(url, files={"file": ("c.yml", _calibration_yml((1280, 960), (9, 6, 25.0)))},
                        data={"label": "BOARD", "d_mm": "10"})
    assert board.status_code == 422
    assert "9x6 board of 25 mm" in board.json()["detail"] and "11x8 of 15 mm" in board.json()["detail"]
    after = client.get(f"/api/v1/sessions/{session_id}/report").json()
    assert [loc["label"] for loc in after["locations"]] == [loc["label"] for loc in before["locations"]]
    fits = client.post(url, files={"file": ("c.yml", _calibration_yml((1280, 960), (11, 8, 15.0)))},
                       data={"label": "FITS", "d_mm": "10"})
    assert fits.status_code == 201, fits.text


def test_excluding_a_stop_whose_board_was_not_found_is_a_note(client, simulated, migrated) -> None:
    folder, _ = simulated()
    blank = cv2.imencode(".png", np.full((960, 1280), 128, np.uint8))[1].tobytes()
    manifest = json.loads((folder / "session.json").read_text())
    manifest["locations"][1]["exclude"] = ["03"]
    data = _zip_with(folder, {"LOC2/03.png": blank, "session.json": json.dumps(manifest).encode()})
    response = _upload(client, data)
    assert response.status_code == 202, response.text
    job = wait_for_job(client, response.json()["job_url"])
    assert job["status"] == "done", job
    loc2 = client.get(f"/api/v1/sessions/{response.json()['session_id']}/report").json()["locations"][1]
    view = next(v for v in loc2["views"] if v["stop"] == "03")
    assert not view["detected"] and "no chessboard grid of any size seen" in view["failure_reason"]
    warnings = loc2["calibration"]["verdict"]["warnings"]
    assert "stop(s) 03 excluded, but their board was not found anyway" in warnings
    page = client.get(f"/sessions/{response.json()['session_id']}")
    assert page.status_code == 200 and "warning: stop(s) 03 excluded, but their board was not found anyway" in page.text
