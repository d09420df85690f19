"""Hand-eye through the whole pipeline: a simulated session with `--robot` (rendered images, detection,
calibration) imported through the real API; the report's `handeye` per location against the truth the
simulator wrote, the evidence check without a tracker, and bad robot input refused with nothing stored."""

from __future__ import annotations

import io
import json
import math
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select

from tests.sessions_support import exclude_views, post_extension, wait_for_job
from vantage.core.handeye import rotation_angle_deg
from vantage.store.models import HandEye, RobotPose, Session

pytestmark = pytest.mark.slow


def _zip_folder(folder: Path, drop: tuple[str, ...] = (), replace: dict[str, bytes] | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.rglob("*")):
            rel = p.relative_to(folder).as_posix()
            if p.is_file() and rel not in drop and rel != "ground_truth.json":
                z.writestr(rel, (replace or {}).get(rel, p.read_bytes()))
        for rel, data in (replace or {}).items():
            if not (folder / rel).exists():
                z.writestr(rel, data)
    return buf.getvalue()


def _upload(client, data: bytes):
    return client.post("/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")})


def _import(client, data: bytes) -> dict:
    r = _upload(client, data)
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    return client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()


@pytest.fixture(scope="module")
def robot_session(simulated):
    folder, _ = simulated(locations=3, stops=8, robot=True)
    return folder, json.loads((folder / "ground_truth.json").read_text())


def test_simulator_writes_robot_csv_and_truth(robot_session) -> None:
    folder, truth = robot_session
    manifest = json.loads((folder / "session.json").read_text())
    assert manifest["robot"] == {"rotation": "axis_angle_rad", "name": "sim-robot", "mount": "eye_to_hand"}
    assert (folder / "robot.csv").read_text().splitlines()[0] == "stop,x_mm,y_mm,z_mm,rx_rad,ry_rad,rz_rad"
    for loc in truth["locations"]:
        assert np.asarray(loc["base_from_cam"]["matrix"]).shape == (4, 4)
    # base_from_cam · cam_from_board = base_from_flange(true) · flange_from_board at every stop
    X = np.asarray(truth["flange_from_board"]["matrix"])
    loc = truth["locations"][0]
    B = np.asarray(loc["base_from_cam"]["matrix"])
    for view, stop in zip(loc["views"], truth["robot"]["stops"], strict=True):
        F = np.asarray(stop["base_from_flange_true"]["matrix"])
        np.testing.assert_allclose(B @ np.asarray(view["cam_from_board"]["matrix"]), F @ X, atol=1e-6)


