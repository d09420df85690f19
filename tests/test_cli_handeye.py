"""`vantage handeye` through click's CliRunner: `vantage calibrate --json` of simulated images, then the
hand-eye of that location from robot.csv in two conventions; bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from vantage.cli.main import cli
from vantage.core.handeye import rotation_angle_deg
from vantage.core.robot_pose import read_robot_poses, write_robot_csv

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def poses(simulated, tmp_path_factory):
    folder, _ = simulated(locations=3, stops=8, robot=True)
    images = [str(p) for p in sorted((folder / "LOC2").glob("*.png"))]
    res = CliRunner().invoke(cli, ["calibrate", *images, "--board", "11x8", "--square-mm", "15", "--json"])
    assert res.exit_code == 0, res.output
    path = tmp_path_factory.mktemp("handeye") / "poses.json"
    path.write_text(res.output)
    return folder, path, json.loads((folder / "ground_truth.json").read_text())


def test_handeye_json_recovers_the_camera(poses) -> None:
    folder, path, truth = poses
    res = CliRunner().invoke(cli, ["handeye", str(path), str(folder / "robot.csv"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    B, B_true = np.asarray(doc["base_from_cam"]), np.asarray(truth["locations"][1]["base_from_cam"]["matrix"])
    # As through the import: the images' own calibration limits it (test_handeye_import has the numbers).
    assert rotation_angle_deg(B[:3, :3], B_true[:3, :3]) < 0.15 and np.linalg.norm(B[:3, 3] - B_true[:3, 3]) < 3.0
    assert doc["corners"].startswith("projected") and doc["n_stops"] == 8
    assert doc["stops_without_robot_pose"] == [] and doc["robot_stops_without_view"] == []
    assert doc["overall_mm"] < 1.0 and set(doc["solvers"]) >= {"shah", "li", "tsai", "park"}


def test_handeye_same_answer_from_a_kuka_file(poses, tmp_path: Path) -> None:
    folder, path, _ = poses
    ur = read_robot_poses(folder / "robot.csv", "axis_angle_rad")
    kuka = tmp_path / "kuka.csv"
    kuka.write_text(write_robot_csv(ur.stops, ur.base_from_flange, "euler_zyx_deg"))
    a = json.loads(CliRunner().invoke(cli, ["handeye", str(path), str(folder / "robot.csv"), "--json"]).output)
    b = json.loads(CliRunner().invoke(cli, ["handeye", str(path), str(kuka), "--rotation", "euler_zyx_deg",
                                            "--json"]).output)
    np.testing.assert_allclose(a["base_from_cam"], b["base_from_cam"], atol=1e-3)


def test_handeye_table(poses) -> None:
    folder, path, _ = poses
    res = CliRunner().invoke(cli, ["handeye", str(path), str(folder / "robot.csv")])
    assert res.exit_code == 0, res.output
    assert "base_from_cam (mm; the camera in the robot base frame):" in res.output
    assert "robot-based error" in res.output and "daniilidis" in res.output


def test_handeye_bad_input(poses, tmp_path: Path) -> None:
    folder, path, _ = poses
    wrong = CliRunner().invoke(cli, ["handeye", str(path), str(folder / "robot.csv"), "--rotation", "quat_wxyz"])
    assert wrong.exit_code == 1 and "robot.rotation 'quat_wxyz' needs the columns" in wrong.output
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"fx": 1000}))
    res = CliRunner().invoke(cli, ["handeye", str(bad), str(folder / "robot.csv")])
    assert res.exit_code == 1 and "bad.json: malformed camera poses" in res.output
    doc = json.loads(path.read_text())
    doc["views"][0]["tvec"] = [float("nan"), 0.0, 1.0]
    bad.write_text(json.dumps(doc))
    res = CliRunner().invoke(cli, ["handeye", str(bad), str(folder / "robot.csv")])
    assert res.exit_code == 1 and "non-finite pose" in res.output


def test_handeye_eye_in_hand_recovers_flange_from_cam(simulated, tmp_path: Path) -> None:
    """`vantage simulate --robot --mount eye_in_hand` rendered, calibrated, then `vantage handeye --mount
    eye_in_hand`: flange_from_cam and base_from_board against the simulator's truth."""
    folder, _ = simulated(locations=1, stops=8, robot=True, mount="eye_in_hand")
    truth = json.loads((folder / "ground_truth.json").read_text())
    assert json.loads((folder / "session.json").read_text())["robot"]["mount"] == "eye_in_hand"
    images = [str(p) for p in sorted((folder / "LOC1").glob("*.png"))]
    res = CliRunner().invoke(cli, ["calibrate", *images, "--board", "11x8", "--square-mm", "15", "--json"])
    assert res.exit_code == 0, res.output
    path = tmp_path / "poses.json"
    path.write_text(res.output)
    res = CliRunner().invoke(cli, ["handeye", str(path), str(folder / "robot.csv"), "--mount", "eye_in_hand", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["mount"] == "eye_in_hand" and "base_from_cam" not in doc
    Y, Y_true = np.asarray(doc["flange_from_cam"]), np.asarray(truth["locations"][0]["flange_from_cam"]["matrix"])
    # the images' own calibration limits it, as for eye-to-hand above
    assert rotation_angle_deg(Y[:3, :3], Y_true[:3, :3]) < 0.15 and np.linalg.norm(Y[:3, 3] - Y_true[:3, 3]) < 3.0
    Z, Z_true = np.asarray(doc["base_from_board"]), np.asarray(truth["base_from_board"]["matrix"])
    assert np.linalg.norm(Z[:3, 3] - Z_true[:3, 3]) < 3.0
    table = CliRunner().invoke(cli, ["handeye", str(path), str(folder / "robot.csv"), "--mount", "eye_in_hand"])
    assert "flange_from_cam (mm; the camera in the flange (tool0) frame):" in table.output


def test_handeye_matrix_file_in_metres_without_a_mount(simulated, tmp_path: Path) -> None:
    """An eye-in-hand set given as a 4×4 matrix file in metres, no mount and no units said: the checks find
    both, the units are stated, and `--export urdf` prints the camera's joint in metres."""
    from vantage.core.robot_pose_files import write_matrix_poses

    folder, _ = simulated(locations=1, stops=8, robot=True, mount="eye_in_hand")
    truth = json.loads((folder / "ground_truth.json").read_text())
    images = [str(p) for p in sorted((folder / "LOC1").glob("*.png"))]
    res = CliRunner().invoke(cli, ["calibrate", *images, "--board", "11x8", "--square-mm", "15", "--json"])
    assert res.exit_code == 0, res.output
    path = tmp_path / "poses.json"
    path.write_text(res.output)
    robot = read_robot_poses(folder / "robot.csv", "axis_angle_rad")
    matrices = tmp_path / "RobotPosesVec.txt"
    matrices.write_text(write_matrix_poses(robot.base_from_flange, "m"))
    res = CliRunner().invoke(cli, ["handeye", str(path), str(matrices), "--poses-format", "matrix", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["mount"] == "eye_in_hand" and "metres" in doc["units"]
    direction = next(c for c in doc["checks"] if c["name"] == "pose direction and units")
    assert direction["status"] == "fixed" and "eye-in-hand" in direction["message"]
    Y_true = np.asarray(truth["locations"][0]["flange_from_cam"]["matrix"])
    assert np.linalg.norm(np.asarray(doc["flange_from_cam"])[:3, 3] - Y_true[:3, 3]) < 3.0
    urdf = CliRunner().invoke(cli, ["handeye", str(path), str(matrices), "--poses-format", "matrix",
                                    "--export", "urdf"])
    assert urdf.exit_code == 0 and '<parent link="tool0"/>' in urdf.output and "<origin xyz=" in urdf.output
