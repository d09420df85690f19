"""Pose files as robots and ROS tools write them: 4×4 matrices (mm or m, detected or declared), easy_handeye
samples, MoveIt Calibration samples — read back to the same poses; bad input refused naming the line and field."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from tests.conftest import shared_path
from vantage.core.robot_pose import rotation_values
from vantage.core.robot_pose_files import read_matrix_poses, read_pose_file, write_matrix_poses
from vantage.errors import InvalidInputError


def _poses(n: int = 6, seed: int = 3) -> np.ndarray:
    import cv2
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rng.normal(0, 0.6, 3))[0]
        T[:3, 3] = rng.uniform(-800, 800, 3) + (0, 0, 900)
        out.append(T)
    return np.array(out)


@pytest.mark.parametrize("units", ["mm", "m"])
def test_matrix_file_round_trip_with_units_detected(units: str) -> None:
    T = _poses()
    pf = read_matrix_poses("poses.txt", write_matrix_poses(T, units))
    assert pf.units == units and ("metres" if units == "m" else "millimetres") in pf.units_note
    np.testing.assert_allclose(pf.poses.base_from_flange, T, atol=1e-5)
    assert pf.poses.stops == ("01", "02", "03", "04", "05", "06")


def test_declared_units_are_used_as_declared() -> None:
    T = _poses()
    pf = read_matrix_poses("poses.txt", write_matrix_poses(T, "m"), units="m")
    assert "declared" in pf.units_note
    np.testing.assert_allclose(pf.poses.base_from_flange, T, atol=1e-5)


def test_easy_handeye_and_moveit_samples_round_trip() -> None:
    T = _poses()
    samples = []
    for M in T:
        x, y, z, w = rotation_values("quat_xyzw", M[:3, :3])
        samples.append({"robot": {"translation": dict(zip("xyz", (M[:3, 3] / 1000).tolist(), strict=True)),
                                  "rotation": {"x": x, "y": y, "z": z, "w": w}},
                        "tracking": {"translation": {"x": 0, "y": 0, "z": 1}, "rotation": {"x": 0, "y": 0, "z": 0,
                                                                                         "w": 1}}})
    pf = read_pose_file("samples.yaml", "easy_handeye", yaml.safe_dump({"samples": samples}))
    assert pf.units == "m"
    np.testing.assert_allclose(pf.poses.base_from_flange, T, atol=1e-6)
    M_m = T.copy()
    M_m[:, :3, 3] /= 1000
    row = [{"effector_wrt_world": M.ravel().tolist(), "object_wrt_sensor": np.eye(4).ravel().tolist()} for M in M_m]
    col = [{"effector_wrt_world": M.T.ravel().tolist(), "object_wrt_sensor": np.eye(4).ravel().tolist()} for M in M_m]
    for doc in (row, col):  # row-major or Eigen's column-major storage
        pf = read_pose_file("moveit.yaml", "moveit", yaml.safe_dump(doc))
        np.testing.assert_allclose(pf.poses.base_from_flange, T, atol=1e-6)


def test_the_kuka_file_as_recorded() -> None:
    pf = read_matrix_poses(shared_path("datasets", "rwhe-kuka-2", "RobotPosesVec.txt"))
    assert len(pf.poses.stops) == 28 and pf.units == "m"
    assert np.all(np.abs(pf.poses.base_from_flange[:, :3, 3]) < 2000)


ROW = "1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1"


@pytest.mark.parametrize(("text", "message"), [
    (ROW + "\n1 0 0 10 0 1 0 20 0 0 1 30 0 0 0\n", "line 2: 15 numbers; expected 16"),
    (ROW + "\n1 0 0 10 0 1 0 20 0 0 1 nan 0 0 0 1\n", "line 2: field m23"),
    (ROW + "\n1 0 0 10 0 1 0 20 0 0 1 x 0 0 0 1\n", "line 2: field m23 is 'x'"),
    ("1 0.1 0 10 0 1 0 20 0 0 1 30 0 0 0 1\n", r"line 1: the rotation \(fields m00…m22\) is not orthonormal"),
    ("-1 0 0 10 0 1 0 20 0 0 1 30 0 0 0 1\n", "reflection"),
    ("1 0 0 10 0 1 0 20 0 0 1 30 0 0 1 1\n", "bottom row"),
    ("1 0 0 10 0 1 0 20 0 0 1 1e15 0 0 0 1\n", "beyond"),
    ("\n", "no poses"),
])
def test_bad_matrix_files_are_refused_naming_line_and_field(text: str, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        read_matrix_poses("poses.txt", text, units="mm")


def test_row_count_must_match_the_images() -> None:
    with pytest.raises(InvalidInputError, match="3 poses for 4 images"):
        read_matrix_poses("poses.txt", (ROW + "\n") * 3, stops=["a", "b", "c", "d"])
    with pytest.raises(InvalidInputError, match="repeated"):
        read_matrix_poses("poses.txt", (ROW + "\n") * 3, stops=["a", "b", "a"])


@pytest.mark.parametrize(("doc", "message"), [
    ([{"robot": {"translation": {"x": 0, "y": 0}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1}}}],
     "sample 1: field robot.translation.z"),
    ([{"robot": {"translation": {"x": 0, "y": 0, "z": 0}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 2}}}],
     "sample 1: field robot.rotation has norm"),
    ([{"tracking": {}}], "sample 1: no `robot` transform"),
    ({"other": 1}, "expected a list of samples"),
])
def test_bad_easy_handeye_samples(doc, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        read_pose_file("s.yaml", "easy_handeye", yaml.safe_dump(doc))


def test_bad_moveit_samples() -> None:
    with pytest.raises(InvalidInputError, match="sample 1: field effector_wrt_world must be 16 numbers"):
        read_pose_file("m.yaml", "moveit", yaml.safe_dump([{"effector_wrt_world": [1, 2, 3]}]))
    with pytest.raises(InvalidInputError, match="not one of"):
        read_pose_file("m.yaml", "kinect", "[]")


def test_robot_csv_refuses_a_huge_position_naming_line_and_column() -> None:
    from vantage.core.robot_pose import read_robot_poses
    text = "stop,x_mm,y_mm,z_mm,rx_rad,ry_rad,rz_rad\n01,100,200,300,0,0,0\n02,100,200,1e15,0,0.1,0\n"
    with pytest.raises(InvalidInputError, match=r"robot.csv line 3 \(stop '02'\): z_mm is 1e\+15 mm, beyond"):
        read_robot_poses("robot.csv", "axis_angle_rad", text)