def test_import_recovers_base_from_cam_and_reports_handeye(client, robot_session) -> None:
    folder, truth = robot_session
    report = _import(client, _zip_folder(folder))
    X_true = np.asarray(truth["flange_from_board"]["matrix"])
    T_tw = np.asarray(truth["tracker"]["tracker_from_world"]["matrix"])
    T_wb = np.asarray(truth["robot"]["world_from_base"]["matrix"])
    for loc, loc_true in zip(report["locations"], truth["locations"], strict=True):
        he = loc["handeye"]
        assert he is not None and he["method"] == "refined", he
        B, B_true = np.asarray(he["base_from_cam"]), np.asarray(loc_true["base_from_cam"]["matrix"])
        rot, mm = rotation_angle_deg(B[:3, :3], B_true[:3, :3]), float(np.linalg.norm(B[:3, 3] - B_true[:3, 3]))
        print(f"{loc['label']}: base_from_cam off by {rot:.4f} deg, {mm:.3f} mm; overall {he['overall_mm']:.4f} mm, "
              f"LOO {he['loo_overall_mm']:.4f} mm, sd {he['base_from_cam_sd']}, intrinsics {he['intrinsics_sd']}")
        # Through the images' own calibration the intrinsics' error (fx 0.1–0.2 %, principal point ≈ 2 px
        # on 8 views) passes straight into base_from_cam: measured 0.76–2.1 mm and 0.01–0.08° here, against
        # 1 mm / 0.05° with the true intrinsics (test_handeye). The reported σ must then say so.
        assert rot < 0.15 and mm < 3.0, (loc["label"], rot, mm)
        sd = he["intrinsics_sd"]
        total_rot = math.hypot(sd["rotation_deg"], he["base_from_cam_sd"]["rotation_deg"])
        assert rot < 4 * total_rot, (loc["label"], rot, total_rot)
        X = np.asarray(he["flange_from_board"])
        assert np.linalg.norm(X[:3, 3] - X_true[:3, 3]) < 3.0
        for key in ("ex_mm", "ey_mm", "ez_mm", "overall_mm", "rms_mm", "max_mm", "loo_overall_mm",
                    "solver_spread_deg", "solver_spread_mm", "order_spread_mm", "rotation_diversity_deg"):
            assert isinstance(he[key], float) and math.isfinite(he[key]), key
        assert set(he["solvers"]) == {"shah", "li", "tsai", "park", "horaud", "andreff", "daniilidis"}
        assert len(he["per_stop"]) == 8 and he["robot"]["rotation"] == "axis_angle_rad"
        assert he["tracker_overall_mm"] == loc["overall_error_mm"]
        # tracker_from_base: the simulated robot is exact up to its repeatability, so the registration
        # recovers tracker_from_world · world_from_base.
        tfb = he["tracker_from_base"]
        T = np.asarray(tfb["matrix"])
        T_true = T_tw @ T_wb
        assert rotation_angle_deg(T[:3, :3], T_true[:3, :3]) < 0.05 and np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 1.0
        assert tfb["overall_mm"] < 0.2


def test_robot_error_against_the_error_at_the_truth(client, robot_session) -> None:
    """The injected noise (the robot's repeatability, the images' noise through detection and
    calibration) leaves an error at the true transforms. Through the images' own calibration most of
    it is a common bias of the board poses (the intrinsics' error: measured 1.96 mm at LOC1 with 8
    views), which the fitted base_from_cam absorbs: the robot-based error (0.45 mm there) is then a
    self-consistency figure, lower than the error to the truth — never higher. With the true
    intrinsics it is within 20 % of the noise's expectation (test_handeye)."""
    folder, truth = robot_session
    report = _import(client, _zip_folder(folder))
    X = np.asarray(truth["flange_from_board"]["matrix"])
    reported = {s["stop"]: np.asarray(s["base_from_flange_reported"]["matrix"]) for s in truth["robot"]["stops"]}
    b = report["board"]
    c = np.array([b["width_mm"] / 2, b["height_mm"] / 2, 0.0, 1.0])
    import cv2

    for loc, loc_true in zip(report["locations"], truth["locations"], strict=True):
        B = np.asarray(loc_true["base_from_cam"]["matrix"])
        norms = []
        for v in loc["views"]:
            C = np.eye(4)
            C[:3, :3], C[:3, 3] = cv2.Rodrigues(np.asarray(v["rvec"]))[0], v["tvec_mm"]
            norms.append(np.linalg.norm((B @ C @ c - reported[v["stop"]] @ X @ c)[:3]))
        at_truth = float(np.mean(norms))
        print(f"{loc['label']}: error at the truth {at_truth:.4f} mm, fitted {loc['handeye']['overall_mm']:.4f} mm")
        assert loc["handeye"]["overall_mm"] <= 1.05 * at_truth
        assert loc["handeye"]["loo_overall_mm"] >= loc["handeye"]["overall_mm"]


def test_without_a_tracker_the_evidence_uses_the_robot(client, simulated) -> None:
    folder, _ = simulated(locations=3, stops=6, robot=True)
    report = _import(client, _zip_folder(folder, drop=("tracker.csv",)))
    assert all(loc["overall_error_mm"] is None for loc in report["locations"])
    assert all(loc["handeye"]["tracker_from_base"] is None for loc in report["locations"])
    ev = report["evidence"]
    assert ev["error_source"] == "robot", ev
    assert "No laser tracker" in ev["statements"][0]


