"""Robot pose files as the tools write them (tests/data/robot-poses/PROVENANCE.md): easy_handeye2's saved
samples and MoveIt Calibration's "save samples" file, read with the format and units detected, checked
against the simulator that made them; and bad pose files refused naming the line (or sample) and the field."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from sqlalchemy import func, select

from tests.sessions_support import post_extension, wait_for_job
from vantage.core import handeye_checks as hc
from vantage.core.robot_pose_files import capture_order, detect_format, read_matrix_poses, read_pose_file
from vantage.core.simulate import build_scene, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.errors import InvalidInputError
from vantage.store.models import RobotPose, Session

DATA = Path(__file__).parent / "data" / "robot-poses"


@pytest.fixture(scope="module")
def truth():
    sc = scenario_from_dict({"path": {"kind": "pickplace", "stops": 8}, "rail": {"locations": 1},
                             "robot": {"enabled": True, "mount": "eye_in_hand"}})
    return robot_truth(build_scene(sc, 4)).base_from_flange_reported


def test_easy_handeye2_samples_as_saved(truth) -> None:
    text = (DATA / "sim_eih.samples").read_text()
    assert detect_format("sim_eih.samples", text) == "easy_handeye"
    pf = read_pose_file(DATA / "sim_eih.samples", "auto", stops=[f"s{i}" for i in range(8)])
    assert pf.poses.rotation == "easy_handeye" and pf.units == "m" and not pf.units_declared
    assert "metres (detected" in pf.units_note and pf.poses.units_note == pf.units_note
    np.testing.assert_allclose(pf.poses.base_from_flange, truth, atol=1e-9)
    # the quaternion is scalar-last (ROS): scipy's reading of the first sample, independently of the reader
    first = yaml.safe_load(text)["samples"][0]["robot"]
    q = first["rotation"]
    R = Rotation.from_quat([q["x"], q["y"], q["z"], q["w"]]).as_matrix()
    np.testing.assert_allclose(pf.poses.base_from_flange[0, :3, :3], R, atol=1e-12)
    assert pf.poses.base_from_flange[0, 0, 3] == pytest.approx(first["translation"]["x"] * 1000.0)


def test_moveit_samples_as_saved_match_the_easy_handeye_file(truth) -> None:
    text = (DATA / "sim_eih_moveit.yaml").read_text()
    assert detect_format("sim_eih_moveit.yaml", text) == "moveit"
    pf = read_pose_file(DATA / "sim_eih_moveit.yaml", "auto")
    assert pf.poses.rotation == "moveit" and pf.units == "m"
    # row by row: the 4th number of the list is x (m), the 13th–16th the 0 0 0 1 row
    raw = yaml.safe_load(text)[0]["effector_wrt_world"]
    assert pf.poses.base_from_flange[0, 0, 3] == pytest.approx(raw[3] * 1000.0) and raw[12:] == [0.0, 0.0, 0.0, 1.0]
    eh = read_pose_file(DATA / "sim_eih.samples", "auto")
    np.testing.assert_allclose(pf.poses.base_from_flange, eh.poses.base_from_flange, atol=1e-9)
    np.testing.assert_allclose(pf.poses.base_from_flange, truth, atol=1e-9)


def test_the_files_own_camera_poses_tell_the_direction() -> None:
    """The camera poses saved beside the robot's (object_wrt_sensor, cam_from_board) pass the direction check:
    the camera rides on the flange, found without being told."""
    doc = yaml.safe_load((DATA / "sim_eih_moveit.yaml").read_text())
    C = np.array([np.array(s["object_wrt_sensor"], dtype=float).reshape(4, 4) for s in doc])
    C[:, :3, 3] *= 1000.0
    F = read_pose_file(DATA / "sim_eih_moveit.yaml", "moveit", units="m").poses.base_from_flange
    pre = hc.prepare(F, C, "eye_to_hand", mount_declared=False, units_declared=True)
    assert pre.refusal is None and pre.mount == "eye_in_hand", pre.checks
    assert pre.checks[1].status == "fixed" and "eye-in-hand" in pre.checks[1].message


def test_capture_order_compares_numbers_as_numbers() -> None:
    assert capture_order(["im_10", "im_2", "im_1"]) == ["im_1", "im_2", "im_10"]
    assert capture_order(["b", "a10", "a9"]) == ["a9", "a10", "b"]


def _matrix_lines(n: int) -> list[str]:
    out = []
    for i in range(n):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0.1 * i, 0.2, -0.05 * i]).as_matrix()
        T[:3, 3] = [0.5 + 0.01 * i, -0.2, 0.8]
        out.append(" ".join(f"{v:.9f}" for v in T.ravel()))
    return out


@pytest.mark.parametrize("case, expected", [
    ("fewer poses", "poses.txt: image s4 (and 0 more) has no pose — 4 poses for 5 images"),
    ("more poses", "poses.txt line 6: pose 6 has no image — 6 poses for 5 images"),
    ("not orthonormal", "poses.txt line 3: the rotation (fields m00…m22) is not orthonormal"),
    ("nan", "poses.txt line 2: field m13 (row 2, column 4) is nan"),
    ("huge", "poses.txt: pose 4 has a position of 5e+09 mm"),
    ("not a number", "poses.txt line 5: field m03 is 'x'"),
    ("duplicated stops", "poses.txt: stop id(s) s1 repeated"),
])
def test_bad_matrix_files_are_refused_naming_line_and_field(case: str, expected: str) -> None:
    lines = _matrix_lines(5)
    stops = [f"s{i}" for i in range(5)]
    if case == "fewer poses":
        lines = lines[:4]
    elif case == "more poses":
        lines.append(lines[0])
    elif case == "not orthonormal":
        cells = lines[2].split()
        cells[0] = "1.5"
        lines[2] = " ".join(cells)
    elif case == "nan":
        cells = lines[1].split()
        cells[7] = "nan"
        lines[1] = " ".join(cells)
    elif case == "huge":
        cells = lines[3].split()
        cells[3] = "5e6"
        lines[3] = " ".join(cells)
    elif case == "not a number":
        cells = lines[4].split()
        cells[3] = "x"
        lines[4] = " ".join(cells)
    else:
        stops[2] = "s1"
    with pytest.raises(InvalidInputError) as err:
        read_matrix_poses("poses.txt", "\n".join(lines) + "\n", stops=stops, units="m")
    assert expected in str(err.value)


def test_bad_yaml_samples_name_the_sample_and_field() -> None:
    doc = yaml.safe_load((DATA / "sim_eih.samples").read_text())
    doc["samples"][2]["robot"]["rotation"]["w"] = 3.0
    with pytest.raises(InvalidInputError, match=r"s.yaml sample 3: field robot.rotation has norm"):
        read_pose_file("s.yaml", "auto", yaml.safe_dump(doc))
    doc["samples"][2]["robot"]["rotation"]["w"] = float("nan")
    with pytest.raises(InvalidInputError, match=r"sample 3: field robot.rotation.w is nan"):
        read_pose_file("s.yaml", "auto", yaml.safe_dump(doc))
    with pytest.raises(InvalidInputError, match=r"x.yaml sample 1: keys a, b; expected `robot`"):
        read_pose_file("x.yaml", "auto", "- {a: 1, b: 2}\n")


def _session_zip(pose_name: str | None, pose_text: str, robot: dict | None,
                 extra: dict[str, bytes] | None = None) -> bytes:
    """A small session: three real board images (OpenCV's left01–03) under location ``cam``, a pose file."""
    manifest = {"format": "vantage-session/1", "name": "pose file", "board": {"cols": 9, "rows": 6, "square_mm": 25},
                "camera": {"name": "cam"}, "locations": [{"label": "cam", "d_mm": 0}], "robot": robot}
    left = Path(__file__).parent / "data" / "opencv-left"
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("session.json", json.dumps(manifest))
        if pose_name is not None:
            z.writestr(pose_name, pose_text)
        for name, data in (extra or {}).items():
            z.writestr(name, data)
        for i in (1, 2, 3):
            z.write(left / f"left0{i}.jpg", f"cam/left0{i}.jpg")
    return buf.getvalue()


@pytest.mark.parametrize("case, expected", [
    ("too few rows", "poses.txt: image left03 (and 0 more) has no pose — 2 poses for 3 images"),
    ("not orthonormal", "poses.txt line 2: the rotation (fields m00…m22) is not orthonormal"),
    ("nan", "poses.txt line 1: field m23 (row 3, column 4) is nan"),
])
def test_a_bad_pose_file_fails_the_import_and_stores_nothing(client, db_factory, case: str, expected: str) -> None:
    lines = _matrix_lines(3)
    if case == "too few rows":
        lines = lines[:2]
    elif case == "not orthonormal":
        cells = lines[1].split()
        cells[5] = "0.2"
        lines[1] = " ".join(cells)
    else:
        cells = lines[0].split()
        cells[11] = "nan"
        lines[0] = " ".join(cells)
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", _session_zip(
        "poses.txt", "\n".join(lines) + "\n", {"poses": "poses.txt"}), "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "failed" and expected in job["error"], job
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Session)) == 0
        assert db.scalar(select(func.count()).select_from(RobotPose)) == 0


