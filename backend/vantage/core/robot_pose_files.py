"""Robot pose files as robots and ROS tools write them: 4×4 matrices, easy_handeye samples, MoveIt samples.

Every reader returns `RobotPoses` (`vantage.core.robot_pose`): per stop the 4×4 transform the file holds,
translation converted to mm, with the units stated (`PoseFile.units_note`). Formats (`POSE_FORMATS`):

=============  ==================================================================================================
matrix         one pose per non-blank line: 16 numbers (spaces, tabs or commas), a 4×4 homogeneous matrix
               row-major — as the RWHE-Calib sets' ``RobotPosesVec.txt``. No stop ids: the poses pair with
               the images in capture (file-name) order; the stops are ``01``, ``02``, … unless given.
easy_handeye   YAML, easy_handeye/easy_handeye2 samples: a list (or ``samples:`` key) of entries whose
               ``robot`` is a transform ``{translation: {x, y, z}, rotation: {x, y, z, w}}`` (ROS: metres,
               quaternion scalar last), the ``tracking`` transform beside it unused (Vantage detects the board).
moveit         YAML, MoveIt Calibration samples: a list of entries whose ``effector_wrt_world`` is 16 numbers
               (a 4×4, row-major or Eigen's column-major — told apart by where the 0 0 0 1 row sits), metres.
=============  ==================================================================================================

Units: ``units="m"`` or ``"mm"`` declared, or ``"auto"``: metres when every position is below
`METRE_ABS_LIMIT_MM` in magnitude and every axis spans less than `METRE_SPREAD_LIMIT_MM` (a robot cell
measured in mm spans far more), else mm; `vantage.core.handeye_checks` confirms it from the motions.

The direction of the transforms (base→tool or tool→base) is not stated by these files either; it is
decided from the data (`vantage.core.handeye_checks.direction_check`). Every error is an
`InvalidInputError` naming the file, the line (or sample) and the field: a row of the wrong length, a
non-number, NaN or inf, a value beyond `MAX_ABS_MM`, a bottom row other than 0 0 0 1, a rotation that is
not orthonormal (‖RRᵀ − I‖ > `ORTHONORMAL_TOLERANCE`) or is a reflection, a quaternion off unit norm.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from vantage.core.robot_pose import QUATERNION_TOLERANCE, RobotPoses, rotation_matrix
from vantage.core.tables import METRE_ABS_LIMIT_MM, METRE_SPREAD_LIMIT_MM
from vantage.errors import InvalidInputError

POSE_FORMATS: tuple[str, ...] = ("matrix", "easy_handeye", "moveit")
UNITS: tuple[str, ...] = ("auto", "mm", "m")
#: Rotation rows printed to 6–9 decimals are orthonormal to this (max |RRᵀ − I|).
ORTHONORMAL_TOLERANCE = 1e-4
#: Largest pose file read (a million stops of 16 numbers is 200 MB; no capture has that many).
MAX_FILE_BYTES = 16 << 20
#: No robot cell is 1000 km across: a position beyond this (mm, after unit conversion) is an error.
MAX_ABS_MM = 1e6


@dataclass(frozen=True)
class PoseFile:
    """A pose file read: the poses (translation mm, carrying the units note), the units used (mm or m), the
    sentence saying which and why, and whether they were declared (else detected)."""

    poses: RobotPoses
    units: str
    units_note: str
    units_declared: bool = False


def _pose_file(poses: RobotPoses, used: str, note: str, units: str) -> PoseFile:
    declared = units != "auto"
    return PoseFile(replace(poses, units_note=note, units_declared=declared), used, note, declared)


def _text(source: str | Path, text: str | None) -> tuple[str, str]:
    name = Path(source).name if text is None else str(source)
    if text is None:
        try:
            size = Path(source).stat().st_size
            if size > MAX_FILE_BYTES:
                raise InvalidInputError(f"{name}: {size} bytes; a pose file may have at most "
                                        f"{MAX_FILE_BYTES >> 20} MiB")
            text = Path(source).read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as exc:
            raise InvalidInputError(f"{name}: cannot read the pose file ({exc})") from None
    return name, text


def _check_matrix(where: str, T: NDArray[np.float64]) -> None:
    """Refuse a non-finite, non-rigid or reflected 4×4 (units not yet applied), naming `where` and the field."""
    labels = [f"m{r}{c}" for r in range(4) for c in range(4)]
    flat = T.ravel()
    bad = np.flatnonzero(~np.isfinite(flat))
    if bad.size:
        raise InvalidInputError(f"{where}: field {labels[int(bad[0])]} (row {int(bad[0]) // 4 + 1}, column "
                                f"{int(bad[0]) % 4 + 1}) is {flat[int(bad[0])]}; expected a finite number")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise InvalidInputError(f"{where}: the bottom row is {' '.join(f'{v:g}' for v in T[3])}; a rigid transform "
                                "has 0 0 0 1 there (is the matrix column-major, or not homogeneous?)")
    R = T[:3, :3]
    off = float(np.abs(R @ R.T - np.eye(3)).max())
    if off > ORTHONORMAL_TOLERANCE:
        raise InvalidInputError(f"{where}: the rotation (fields m00…m22) is not orthonormal (max |RRᵀ − I| = "
                                f"{off:.3g} > {ORTHONORMAL_TOLERANCE:g}); expected a rotation matrix")
    if np.linalg.det(R) < 0:
        raise InvalidInputError(f"{where}: the rotation (fields m00…m22) has determinant {np.linalg.det(R):.4g}: a "
                                "reflection, not a rotation")


def _units(name: str, T: NDArray[np.float64], units: str) -> tuple[NDArray[np.float64], str, str]:
    """(poses with translation in mm, units used, the sentence saying so)."""
    if units not in UNITS:
        raise InvalidInputError(f"{name}: units {units!r} is not one of {', '.join(UNITS)}")
    p = T[:, :3, 3]
    if units == "auto":
        spread = p.max(axis=0) - p.min(axis=0)
        metres = bool(np.all(np.abs(p) < METRE_ABS_LIMIT_MM) and np.all(spread < METRE_SPREAD_LIMIT_MM))
        used = "m" if metres else "mm"
        note = (f"{name}: positions read as metres (detected: every |value| < {METRE_ABS_LIMIT_MM:g} and the stops "
                f"span at most {float(spread.max()):.3g}), converted to mm" if metres else
                f"{name}: positions read as millimetres (detected: the stops span {float(spread.max()):.4g})")
    else:
        used = units
        said = "metres (declared), converted to mm" if units == "m" else "millimetres (declared)"
        note = f"{name}: positions in {said}"
    out = T.copy()
    if used == "m":
        out[:, :3, 3] *= 1000.0
    big = np.flatnonzero(np.abs(out[:, :3, 3]).max(axis=1) > MAX_ABS_MM)
    if big.size:
        raise InvalidInputError(f"{name}: pose {int(big[0]) + 1} has a position of "
                                f"{float(np.abs(out[int(big[0]), :3, 3]).max()):.4g} mm, beyond ±{MAX_ABS_MM:g} mm")
    return out, used, note


def capture_order(stops: Sequence[str]) -> list[str]:
    """`stops` in capture order: sorted by name with digit runs compared as numbers (``im_2`` before ``im_10``)."""
    return sorted(stops, key=lambda s: [(0, int(p), p) if p.isdigit() else (1, 0, p)
                                        for p in re.split(r"(\d+)", s) if p])


def _stop_ids(name: str, n: int, stops: Sequence[str] | None, lines: Sequence[int], what: str = "line") -> tuple[
        str, ...]:
    """The stop of each of the `n` poses: `stops` in file order (one per pose) or 01, 02, … when None.
    `lines` (n,) the file line (or sample number, `what`) of each pose, named in the error."""
    if stops is None:
        return tuple(f"{i + 1:02d}" for i in range(n))
    dup = sorted({s for s in stops if list(stops).count(s) > 1})
    if dup:
        raise InvalidInputError(f"{name}: stop id(s) {', '.join(dup)} repeated")
    if len(stops) != n:
        if n > len(stops):
            where = f"{name} {what} {lines[len(stops)]}: pose {len(stops) + 1} has no image"
        else:
            where = f"{name}: image {stops[n]} (and {len(stops) - n - 1} more) has no pose"
        raise InvalidInputError(f"{where} — {n} poses for {len(stops)} images; a pose file without stop ids "
                                "needs one pose per image, in capture order (file-name order)")
    return tuple(stops)


def read_matrix_poses(source: str | Path, text: str | None = None, *, units: str = "auto",
                      stops: Sequence[str] | None = None, mount: str | None = None) -> PoseFile:
    """Poses of a matrix file (module docstring); `stops` names them in file order (default 01, 02, …)."""
    name, body = _text(source, text)
    mats: list[NDArray[np.float64]] = []
    lines: list[int] = []
    for number, raw in enumerate(body.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells = [c for c in re.split(r"[\s,;]+", line) if c]
        if len(cells) != 16:
            raise InvalidInputError(f"{name} line {number}: {len(cells)} numbers; expected 16 (a 4×4 matrix, "
                                    "row-major)")
        values = []
        for k, c in enumerate(cells):
            try:
                values.append(float(c))
            except ValueError:
                raise InvalidInputError(f"{name} line {number}: field m{k // 4}{k % 4} is {c!r}, "
                                        "not a number") from None
        T = np.array(values, dtype=np.float64).reshape(4, 4)
        _check_matrix(f"{name} line {number}", T)
        mats.append(T)
        lines.append(number)
    if not mats:
        raise InvalidInputError(f"{name}: no poses; expected one line of 16 numbers per robot stop")
    T_mm, used, note = _units(name, np.array(mats), units)
    ids = _stop_ids(name, len(mats), stops, lines)
    return _pose_file(RobotPoses(name, "matrix", ids, T_mm, tuple(lines), mount), used, note, units)


def _yaml(name: str, body: str) -> Any:
    try:
        return yaml.safe_load(body)
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"{name}: not YAML ({str(exc).splitlines()[0]})") from None


def _entries(name: str, doc: Any) -> list[Any]:
    if isinstance(doc, dict) and isinstance(doc.get("samples"), list):
        doc = doc["samples"]
    if not isinstance(doc, list) or not doc:
        raise InvalidInputError(f"{name}: expected a list of samples (or a `samples:` list)")
    return doc


def _number(where: str, field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InvalidInputError(f"{where}: field {field} is {value!r}; expected a number")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"{where}: field {field} is {v}; expected a finite number")
    return v


def read_easy_handeye_samples(source: str | Path, text: str | None = None, *, units: str = "m",
                              stops: Sequence[str] | None = None, mount: str | None = None) -> PoseFile:
    """The `robot` transforms of easy_handeye samples (module docstring); ROS writes metres."""
    name, body = _text(source, text)
    mats = []
    for i, entry in enumerate(_entries(name, _yaml(name, body))):
        where = f"{name} sample {i + 1}"
        robot = entry.get("robot") if isinstance(entry, dict) else None
        if not isinstance(robot, dict):
            raise InvalidInputError(f"{where}: no `robot` transform (translation, rotation)")
        tr, rot = robot.get("translation"), robot.get("rotation")
        if not isinstance(tr, dict) or not isinstance(rot, dict):
            raise InvalidInputError(f"{where}: robot needs translation {{x, y, z}} and rotation {{x, y, z, w}}")
        t = [_number(where, f"robot.translation.{k}", tr.get(k)) for k in "xyz"]
        q = [_number(where, f"robot.rotation.{k}", rot.get(k)) for k in "xyzw"]
        norm = math.sqrt(sum(v * v for v in q))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise InvalidInputError(f"{where}: field robot.rotation has norm {norm:.6g}; expected a unit quaternion")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = rotation_matrix("quat_xyzw", q), t
        mats.append(T)
    T_mm, used, note = _units(name, np.array(mats), units)
    numbers = tuple(range(1, len(mats) + 1))
    ids = _stop_ids(name, len(mats), stops, numbers, "sample")
    return _pose_file(RobotPoses(name, "easy_handeye", ids, T_mm, numbers, mount), used, note, units)


def read_moveit_samples(source: str | Path, text: str | None = None, *, units: str = "m",
                        stops: Sequence[str] | None = None, mount: str | None = None) -> PoseFile:
    """The `effector_wrt_world` matrices of MoveIt Calibration samples (module docstring); metres."""
    name, body = _text(source, text)
    mats = []
    for i, entry in enumerate(_entries(name, _yaml(name, body))):
        where = f"{name} sample {i + 1}"
        raw = entry.get("effector_wrt_world") if isinstance(entry, dict) else None
        if isinstance(raw, list) and len(raw) == 4 and all(isinstance(r, list) for r in raw):
            raw = [v for r in raw for v in r]
        if not isinstance(raw, list) or len(raw) != 16:
            raise InvalidInputError(f"{where}: field effector_wrt_world must be 16 numbers (a 4×4), got "
                                    f"{len(raw) if isinstance(raw, list) else type(raw).__name__}")
        values = np.array([_number(where, f"effector_wrt_world[{k}]", v) for k, v in enumerate(raw)])
        T = values.reshape(4, 4)
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6) and np.allclose(T[:, 3], [0, 0, 0, 1], atol=1e-6):
            T = T.T  # Eigen's column-major storage
        _check_matrix(f"{where} (effector_wrt_world)", T)
        mats.append(T)
    T_mm, used, note = _units(name, np.array(mats), units)
    numbers = tuple(range(1, len(mats) + 1))
    ids = _stop_ids(name, len(mats), stops, numbers, "sample")
    return _pose_file(RobotPoses(name, "moveit", ids, T_mm, numbers, mount), used, note, units)


#: File endings read as YAML by `detect_format` (easy_handeye2 writes ``.samples``, MoveIt ``.yaml``).
YAML_SUFFIXES = (".yaml", ".yml", ".samples")


def detect_format(name: str, text: str) -> str:
    """The format of the pose file `name` holding `text`: a YAML file (`YAML_SUFFIXES`) by the keys of its
    first sample (``robot``: easy_handeye, ``effector_wrt_world``: moveit), any other file ``matrix``."""
    if Path(name).suffix.lower() not in YAML_SUFFIXES:
        return "matrix"
    first = _entries(name, _yaml(name, text))[0]
    keys = set(first) if isinstance(first, dict) else set()
    if "robot" in keys:
        return "easy_handeye"
    if "effector_wrt_world" in keys:
        return "moveit"
    raise InvalidInputError(f"{name} sample 1: keys {', '.join(sorted(map(str, keys))) or '(none)'}; expected "
                            "`robot` (easy_handeye samples) or `effector_wrt_world` (MoveIt Calibration samples)")


def read_pose_file(source: str | Path, fmt: str, text: str | None = None, *, units: str = "auto",
                   stops: Sequence[str] | None = None, mount: str | None = None) -> PoseFile:
    """Dispatch on `fmt` (one of `POSE_FORMATS`, or ``auto``: `detect_format`); ``auto`` units are detected
    for every format."""
    if fmt == "auto":
        source, text = _text(source, text)
        fmt = detect_format(source, text)
    if fmt == "matrix":
        return read_matrix_poses(source, text, units=units, stops=stops, mount=mount)
    if fmt == "easy_handeye":
        return read_easy_handeye_samples(source, text, units=units, stops=stops, mount=mount)
    if fmt == "moveit":
        return read_moveit_samples(source, text, units=units, stops=stops, mount=mount)
    raise InvalidInputError(f"pose file format {fmt!r} is not one of {', '.join(POSE_FORMATS)}")


def write_matrix_poses(base_from_flange: NDArray[np.float64], units: str = "mm") -> str:
    """Matrix-file text (one row-major 4×4 per line) of (n, 4, 4) poses in mm, written in `units` (mm or m)."""
    T = np.asarray(base_from_flange, dtype=np.float64).reshape(-1, 4, 4).copy()
    if units == "m":
        T[:, :3, 3] /= 1000.0
    return "".join("\t".join(f"{v:.9f}" for v in M.ravel()) + "\n" for M in T)