@pytest.mark.parametrize("case", ["nan", "unknown stop", "repeat"])
def test_bad_robot_csv_fails_the_job_and_stores_nothing(client, robot_session, db_factory, case: str) -> None:
    folder, _ = robot_session
    text = (folder / "robot.csv").read_text()
    lines = text.splitlines()
    if case == "nan":
        cells = lines[3].split(",")
        cells[2] = "nan"
        lines[3] = ",".join(cells)
        expected = "robot.csv line 4 (stop '03'): y_mm is 'nan'"
    elif case == "unknown stop":
        lines.append("99,100,200,300,0.1,0.2,0.3")
        expected = "robot.csv line 10: stop '99' matches no image"
    else:
        lines.append(lines[1])
        expected = "robot.csv line 10: stop '01' repeats line 2"
    r = _upload(client, _zip_folder(folder, replace={"robot.csv": ("\n".join(lines) + "\n").encode()}))
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "failed" and expected in job["error"], job
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Session)) == 0
        assert db.scalar(select(func.count()).select_from(RobotPose)) == 0
        assert db.scalar(select(func.count()).select_from(HandEye)) == 0


@pytest.mark.parametrize("case", ["csv without block", "block without csv", "bad rotation"])
def test_bad_robot_manifest_is_a_422(client, robot_session, db_factory, case: str) -> None:
    folder, _ = robot_session
    manifest = json.loads((folder / "session.json").read_text())
    drop: tuple[str, ...] = ()
    if case == "csv without block":
        del manifest["robot"]
        expected = "robot.csv: session.json has no \"robot\" block"
    elif case == "block without csv":
        drop = ("robot.csv",)
        expected = "a robot is declared but there is no robot.csv"
    else:
        manifest["robot"]["rotation"] = "rodrigues"
        expected = "robot.rotation"
    r = _upload(client, _zip_folder(folder, drop=drop, replace={"session.json": json.dumps(manifest).encode()}))
    assert r.status_code == 422 and expected in r.json()["detail"], r.text
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Session)) == 0


def _canonical(report: dict) -> bytes:
    """The report's bytes without what names the stored copy (ids, the creation time), keys sorted (as
    tests/test_report_determinism.py compares reports)."""
    r = json.loads(json.dumps(report))
    for key in ("id", "created_at", "is_demo"):
        r["session"].pop(key)
    for loc in r["locations"]:
        loc.pop("id")
    return json.dumps(r, sort_keys=True, ensure_ascii=False).encode()


def _stored_robot(db_factory, sid: int) -> list[tuple]:
    with db_factory() as db:
        return [(p.stop_id, p.x_mm, p.y_mm, p.z_mm, p.rvec) for p in db.get(Session, sid).robot_poses]


def _export_and_reimport(client, db_factory, first: dict) -> None:
    """Export → import of a robot session: the very robot rows stored again, and the report the same bytes."""
    exported = client.get(f"/api/v1/sessions/{first['session']['id']}/export.zip")
    assert exported.status_code == 200
    second = _import(client, exported.content)
    assert _stored_robot(db_factory, second["session"]["id"]) == _stored_robot(db_factory, first["session"]["id"])
    assert all(loc["handeye"]["method"] == "refined" for loc in second["locations"])
    # the one name that differs: the convention of the file read (an export writes rotation vectors)
    conventions = [{loc["handeye"]["robot"].pop("rotation") for loc in r["locations"]} for r in (first, second)]
    assert conventions[1] == {"axis_angle_rad"}
    assert _canonical(second) == _canonical(first)