@pytest.mark.parametrize("case, expected", [
    ("missing file", "robot.poses names 'poses.txt', which is not a file at the top of the session"),
    ("and robot.csv", "robot.poses names 'poses.txt' and there is a robot.csv too"),
    ("and a rotation", "robot.rotation is for robot.csv"),
    ("neither", "robot.rotation is required with robot.csv"),
])
def test_a_bad_pose_file_declaration_is_a_422(client, db_factory, case: str, expected: str) -> None:
    text = "\n".join(_matrix_lines(3)) + "\n"
    robot: dict = {"poses": "poses.txt"}
    name: str | None = "poses.txt"
    extra = None
    if case == "missing file":
        name = None
    elif case == "and robot.csv":
        extra = {"robot.csv": b"stop,x_mm,y_mm,z_mm,rx_rad,ry_rad,rz_rad\n"}
    elif case == "and a rotation":
        robot["rotation"] = "axis_angle_rad"
    else:
        robot = {"name": "r"}
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", _session_zip(name, text, robot, extra),
                                                                 "application/zip")})
    assert r.status_code == 422 and expected in r.json()["detail"], r.text
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Session)) == 0


def _extend(client, sid: int, files: dict[str, bytes | str]) -> dict:
    r = post_extension(client, sid, files)
    assert r.status_code == 202, r.text
    return wait_for_job(client, r.json()["job_url"])


