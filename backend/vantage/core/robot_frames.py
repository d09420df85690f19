"""A hand-eye result where robots read it: rotations as rpy, quaternion and 4×4, and the exports robot
software loads — a URDF fixed joint, ROS 2 static_transform_publisher (command and launch file), an
easy_handeye-style TF YAML, 4×4 JSON/CSV, and the controllers' own notations (UR, KUKA, ABB).

Every function takes `parent_from_child` (4, 4) with its translation in mm (Vantage's unit) and writes the
units of the target: ROS and UR in metres and radians, KUKA and ABB in millimetres (degrees for KUKA).
Conventions: rpy (URDF, ROS) is roll about the parent's x, then pitch about its y, then yaw about its z,
R = Rz(yaw)·Ry(pitch)·Rx(roll); KUKA A, B, C is the same product, R = Rz(A)·Ry(B)·Rx(C), in degrees;
a quaternion is unit, w ≥ 0 (ROS orders it x, y, z, w; ABB q1..q4 = w, x, y, z); UR's rotation is the
rotation vector (axis × angle, rad). `parse_export` reads every format back (the round trip of the tests).
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.robot_pose import rotation_matrix, rotation_values
from vantage.core.rotation import matrix_from_zyx, zyx_from_matrix
from vantage.errors import InvalidInputError

EXPORTS: tuple[str, ...] = ("urdf", "ros2_command", "ros2_launch", "tf_yaml", "json", "csv", "ur", "kuka", "abb")


def rpy_rad(R: NDArray[np.float64]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of a 3×3 rotation, R = Rz(yaw)·Ry(pitch)·Rx(roll) (URDF/ROS)."""
    yaw, pitch, roll = zyx_from_matrix(np.asarray(R, dtype=np.float64))
    return float(roll), float(pitch), float(yaw)