def test_export_round_trip_keeps_the_robot(client, robot_session, db_factory, tmp_path) -> None:
    """Imported in quaternions (stored as the rotation vectors of their matrices, full-precision floats), exported
    as rotation vectors, imported again: the same rows and report to the bit."""
    from vantage.core.robot_pose import read_robot_poses, write_robot_csv

    folder, _ = robot_session
    poses = read_robot_poses(folder / "robot.csv", "axis_angle_rad")
    manifest = json.loads((folder / "session.json").read_text())
    manifest["robot"]["rotation"] = "quat_wxyz"
    quat = {"robot.csv": write_robot_csv(poses.stops, poses.base_from_flange, "quat_wxyz").encode(),
            "session.json": json.dumps(manifest).encode()}
    _export_and_reimport(client, db_factory, _import(client, _zip_folder(folder, replace=quat)))
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_placements_filter_and_sort_on_the_handeye_error(client, robot_session) -> None:
    folder, _ = robot_session
    report = _import(client, _zip_folder(folder))
    errors = sorted(loc["handeye"]["overall_mm"] for loc in report["locations"])
    page = client.get("/api/v1/placements", params={"sort": "handeye_error_mm", "desc": "false"}).json()
    assert [r["handeye_error_mm"] for r in page["rows"]] == pytest.approx(errors)
    cut = (errors[0] + errors[1]) / 2
    page = client.get("/api/v1/placements", params={"max_handeye_error_mm": cut}).json()
    assert page["total"] == 1 and page["rows"][0]["handeye_error_mm"] == pytest.approx(errors[0])
    csv_text = client.get("/api/v1/placements.csv", params={"max_handeye_error_mm": cut}).text
    assert csv_text.splitlines()[0].endswith(",handeye_error_mm")
    html = client.get("/placements", params={"max_handeye_error_mm": cut}).text
    assert html.count('class="handeye-error"') == 1
    bad = client.get("/api/v1/placements", params={"max_handeye_error_mm": -1})
    assert bad.status_code == 422


def test_recording_shows_the_robot_base_flanges_and_chain(client, robot_session, db_factory, migrated,
                                                          tmp_path) -> None:
    from tests.test_viewer import Rrd
    from vantage_viewer.reader import read_session
    from vantage_viewer.recording import recording_bytes

    folder, _ = robot_session
    report = _import(client, _zip_folder(folder))
    with db_factory() as db:
        session = read_session(db, report["session"]["id"], migrated.data_dir)
    path = tmp_path / "s.rrd"
    path.write_bytes(recording_bytes(session, undistort=False))
    rrd = Rrd(path)
    assert "/world/robot" in rrd.entities_with("Transform3D:translation")
    flanges = np.array(rrd.static("/world/robot/flanges", "Points3D:positions"))
    stored = np.array([session.robot[s][:3, 3] for s in sorted(session.robot)])
    np.testing.assert_allclose(flanges, stored, rtol=1e-6)
    for loc in report["locations"]:
        strips = rrd.static(f"/world/robot/chain/{loc['label']}", "LineStrips3D:strips")
        assert len(strips) == 2 * loc["handeye"]["n_stops"]
        # robot chain ends at the robot's board centre, the camera's at the seen one: their gap is ‖e‖
        gaps = [np.linalg.norm(np.array(strips[2 * i][-1]) - np.array(strips[2 * i + 1][-1]))
                for i in range(loc["handeye"]["n_stops"])]
        np.testing.assert_allclose(gaps, [s["norm_mm"] for s in loc["handeye"]["per_stop"]], atol=2e-3)