def _import_job(client, data: bytes) -> int:
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")})
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    return int(r.json()["session_id"])


def _stored_poses(db_factory, sid: int) -> list[tuple]:
    with db_factory() as db:
        return [(p.stop_id, p.x_mm, p.y_mm, p.z_mm, p.rvec) for p in db.get(Session, sid).robot_poses]


def test_an_extension_reads_a_pose_file_as_the_import_does(client, db_factory) -> None:
    """The same pose file and session.json robot block, given to an import or to an extension of the session
    imported without it: the same rows stored (to the bit) and the same hand-eye entry with its units note."""
    text = "\n".join(_matrix_lines(3)) + "\n"
    robot = {"poses": "poses.txt", "format": "matrix", "units": "auto"}
    imported = _import_job(client, _session_zip("poses.txt", text, robot))
    bare = _import_job(client, _session_zip(None, "", None))
    job = _extend(client, bare, {"session.json": json.dumps({"robot": robot}), "poses.txt": text})
    assert job["status"] == "done", job
    assert _stored_poses(db_factory, bare) == _stored_poses(db_factory, imported)
    assert [p[1] for p in _stored_poses(db_factory, bare)] == pytest.approx([500.0, 510.0, 520.0])  # metres → mm
    he = [client.get(f"/api/v1/sessions/{s}/report").json()["locations"][0]["handeye"] for s in (imported, bare)]
    assert "metres" in he[0]["pose_units"]["note"]
    assert he[1] == he[0]


@pytest.mark.parametrize("case, expected", [
    ("too few rows", "poses.txt: image left03 (and 0 more) has no pose — 2 poses for 3 images"),
    ("nan", "poses.txt line 1: field m23 (row 3, column 4) is nan"),
    ("not orthonormal", "poses.txt line 2: the rotation (fields m00…m22) is not orthonormal"),
])
def test_a_bad_pose_file_fails_the_extension_and_stores_nothing(client, db_factory, case: str, expected: str) -> None:
    lines = _matrix_lines(3)
    if case == "too few rows":
        lines = lines[:2]
    elif case == "nan":
        cells = lines[0].split()
        cells[11] = "nan"
        lines[0] = " ".join(cells)
    else:
        cells = lines[1].split()
        cells[5] = "0.2"
        lines[1] = " ".join(cells)
    sid = _import_job(client, _session_zip(None, "", None))
    before = client.get(f"/api/v1/sessions/{sid}/report").content
    job = _extend(client, sid, {"session.json": json.dumps({"robot": {"poses": "poses.txt"}}),
                                "poses.txt": "\n".join(lines) + "\n"})
    assert job["status"] == "failed" and expected in job["error"], job
    assert _stored_poses(db_factory, sid) == []
    with db_factory() as db:
        assert db.get(Session, sid).robot_rotation is None
    assert client.get(f"/api/v1/sessions/{sid}/report").content == before
