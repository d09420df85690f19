"""Robot flange poses (`robot.csv`): the rotation conventions robot controllers write, and the parser.

A row per robot stop gives **base_from_flange** — the flange (tool0) frame in the robot base frame:
``X_base = R · X_flange + t``, t = (x_mm, y_mm, z_mm) in mm. The rotation R is written in the
convention declared in session.json (``"robot": {"rotation": ...}``); the columns after ``z_mm``:

================  ==========================  ==================================================================
rotation          columns                     R
================  ==========================  ==================================================================
axis_angle_rad    rx_rad, ry_rad, rz_rad      rotation vector (axis × angle, rad), R = Rodrigues(r) — UR
axis_angle_deg    rx_deg, ry_deg, rz_deg      the same vector in degrees
quat_wxyz         qw, qx, qy, qz              unit quaternion, scalar first — ABB (q1..q4)
quat_xyzw         qx, qy, qz, qw              unit quaternion, scalar last (ROS, scipy)
euler_zyx_deg     a_deg, b_deg, c_deg         intrinsic Z-Y'-X'': R = Rz(A)·Ry(B)·Rx(C) — KUKA A, B, C
euler_xyz_deg     w_deg, p_deg, r_deg         fixed axes X, then Y, then Z: R = Rz(R)·Ry(P)·Rx(W) — Fanuc W, P, R
================  ==========================  ==================================================================

KUKA's and Fanuc's matrices are the same product Rz·Ry·Rx; they differ in the order of the columns
(KUKA names the Z angle first, Fanuc the X angle). Stop ids are compared as text (``07`` ≠ ``7``).

Every error is an `InvalidInputError` naming the file and the line (the header is line 1): a missing
column, an empty or repeated stop, a non-finite number, a quaternion whose norm is off 1 by more than
`QUATERNION_TOLERANCE`, angles that look like degrees where radians were declared (a rotation vector
longer than 2π) or like radians where degrees were declared (every angle within ±π), positions that
look like metres, stops that match no image (`check_stops`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.rotation import matrix_from_zyx, rvec_from_matrix, zyx_from_matrix
from vantage.core.tables import METRE_ABS_LIMIT_MM, _number, _read_rows, check_stop, looks_like_metres
from vantage.errors import InvalidInputError

Rotation = Literal["axis_angle_rad", "axis_angle_deg", "quat_wxyz", "quat_xyzw", "euler_zyx_deg", "euler_xyz_deg"]
ROTATIONS: tuple[str, ...] = get_args(Rotation)
POSITION_COLUMNS = ("stop", "x_mm", "y_mm", "z_mm")
ROTATION_COLUMNS: dict[str, tuple[str, ...]] = {
    "axis_angle_rad": ("rx_rad", "ry_rad", "rz_rad"),
    "axis_angle_deg": ("rx_deg", "ry_deg", "rz_deg"),
    "quat_wxyz": ("qw", "qx", "qy", "qz"),
    "quat_xyzw": ("qx", "qy", "qz", "qw"),
    "euler_zyx_deg": ("a_deg", "b_deg", "c_deg"),
    "euler_xyz_deg": ("w_deg", "p_deg", "r_deg"),
}
#: Which controllers write which convention (README "Robot poses").
CONTROLLERS: dict[str, str] = {
    "axis_angle_rad": "Universal Robots (rotation vector Rx, Ry, Rz in rad; positions in m on the pendant)",
    "axis_angle_deg": "rotation vector in degrees",
    "quat_wxyz": "ABB (q1, q2, q3, q4 = w, x, y, z)",
    "quat_xyzw": "ROS geometry_msgs, scipy",
    "euler_zyx_deg": "KUKA (A, B, C: about Z, then the new Y, then the new X, deg)",
    "euler_xyz_deg": "Fanuc (W, P, R: about the fixed X, then fixed Y, then fixed Z, deg)",
}
#: No robot cell is 1000 km across: a flange position beyond this (mm) is refused.
MAX_POSITION_MM = 1e6
#: A quaternion may deviate from unit norm by this much (rounding of 4–6 printed decimals).
QUATERNION_TOLERANCE = 1e-3


def _check_rotation_name(rotation: str) -> None:
    if rotation not in ROTATION_COLUMNS:
        raise InvalidInputError(f"robot rotation {rotation!r} is not one of {', '.join(ROTATIONS)}")


def _quat_matrix(w: float, x: float, y: float, z: float) -> NDArray[np.float64]:
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_matrix(rotation: str, values: ArrayLike) -> NDArray[np.float64]:
    """3×3 rotation of one row's rotation cells `values` (3 or 4 numbers, in the column order of
    `ROTATION_COLUMNS[rotation]`, units as the convention says). Quaternions are normalised."""
    _check_rotation_name(rotation)
    v = [float(x) for x in np.asarray(values, dtype=np.float64).ravel()]
    if len(v) != len(ROTATION_COLUMNS[rotation]):
        raise InvalidInputError(f"rotation {rotation} takes {len(ROTATION_COLUMNS[rotation])} numbers, got {len(v)}")
    if rotation == "axis_angle_rad":
        return cv2.Rodrigues(np.array(v))[0].astype(np.float64, copy=False)
    if rotation == "axis_angle_deg":
        return cv2.Rodrigues(np.radians(v))[0].astype(np.float64, copy=False)
    if rotation == "quat_wxyz":
        return _quat_matrix(*v)
    if rotation == "quat_xyzw":
        return _quat_matrix(v[3], v[0], v[1], v[2])
    if rotation == "euler_zyx_deg":  # KUKA: A about Z, B about Y', C about X''
        a, b, c = np.radians(v)
        return matrix_from_zyx(a, b, c)
    w, p, r = np.radians(v)  # Fanuc: W about fixed X, P about fixed Y, R about fixed Z
    return matrix_from_zyx(r, p, w)


def rotation_values(rotation: str, R: ArrayLike) -> list[float]:
    """The cells of `rotation` that encode the 3×3 rotation `R` (inverse of `rotation_matrix`).

    Quaternions come out with w ≥ 0; Euler angles with the middle angle in [−90°, 90°].
    """
    _check_rotation_name(rotation)
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    if rotation in ("axis_angle_rad", "axis_angle_deg"):
        r = rvec_from_matrix(m)  # OpenCV's bits, except a turn under 1e-5 rad, which OpenCV returns as none
        cells: list[float] = (np.degrees(r) if rotation == "axis_angle_deg" else r).tolist()
        return cells
    if rotation in ("quat_wxyz", "quat_xyzw"):
        w, x, y, z = _quat_from_matrix(m)
        return [w, x, y, z] if rotation == "quat_wxyz" else [x, y, z, w]
    alpha, beta, gamma = np.degrees(zyx_from_matrix(m))
    return [alpha, beta, gamma] if rotation == "euler_zyx_deg" else [gamma, beta, alpha]


def _quat_from_matrix(m: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """(w, x, y, z), w ≥ 0, of a rotation matrix (Shepperd's method: the largest diagonal term first)."""
    t = np.trace(m)
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    sign = -1.0 if q[0] < 0 else 1.0
    return float(sign * q[0]), float(sign * q[1]), float(sign * q[2]), float(sign * q[3])


class FlangePoses(dict[str, NDArray[np.float64]]):
    """stop → base_from_flange (4, 4), mm, and the robot's `mount` (eye_to_hand: the camera stands still,
    eye_in_hand: it rides on the flange), which says how the hand-eye calibration reads these poses."""

    def __init__(self, poses: dict[str, NDArray[np.float64]] | None = None, mount: str | None = None,
                 units_note: str | None = None, units_declared: bool = True,
                 repeatability: tuple[float, float] | None = None) -> None:
        super().__init__(poses or {})
        #: None: not declared (solved eye_to_hand unless the data say otherwise)
        self.mount = mount
        #: the pose file's sentence on its units (None: robot.csv, whose columns declare mm)
        self.units_note = units_note
        #: False: the units were detected from the values, and the motions may still rescale them
        self.units_declared = units_declared
        #: the declared repeatability (σ per axis: position mm, orientation deg; session.json's
        #: robot.repeatability), None: not declared
        self.repeatability = repeatability


def mount_of(poses: object) -> tuple[str, bool]:
    """(mount, declared) of a stop → pose mapping: a `FlangePoses`' own, else (eye_to_hand, False)."""
    mount = getattr(poses, "mount", None)
    return (str(mount), True) if mount is not None else ("eye_to_hand", False)


@dataclass(frozen=True)
class RobotPoses:
    """Flange poses per stop: `stops` (n,), `base_from_flange` (n, 4, 4) with translation in mm,
    `lines` (n,) the file line of each stop, `rotation` the convention the file was written in, `mount`
    how the camera is mounted (session.json's robot.mount); `rotation` is the pose file's format for a pose
    file (`vantage.core.robot_pose_files`), whose `units_note` says how its units were read."""

    source: str
    rotation: str
    stops: tuple[str, ...]
    base_from_flange: NDArray[np.float64]
    lines: tuple[int, ...]
    mount: str | None = None
    units_note: str | None = None
    units_declared: bool = True
    #: σ per axis (position mm, orientation deg) session.json declares (robot.repeatability); None: not declared
    repeatability: tuple[float, float] | None = None
    #: (n, 3) rad: the rotation vectors as the file wrote them (robot.csv in `axis_angle_rad`, as an export writes
    #: it), stored as read — a matrix → rotation vector → matrix round trip does not reach a fixed point; None
    #: for every other convention (their rotation vector is computed from the matrix)
    rvecs: NDArray[np.float64] | None = None

    def by_stop(self) -> FlangePoses:
        """stop → base_from_flange (4, 4), mm, carrying the mount, the units note and the repeatability."""
        return FlangePoses({s: self.base_from_flange[i] for i, s in enumerate(self.stops)}, self.mount,
                           self.units_note, self.units_declared, self.repeatability)


def header_for(rotation: str) -> tuple[str, ...]:
    """The robot.csv columns for `rotation`: stop, x_mm, y_mm, z_mm, then the rotation's columns."""
    _check_rotation_name(rotation)
    return POSITION_COLUMNS + ROTATION_COLUMNS[rotation]


def read_robot_poses(source: str | Path, rotation: str, text: str | None = None,
                     mount: str | None = None) -> RobotPoses:
    """Parse a robot.csv (module docstring) written in `rotation`; `source` is a path, or the display
    name when `text` holds the CSV; `mount` (eye_to_hand | eye_in_hand) travels with the poses. Raises
    `InvalidInputError` naming the line for any bad input."""
    _check_rotation_name(rotation)
    if mount not in ("eye_to_hand", "eye_in_hand", None):
        raise InvalidInputError(f"robot.mount {mount!r} is not one of eye_to_hand, eye_in_hand")
    name, header, rows = _read_rows(source, text)
    expected = header_for(rotation)
    if tuple(header) != expected:
        missing = [c for c in expected if c not in header]
        extra = [c for c in header if c not in expected]
        detail = (f"missing {', '.join(missing)}" if missing else "") + ("; " if missing and extra else "") + (
            f"unexpected {', '.join(extra)}" if extra else "")
        hint = ""
        for other, cols in ROTATION_COLUMNS.items():
            if other != rotation and tuple(header) == POSITION_COLUMNS + cols:
                hint = f" (these are the columns of {other!r}: is session.json's robot.rotation right?)"
        raise InvalidInputError(
            f"{name} line 1: robot.rotation {rotation!r} needs the columns {','.join(expected)} in this order, "
            f"got {','.join(header)}" + (f" ({detail})" if detail else "") + hint)
    stops: list[str] = []
    lines: list[int] = []
    poses: list[NDArray[np.float64]] = []
    raw_rot: list[list[float]] = []
    seen: dict[str, int] = {}
    for line, row in rows:
        stop = row["stop"]
        check_stop(name, line, stop, seen, "one flange pose per stop")
        key = f"stop {stop!r}"
        t = [_number(name, line, key, row, c, "mm") for c in POSITION_COLUMNS[1:]]
        for column, v in zip(POSITION_COLUMNS[1:], t, strict=True):
            if abs(v) > MAX_POSITION_MM:
                raise InvalidInputError(f"{name} line {line} ({key}): {column} is {v:.4g} mm, beyond "
                                        f"±{MAX_POSITION_MM:g} mm (no robot cell is that large)")
        unit = "rad" if rotation.endswith("_rad") else ("deg" if rotation.endswith("_deg") else "")
        vals = [_number(name, line, key, row, c, unit or "a quaternion component") for c in ROTATION_COLUMNS[rotation]]
        where = f"{name} line {line} ({key})"
        if rotation.startswith("quat"):
            norm = math.sqrt(sum(v * v for v in vals))
            if abs(norm - 1.0) > QUATERNION_TOLERANCE:
                raise InvalidInputError(f"{where}: quaternion norm is {norm:.6g}; expected a unit quaternion "
                                        f"(|norm − 1| ≤ {QUATERNION_TOLERANCE:g})")
        elif rotation == "axis_angle_rad":
            norm = math.sqrt(sum(v * v for v in vals))
            if norm > 2 * math.pi + 1e-9:
                raise InvalidInputError(f"{where}: the rotation vector is {norm:.4g} long, more than 2π; these look "
                                        "like degrees, but robot.rotation is 'axis_angle_rad' (use "
                                        "'axis_angle_deg')")
        elif rotation.startswith("euler"):
            big = max(abs(v) for v in vals)
            if big > 360.0:
                raise InvalidInputError(f"{where}: angle {big:.6g} is beyond ±360°; expected degrees")
        stops.append(stop)
        lines.append(line)
        raw_rot.append(vals)
        T = np.eye(4)
        T[:3, :3] = rotation_matrix(rotation, vals)
        T[:3, 3] = t
        poses.append(T)
    if not stops:
        raise InvalidInputError(f"{name}: no data rows; expected one flange pose per stop")
    if rotation.endswith("_deg"):
        values = np.abs(np.array(raw_rot))
        largest = np.linalg.norm(values, axis=1).max() if rotation == "axis_angle_deg" else values.max()
        if 0.0 < largest <= math.pi:
            raise InvalidInputError(
                f"{name}: every angle is within ±π (largest {largest:.4g}); these look like radians, but "
                f"robot.rotation is {rotation!r} (degrees)")
    positions = np.array([T[:3, 3] for T in poses])
    if looks_like_metres(positions):
        span = float((positions.max(axis=0) - positions.min(axis=0)).max())
        raise InvalidInputError(
            f"{name}: every coordinate is below {METRE_ABS_LIMIT_MM:g} in magnitude and the stops span only "
            f"{span:.3g}; these look like metres, expected millimetres (multiply by 1000)")
    return RobotPoses(name, rotation, tuple(stops), np.array(poses), tuple(lines), mount,
                      rvecs=np.array(raw_rot, dtype=np.float64) if rotation == "axis_angle_rad" else None)


def check_stops(poses: RobotPoses, image_stops: Iterable[str]) -> None:
    """Raise `InvalidInputError` naming the line of the first robot stop no image has."""
    known = set(image_stops)
    for stop, line in zip(poses.stops, poses.lines, strict=True):
        if stop not in known:
            hint = " (ids are compared as text: '07' and '7' differ)" if any(
                k.lstrip("0") == stop.lstrip("0") for k in known) else ""
            raise InvalidInputError(
                f"{poses.source} line {line}: stop {stop!r} matches no image of any location{hint} "
                f"(stops with images: {', '.join(sorted(known)[:8])})")


def write_robot_csv(stops: Iterable[str], base_from_flange: ArrayLike, rotation: str) -> str:
    """robot.csv text of `base_from_flange` (n, 4, 4), mm, in `rotation` (for the simulator and tests)."""
    T = np.asarray(base_from_flange, dtype=np.float64).reshape(-1, 4, 4)
    rows = [",".join(header_for(rotation))]
    for stop, pose in zip(stops, T, strict=True):
        cells = [f"{v:.6f}" for v in pose[:3, 3]] + [f"{v:.9f}" for v in rotation_values(rotation, pose[:3, :3])]
        rows.append(",".join([str(stop), *cells]))
    return "\n".join(rows) + "\n"
