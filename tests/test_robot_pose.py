"""robot.csv: each controller's rotation convention against hand-computed poses, round trips, and every
bad input named by its line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vantage.core.robot_pose import (
    ROTATIONS,
    check_stops,
    read_robot_poses,
    rotation_matrix,
    rotation_values,
    write_robot_csv,
)
from vantage.errors import InvalidInputError

S = math.sqrt(0.5)
# Hand-computed: Rz(90°) and the tool pointing down (180° about x), and their product.
RZ90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
RX180 = np.diag([1.0, -1.0, -1.0])
RZ90_RX180 = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Rz(0)·Ry(90°)·Rx(90°): differs from the intrinsic X-Y-Z product Rx(90°)·Ry(90°), which a mix-up would give.
RY90_RX90 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


@pytest.mark.parametrize("rotation, values, expected", [
    ("axis_angle_rad", [0.0, 0.0, math.pi / 2], RZ90),                  # UR: rotation vector, rad
    ("axis_angle_rad", [math.pi, 0.0, 0.0], RX180),
    ("axis_angle_deg", [0.0, 0.0, 90.0], RZ90),
    ("quat_wxyz", [S, 0.0, 0.0, S], RZ90),                              # ABB: q1..q4 = w, x, y, z
    ("quat_wxyz", [0.0, 1.0, 0.0, 0.0], RX180),
    ("quat_xyzw", [0.0, 0.0, S, S], RZ90),
    ("euler_zyx_deg", [90.0, 0.0, 180.0], RZ90_RX180),                  # KUKA: A (Z), B (Y'), C (X'')
    ("euler_zyx_deg", [0.0, 90.0, 90.0], RY90_RX90),
    ("euler_xyz_deg", [180.0, 0.0, 90.0], RZ90_RX180),                  # Fanuc: W (X), P (Y), R (Z), fixed
    ("euler_xyz_deg", [90.0, 90.0, 0.0], RY90_RX90),
])
def test_conventions_against_hand_computed_poses(rotation: str, values: list[float], expected: np.ndarray) -> None:
    np.testing.assert_allclose(rotation_matrix(rotation, values), expected, atol=1e-12)


def test_kuka_point_against_hand_computation() -> None:
    """A KUKA pose A = 30°, B = 20°, C = 10°: a flange-frame point p lands at Rz(A)·Ry(B)·Rx(C)·p + t."""
    a, b, c = np.radians([30.0, 20.0, 10.0])
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rx = np.array([[1, 0, 0], [0, math.cos(c), -math.sin(c)], [0, math.sin(c), math.cos(c)]])
    text = "stop,x_mm,y_mm,z_mm,a_deg,b_deg,c_deg\n01,800,-200,650,30,20,10\n02,810,-190,640,-60,5,170\n"
    poses = read_robot_poses("robot.csv", "euler_zyx_deg", text)
    p = np.array([0.0, 0.0, 100.0, 1.0])
    np.testing.assert_allclose(poses.base_from_flange[0] @ p, np.append(rz @ ry @ rx @ p[:3] + [800, -200, 650], 1))


@pytest.mark.parametrize("rotation", ROTATIONS)
def test_round_trip_through_the_file(rotation: str) -> None:
    rng = np.random.default_rng(5)
    import cv2

    T = np.tile(np.eye(4), (6, 1, 1))
    for i in range(6):
        T[i, :3, :3] = cv2.Rodrigues(rng.uniform(-2.5, 2.5, 3))[0]
        T[i, :3, 3] = rng.uniform(-900, 900, 3)
    stops = [f"{i + 1:02d}" for i in range(6)]
    poses = read_robot_poses("robot.csv", rotation, write_robot_csv(stops, T, rotation))
    assert poses.stops == tuple(stops) and poses.lines == tuple(range(2, 8))
    np.testing.assert_allclose(poses.base_from_flange, T, atol=1e-6)
    for R in T[:, :3, :3]:
        np.testing.assert_allclose(rotation_matrix(rotation, rotation_values(rotation, R)), R, atol=1e-9)


GOOD_UR = "stop,x_mm,y_mm,z_mm,rx_rad,ry_rad,rz_rad\n01,400,-300,500,3.1,0.1,0.2\n02,450,-250,520,2.9,-0.4,0.3\n"


@pytest.mark.parametrize("rotation, text, message", [
    ("axis_angle_rad", "stop,x_mm,y_mm,z_mm,rx,ry,rz\n01,1,2,3,0,0,0\n", "line 1: robot.rotation 'axis_angle_rad' needs the columns"),  # noqa: E501
    ("axis_angle_rad", "stop,x_mm,y_mm,z_mm,qw,qx,qy,qz\n01,400,1,2,1,0,0,0\n", "columns of 'quat_wxyz'"),
    ("axis_angle_rad", GOOD_UR + "02,460,-240,530,2.9,-0.4,0.3\n", "line 4: stop '02' repeats line 3"),
    ("axis_angle_rad", GOOD_UR + ",460,-240,530,2.9,-0.4,0.3\n", "line 4: empty stop id"),
    ("axis_angle_rad", GOOD_UR + "03,460,nan,530,2.9,-0.4,0.3\n", "line 4 (stop '03'): y_mm is 'nan'; expected a finite"),  # noqa: E501
    ("axis_angle_rad", GOOD_UR + "03,460,-240,530,inf,-0.4,0.3\n", "line 4 (stop '03'): rx_rad is 'inf'"),
    ("axis_angle_rad", GOOD_UR + "03,460,-240,530,abc,-0.4,0.3\n", "line 4 (stop '03'): rx_rad 'abc' is not a number"),
    ("axis_angle_rad", GOOD_UR + "03,460,-240,530,178,-5,12\n", "line 4 (stop '03'): the rotation vector is 178.5 long"),  # noqa: E501
    ("axis_angle_deg", GOOD_UR.replace("_rad", "_deg"), "every angle is within ±π"),
    ("euler_zyx_deg", "stop,x_mm,y_mm,z_mm,a_deg,b_deg,c_deg\n01,400,1,2,1.2,0.3,3.1\n02,410,1,2,1.0,0.1,-3.0\n",
     "look like radians"),
    ("euler_zyx_deg", "stop,x_mm,y_mm,z_mm,a_deg,b_deg,c_deg\n01,400,1,2,90,0,720\n", "line 2 (stop '01'): angle 720 is beyond ±360°"),  # noqa: E501
    ("quat_wxyz", "stop,x_mm,y_mm,z_mm,qw,qx,qy,qz\n01,400,1,2,1,0,0,0\n02,400,1,2,0.7,0.7,0.1,0\n",
     "line 3 (stop '02'): quaternion norm is 0.994"),
    ("axis_angle_rad", "stop,x_mm,y_mm,z_mm,rx_rad,ry_rad,rz_rad\n01,0.4,-0.3,0.5,3.1,0.1,0.2\n02,0.45,-0.25,0.52,2.9,-0.4,0.3\n",  # noqa: E501
     "look like metres"),
    ("axis_angle_rad", "stop,x_mm,y_mm,z_mm,rx_rad,ry_rad,rz_rad\n", "no data rows"),
    ("axis_angle_rad", GOOD_UR + "03,460,-240\n", "line 4: 3 cells, the header has 7"),
    ("rodrigues", GOOD_UR, "not one of"),
])
def test_bad_input_names_the_line(rotation: str, text: str, message: str) -> None:
    with pytest.raises(InvalidInputError, match=_literal(message)):
        read_robot_poses("robot.csv", rotation, text)


def test_a_quaternion_within_the_tolerance_is_normalised() -> None:
    text = "stop,x_mm,y_mm,z_mm,qw,qx,qy,qz\n01,400,1,2,0.7072,0,0,0.7072\n"
    poses = read_robot_poses("robot.csv", "quat_wxyz", text)
    np.testing.assert_allclose(poses.base_from_flange[0, :3, :3], RZ90, atol=1e-12)


def test_stops_that_match_no_image_name_the_line() -> None:
    poses = read_robot_poses("robot.csv", "axis_angle_rad", GOOD_UR)
    check_stops(poses, ["01", "02", "03"])
    with pytest.raises(InvalidInputError, match=_literal("robot.csv line 3: stop '02' matches no image")):
        check_stops(poses, ["01", "2"])
    with pytest.raises(InvalidInputError, match="'07' and '7' differ"):
        check_stops(poses, ["01", "2"])


def _literal(text: str) -> str:
    import re

    return re.escape(text)


def test_a_rotation_vector_is_kept_as_written() -> None:
    """robot.csv in axis_angle_rad (as an export writes it): the vectors are kept as read, to be stored so; a
    vector → matrix → vector round trip does not return the same bits for many of them."""
    from vantage.core.rotation import matrix_from_rvec, rvec_from_matrix
    from vantage.services.handeye import stored_rvecs

    rng = np.random.default_rng(7)
    axes = rng.normal(size=(200, 3))
    rv = axes / np.linalg.norm(axes, axis=1, keepdims=True) * rng.uniform(0.01, math.pi - 0.01, (200, 1))
    rows = ["stop,x_mm,y_mm,z_mm,rx_rad,ry_rad,rz_rad"] + [
        ",".join([f"s{i:03d}", repr(500.0 + i), "-200.25", "812.5", *map(repr, r.tolist())]) for i, r in enumerate(rv)]
    poses = read_robot_poses("robot.csv", "axis_angle_rad", "\n".join(rows) + "\n")
    assert poses.rvecs is not None and poses.rvecs.tolist() == rv.tolist()
    assert stored_rvecs(poses) == rv.tolist()
    for T, r in zip(poses.base_from_flange, rv, strict=True):
        assert T[:3, :3].tolist() == matrix_from_rvec(r).tolist()
    assert sum(rvec_from_matrix(matrix_from_rvec(r)).tolist() != r.tolist() for r in rv) > 20
    # another convention has no vectors of its own: its rotation vector comes from the matrix
    quat = read_robot_poses("q.csv", "quat_wxyz", "stop,x_mm,y_mm,z_mm,qw,qx,qy,qz\na,500,0,800,1,0,0,0\n")
    assert quat.rvecs is None and stored_rvecs(quat) == [[0.0, 0.0, 0.0]]