def quaternion_xyzw(R: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w ≥ 0, of a 3×3 rotation."""
    x, y, z, w = rotation_values("quat_xyzw", R)
    return x, y, z, w


def describe(T_mm: NDArray[np.float64]) -> dict[str, Any]:
    """The page's view of one transform: position mm, rpy deg, quaternion xyzw, the 4×4 (mm)."""
    T = np.asarray(T_mm, dtype=np.float64)
    roll, pitch, yaw = rpy_rad(T[:3, :3])
    return {"position_mm": T[:3, 3].tolist(), "rpy_deg": [math.degrees(v) for v in (roll, pitch, yaw)],
            "quaternion_xyzw": list(quaternion_xyzw(T[:3, :3])), "matrix_mm": T.tolist()}


def _f(v: float, digits: int = 6) -> str:
    return f"{v:.{digits}f}"


def export(T_mm: NDArray[np.float64], fmt: str, parent: str, child: str) -> str:
    """`parent_from_child` (4, 4, translation mm) as the text of `fmt` (one of `EXPORTS`)."""
    T = np.asarray(T_mm, dtype=np.float64)
    t_m = T[:3, 3] / 1000.0
    roll, pitch, yaw = rpy_rad(T[:3, :3])
    qx, qy, qz, qw = quaternion_xyzw(T[:3, :3])
    if fmt == "urdf":
        return (f'<joint name="{parent}_to_{child}" type="fixed">\n  <parent link="{parent}"/>\n'
                f'  <child link="{child}"/>\n  <origin xyz="{_f(t_m[0])} {_f(t_m[1])} {_f(t_m[2])}" '
                f'rpy="{_f(roll, 8)} {_f(pitch, 8)} {_f(yaw, 8)}"/>\n</joint>\n')
    if fmt == "ros2_command":
        return (f"ros2 run tf2_ros static_transform_publisher --x {_f(t_m[0])} --y {_f(t_m[1])} --z {_f(t_m[2])} "
                f"--qx {_f(qx, 9)} --qy {_f(qy, 9)} --qz {_f(qz, 9)} --qw {_f(qw, 9)} "
                f"--frame-id {parent} --child-frame-id {child}\n")
    if fmt == "ros2_launch":
        args = ["--x", _f(t_m[0]), "--y", _f(t_m[1]), "--z", _f(t_m[2]), "--qx", _f(qx, 9), "--qy", _f(qy, 9),
                "--qz", _f(qz, 9), "--qw", _f(qw, 9), "--frame-id", parent, "--child-frame-id", child]
        return ("from launch import LaunchDescription\nfrom launch_ros.actions import Node\n\n\n"
                "def generate_launch_description():\n    return LaunchDescription([\n"
                "        Node(package=\"tf2_ros\", executable=\"static_transform_publisher\",\n"
                f"             name=\"{child}_static_tf\",\n             arguments={json.dumps(args)}),\n    ])\n")
    if fmt == "tf_yaml":
        return (f"parent_frame: {parent}\nchild_frame: {child}\ntransformation:\n"
                f"  x: {_f(t_m[0])}\n  y: {_f(t_m[1])}\n  z: {_f(t_m[2])}\n"
                f"  qx: {_f(qx, 9)}\n  qy: {_f(qy, 9)}\n  qz: {_f(qz, 9)}\n  qw: {_f(qw, 9)}\n")
    if fmt == "json":
        return json.dumps({"parent_frame": parent, "child_frame": child, "units": "mm",
                           "parent_from_child": T.tolist()}, indent=2) + "\n"
    if fmt == "csv":
        return f"# {parent}_from_{child}, 4x4 row-major, translation in mm\n" + "".join(
            ",".join(f"{v:.15g}" for v in row) + "\n" for row in T)
    if fmt == "ur":
        rx, ry, rz = rotation_values("axis_angle_rad", T[:3, :3])
        return (f"# UR pose of {child} in {parent}: x, y, z (m), rx, ry, rz (rotation vector, rad)\n"
                f"p[{_f(t_m[0])}, {_f(t_m[1])}, {_f(t_m[2])}, {_f(rx, 8)}, {_f(ry, 8)}, {_f(rz, 8)}]\n")
    if fmt == "kuka":
        a, b, c = rotation_values("euler_zyx_deg", T[:3, :3])
        x, y, z = T[:3, 3]
        return (f"; KUKA frame of {child} in {parent}: X, Y, Z (mm), A, B, C (deg)\n"
                f"{{X {x:.4f}, Y {y:.4f}, Z {z:.4f}, A {a:.6f}, B {b:.6f}, C {c:.6f}}}\n")
    if fmt == "abb":
        q1, q2, q3, q4 = rotation_values("quat_wxyz", T[:3, :3])
        x, y, z = T[:3, 3]
        return (f"! ABB pose of {child} in {parent}: [x, y, z] mm, [q1, q2, q3, q4] (w, x, y, z)\n"
                f"[[{x:.4f},{y:.4f},{z:.4f}],[{q1:.9f},{q2:.9f},{q3:.9f},{q4:.9f}]]\n")
    raise InvalidInputError(f"export format {fmt!r} is not one of {', '.join(EXPORTS)}")


def exports(T_mm: NDArray[np.float64], parent: str, child: str) -> dict[str, str]:
    """Every format of `EXPORTS` for one transform."""
    return {fmt: export(T_mm, fmt, parent, child) for fmt in EXPORTS}


def _numbers(text: str) -> list[float]:
    return [float(v) for v in re.findall(r"[-+]?\d+\.?\d*(?:[eE][-+]?\d+)?", text)]


def _rigid(R: NDArray[np.float64], t_mm: NDArray[np.float64]) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t_mm
    return T


def parse_export(text: str, fmt: str) -> NDArray[np.float64]:
    """The 4×4 (translation mm) an export of `fmt` holds: the inverse of `export`, for the round trip."""
    body = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith(("#", ";", "!")))
    if fmt == "urdf":
        xyz = _numbers(re.search(r'xyz="([^"]+)"', body).group(1))  # type: ignore[union-attr]
        r, p, y = _numbers(re.search(r'rpy="([^"]+)"', body).group(1))  # type: ignore[union-attr]
        return _rigid(matrix_from_zyx(y, p, r), np.array(xyz) * 1000.0)
    if fmt in ("ros2_command", "ros2_launch"):
        vals = {k: float(v) for k, v in re.findall(r'--(x|y|z|qx|qy|qz|qw)"?[ ,]+"?([-+\d.eE]+)', body)}
        R = rotation_matrix("quat_xyzw", [vals["qx"], vals["qy"], vals["qz"], vals["qw"]])
        return _rigid(R, np.array([vals["x"], vals["y"], vals["z"]]) * 1000.0)
    if fmt == "tf_yaml":
        vals = {k: float(v) for k, v in re.findall(r"^\s*(x|y|z|qx|qy|qz|qw):\s*(\S+)", body, re.M)}
        R = rotation_matrix("quat_xyzw", [vals["qx"], vals["qy"], vals["qz"], vals["qw"]])
        return _rigid(R, np.array([vals["x"], vals["y"], vals["z"]]) * 1000.0)
    if fmt == "json":
        return np.asarray(json.loads(body)["parent_from_child"], dtype=np.float64)
    if fmt == "csv":
        return np.array([[float(v) for v in line.split(",")] for line in body.splitlines() if line.strip()])
    v = _numbers(body)
    if fmt == "ur":
        return _rigid(rotation_matrix("axis_angle_rad", v[3:6]), np.array(v[:3]) * 1000.0)
    if fmt == "kuka":
        return _rigid(rotation_matrix("euler_zyx_deg", v[3:6]), np.array(v[:3]))
    if fmt == "abb":
        return _rigid(rotation_matrix("quat_wxyz", v[3:7]), np.array(v[:3]))
    raise InvalidInputError(f"export format {fmt!r} is not one of {', '.join(EXPORTS)}")


#: ROS names of Vantage's frames: the robot base, the flange (tool0), the camera (OpenCV's = ROS's optical frame).
ROS_FRAMES = {"base": "base_link", "flange": "tool0", "cam": "camera_optical_frame", "board": "calibration_board"}


def mount_frames(mount: str) -> tuple[str, str]:
    """(parent, child) ROS frame names of the camera's transform: base_link → camera_optical_frame for
    eye_to_hand (base_from_cam), tool0 → camera_optical_frame for eye_in_hand (flange_from_cam)."""
    return (ROS_FRAMES["flange"] if mount == "eye_in_hand" else ROS_FRAMES["base"]), ROS_FRAMES["cam"]
