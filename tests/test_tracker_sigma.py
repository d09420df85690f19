"""session.json's `tracker.sigma_mm` (σ per axis of a tracker reading, mm): validated with errors that name the
field, refused without a tracker.csv, stored on the session and read back with its readings (`tracker_of`, what a
re-solve adjusts), the weight of the readings in the joint stage, "declared" or "assumed" in its report block."""

from __future__ import annotations

import json
from pathlib import PurePosixPath

import numpy as np
import pytest

from vantage.core.board import Board
from vantage.core.joint_tracker import TRACKER_SIGMA_MM
from vantage.errors import InvalidInputError
from vantage.services import joint_inputs, joint_stage
from vantage.services.import_plan import plan_import
from vantage.services.manifest import parse_extension_manifest, parse_manifest
from vantage.store.models import Session as SessionRow
from vantage.store.models import TrackerReading

GOOD = {
    "name": "cell", "board": {"cols": 11, "rows": 8, "square_mm": 15}, "camera": {"name": "cam"},
    "locations": [{"label": "LOC1", "d_mm": 0}],
}


def _parse(tracker: object):
    return parse_manifest(json.dumps({**GOOD, "tracker": tracker}, allow_nan=True))


def test_a_declared_tracker_sigma_is_parsed_in_mm() -> None:
    m = _parse({"sigma_mm": 0.012})
    assert m.tracker is not None and m.tracker.sigma_mm == 0.012
    assert parse_manifest(json.dumps(GOOD)).tracker is None


@pytest.mark.parametrize("tracker, needle", [
    ({"sigma_mm": 0}, "tracker.sigma_mm: Input should be greater than 0"),
    ({"sigma_mm": -0.02}, "tracker.sigma_mm: Input should be greater than 0"),
    ({"sigma_mm": 11}, "tracker.sigma_mm: Input should be less than or equal to 10"),
    ({"sigma_mm": float("nan")}, "tracker.sigma_mm: Input should be a finite number"),
    ({"sigma_mm": float("inf")}, "tracker.sigma_mm: Input should be a finite number"),
    ({"sigma_mm": "tight"}, "tracker.sigma_mm: Input should be a valid number"),
    ({}, "tracker.sigma_mm: missing required field"),
    ({"sigma_mm": 0.02, "noise_mm": 0.02}, "tracker.noise_mm: unknown field"),
    (0.02, "tracker: Input should be a valid dictionary"),
])
def test_a_bad_tracker_sigma_is_refused_by_its_field(tracker: object, needle: str) -> None:
    with pytest.raises(InvalidInputError) as exc:
        _parse(tracker)
    assert str(exc.value).startswith("session.json: ") and needle in str(exc.value), str(exc.value)


def test_a_tracker_sigma_without_tracker_csv_is_refused() -> None:
    names = [PurePosixPath(p) for p in ("session.json", "LOC1/01.png", "LOC1/02.png", "LOC1/03.png")]
    with pytest.raises(InvalidInputError, match=r"^session\.json: tracker\.sigma_mm is declared but the session has "
                                                r"no tracker\.csv"):
        plan_import(names, _parse({"sigma_mm": 0.02}))
    assert plan_import([*names, PurePosixPath("tracker.csv")], _parse({"sigma_mm": 0.02})).tracker_csv is not None


def test_the_stored_session_gives_its_readings_with_the_declared_sigma() -> None:
    session = SessionRow(name="cell", tracker_sigma_mm=0.012)
    session.tracker_readings.append(TrackerReading(stop_id="01", x_mm=1.5, y_mm=-2.0, z_mm=3.25))
    read = joint_inputs.tracker_of(session)
    assert read.sigma_mm == 0.012 and list(read) == ["01"] and read["01"].tolist() == [1.5, -2.0, 3.25]
    assert joint_inputs.tracker_of(SessionRow(name="cell")).sigma_mm is None


def _locs(board: Board, n: int = 5) -> list:
    """One location's chained stops with flange poses (only what `tracker_data` reads)."""
    from vantage.core.joint_adjustment import LocationData

    P = board.object_points()
    F = np.repeat(np.eye(4)[None], n, axis=0)
    F[:, :3, 3] = np.arange(3 * n, dtype=float).reshape(n, 3)
    return [LocationData("LOC1", tuple(f"{i:02d}" for i in range(1, n + 1)), [P[:, :2].copy()] * n,
                         [np.arange(len(P))] * n, np.repeat(np.eye(4)[None], n, axis=0), base_from_flange=F,
                         base_from_cam=np.eye(4))]


def test_the_declared_sigma_weighs_the_readings_and_an_undeclared_one_is_the_assumed() -> None:
    board = Board(cols=5, rows=4, square_mm=10.0)
    readings = {f"{i:02d}": np.array([float(i), 0.0, 0.0]) for i in range(1, 6)}
    declared = joint_stage.tracker_data(_locs(board), readings, 0.05, board, 0.012)
    assumed = joint_stage.tracker_data(_locs(board), readings, 0.05, board)
    assert declared is not None and assumed is not None
    assert declared.sigma_mm == 0.012 and assumed.sigma_mm == TRACKER_SIGMA_MM


def test_an_extension_manifest_cannot_declare_it() -> None:
    """An extension keeps the session's σ (`tracker_of`); its session.json names the field it cannot carry."""
    raw = json.dumps({"locations": [], "tracker": {"sigma_mm": 0.02}}).encode()
    with pytest.raises(InvalidInputError, match=r"tracker: unknown field"):
        parse_extension_manifest(raw)
