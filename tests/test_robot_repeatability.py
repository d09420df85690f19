"""session.json's `robot.repeatability` (σ per axis of the reported flange poses, mm and deg): validated with
errors that name the field, carried by the import plan and the stored session (put_robot → robot_of), kept by
an extension that declares none, and written back by the export."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vantage.core.robot_pose import RobotPoses
from vantage.errors import InvalidInputError
from vantage.services import handeye as handeye_svc
from vantage.services.manifest import parse_extension_manifest, parse_manifest
from vantage.store.models import Session as SessionRow

GOOD = {
    "name": "cell", "board": {"cols": 11, "rows": 8, "square_mm": 15}, "camera": {"name": "cam"},
    "locations": [{"label": "LOC1", "d_mm": 0}],
}


def _robot(**repeatability: object) -> dict:
    return {"rotation": "axis_angle_rad", "name": "UR10e", "repeatability": repeatability}


def _parse(robot: dict):
    return parse_manifest(json.dumps({**GOOD, "robot": robot}, allow_nan=True))


def test_a_declared_repeatability_is_parsed_in_mm_and_deg() -> None:
    m = _parse(_robot(translation_mm=0.02, rotation_deg=0.004))
    assert m.robot is not None and m.robot.repeatability is not None
    assert (m.robot.repeatability.translation_mm, m.robot.repeatability.rotation_deg) == (0.02, 0.004)
    assert _parse({"rotation": "axis_angle_rad"}).robot.repeatability is None  # type: ignore[union-attr]


@pytest.mark.parametrize("fields, needle", [
    ({"translation_mm": 0, "rotation_deg": 0.002}, "robot.repeatability.translation_mm: Input should be greater"),
    ({"translation_mm": -0.01, "rotation_deg": 0.002}, "robot.repeatability.translation_mm: Input should be greater"),
    ({"translation_mm": 0.01, "rotation_deg": -1}, "robot.repeatability.rotation_deg: Input should be greater"),
    ({"translation_mm": float("nan"), "rotation_deg": 0.002}, "robot.repeatability.translation_mm: Input should "
                                                                "be a finite number"),
    ({"translation_mm": 0.01, "rotation_deg": float("inf")}, "robot.repeatability.rotation_deg: Input should be "
                                                               "a finite number"),
    ({"translation_mm": 0.01}, "robot.repeatability.rotation_deg: missing required field"),
    ({"translation_mm": 0.01, "rotation_deg": 0.002, "position_mm": 0.01},
     "robot.repeatability.position_mm: unknown field"),
    ({"translation_mm": "tight", "rotation_deg": 0.002}, "robot.repeatability.translation_mm: Input should be a "
                                                           "valid number"),
])
def test_a_bad_repeatability_is_refused_by_its_field(fields: dict, needle: str) -> None:
    with pytest.raises(InvalidInputError) as exc:
        _parse(_robot(**fields))
    assert needle in str(exc.value), str(exc.value)
    assert str(exc.value).startswith("session.json: "), str(exc.value)


def _poses(stops: tuple[str, ...], repeatability: tuple[float, float] | None) -> RobotPoses:
    T = np.repeat(np.eye(4)[None], len(stops), axis=0)
    T[:, :3, 3] = np.arange(3 * len(stops)).reshape(-1, 3)
    return RobotPoses("robot.csv", "axis_angle_rad", stops, T, tuple(range(2, 2 + len(stops))),
                      repeatability=repeatability)


def test_the_stored_session_carries_it_and_an_extension_without_one_keeps_it() -> None:
    session = SessionRow(name="cell")
    assert handeye_svc.robot_of(session).repeatability is None
    handeye_svc.put_robot(session, _poses(("01", "02"), (0.02, 0.004)), "UR10e")
    assert session.robot_repeatability == {"translation_mm": 0.02, "rotation_deg": 0.004}
    read = handeye_svc.robot_of(session)
    assert read.repeatability == (0.02, 0.004) and sorted(read) == ["01", "02"]
    handeye_svc.put_robot(session, _poses(("03",), None), None)  # an extension's robot.csv, nothing declared
    assert handeye_svc.robot_of(session).repeatability == (0.02, 0.004)
    handeye_svc.put_robot(session, _poses(("04",), (0.05, 0.01)), None)  # an extension that declares its own
    assert handeye_svc.robot_of(session).repeatability == (0.05, 0.01)
    # the poses' own carrier into the analysis: FlangePoses
    assert _poses(("01",), (0.03, 0.006)).by_stop().repeatability == (0.03, 0.006)


def test_an_extension_manifest_validates_it_too() -> None:
    raw = json.dumps({"locations": [], "robot": _robot(translation_mm=0.03, rotation_deg=0.01)}).encode()
    _, robot = parse_extension_manifest(raw)
    assert robot is not None and robot.repeatability is not None and robot.repeatability.rotation_deg == 0.01
    bad = json.dumps({"locations": [], "robot": _robot(translation_mm=0.0, rotation_deg=0.01)}).encode()
    with pytest.raises(InvalidInputError, match=r"robot\.repeatability\.translation_mm"):
        parse_extension_manifest(bad)