def test_extension_adds_a_robot_to_a_stored_session(client, robot_session, db_factory) -> None:
    folder, _ = robot_session
    manifest = json.loads((folder / "session.json").read_text())
    robot_block = manifest.pop("robot")
    first = _import(client, _zip_folder(folder, drop=("robot.csv",),
                                        replace={"session.json": json.dumps(manifest).encode()}))
    sid = first["session"]["id"]
    assert all(loc["handeye"] is None for loc in first["locations"])

    def extend(files: dict[str, bytes]):
        return post_extension(client, sid, files)

    robot_csv = (folder / "robot.csv").read_bytes()
    refused = extend({"robot.csv": robot_csv})  # no convention anywhere yet
    assert refused.status_code == 422 and "no \"robot\" block" in refused.json()["detail"]
    r = extend({"robot.csv": robot_csv, "session.json": json.dumps({"robot": robot_block}).encode()})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    report = client.get(f"/api/v1/sessions/{sid}/report").json()
    for loc in report["locations"]:
        assert loc["handeye"]["method"] == "refined" and loc["handeye"]["robot"]["name"] == "sim-robot"
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(RobotPose)) == 8
    # The stored convention now serves a later robot.csv without a robot block.
    again = extend({"robot.csv": robot_csv})
    assert again.status_code == 202, again.text
    assert wait_for_job(client, again.json()["job_url"])["status"] == "done"


def test_excluding_a_view_re_solves_the_hand_eye(client, robot_session) -> None:
    folder, _ = robot_session
    report = _import(client, _zip_folder(folder))
    sid, label = report["session"]["id"], report["locations"][1]["label"]
    job, after = exclude_views(client, sid, label, ["03"])
    assert job["status"] == "done", job
    assert after["handeye"]["n_stops"] == 7 and "03" not in [s["stop"] for s in after["handeye"]["per_stop"]]


def test_cli_import_of_a_robot_folder_and_report(robot_session, migrated, monkeypatch) -> None:
    from click.testing import CliRunner

    from vantage.cli.main import cli
    from vantage.settings import get_settings

    folder, _ = robot_session
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    if migrated.database_url:
        monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.database_url)
    get_settings.cache_clear()
    try:
        result = CliRunner().invoke(cli, ["import", str(folder)])
        assert result.exit_code == 0, result.output
        session_id = int(result.output.split("session ")[1].split()[0])
        text = CliRunner().invoke(cli, ["report", str(session_id)]).output
    finally:
        get_settings.cache_clear()
    lines = [line.strip() for line in text.splitlines() if line.strip().startswith("hand-eye (robot reference)")]
    assert len(lines) == 3 and all("mm in the robot base" in line and "error overall" in line for line in lines)


def test_deleting_the_session_deletes_its_robot_and_hand_eye(client, robot_session, db_factory) -> None:
    folder, _ = robot_session
    report = _import(client, _zip_folder(folder))
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(HandEye)) == 3
    assert client.delete(f"/api/v1/sessions/{report['session']['id']}").status_code in (200, 204)
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(RobotPose)) == 0
        assert db.scalar(select(func.count()).select_from(HandEye)) == 0


def test_eye_in_hand_session_through_the_import_and_page(client, simulated, db_factory) -> None:
    """session.json's robot.mount eye_in_hand: stored on the session, solved as the dual problem, reported
    as flange_from_cam + base_from_board near the simulator's truth, the page names the mount."""
    folder, _ = simulated(locations=1, stops=8, robot=True, mount="eye_in_hand")
    truth = json.loads((folder / "ground_truth.json").read_text())
    report = _import(client, _zip_folder(folder))
    he = report["locations"][0]["handeye"]
    assert he["mount"] == "eye_in_hand" and he["camera_transform"] == "flange_from_cam", he
    assert he["robot"]["mount"] == "eye_in_hand" and he["tracker_from_base"] is None
    Y, Y_true = np.asarray(he["flange_from_cam"]), np.asarray(truth["locations"][0]["flange_from_cam"]["matrix"])
    assert rotation_angle_deg(Y[:3, :3], Y_true[:3, :3]) < 0.15 and np.linalg.norm(Y[:3, 3] - Y_true[:3, 3]) < 3.0
    with db_factory() as db:
        assert db.get(Session, report["session"]["id"]).robot_mount == "eye_in_hand"
    page = client.get(f"/sessions/{report['session']['id']}")
    assert page.status_code == 200 and "eye-in-hand" in page.text and "flange_from_cam" in page.text
    _export_and_reimport(client, db_factory, report)
