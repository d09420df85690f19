"""The digest of an own solve's inputs (`services.solve_digest`), by which a re-solve takes a stored own solve
without calibrating: every input it names changes it; what does not change the solve does not change it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions
from vantage.services import solve_digest
from vantage.services.analysis import solve_location
from vantage.services.solve_digest import own_solve_digest


def _inputs() -> dict:
    rng = np.random.default_rng(3)
    corners = {f"{i:02d}": rng.uniform(0, 640, size=(88, 2)) for i in range(1, 5)}
    corners["03"][5] = np.nan  # a partial view: a corner it did not see
    return {"board": Board(11, 8, 30.0), "corners": corners, "failures": {"05": "no board found"},
            "image_size": (640, 480), "options": CalibrationOptions(dist_model="k1k2p1p2k3", drop_undetermined_k3=True),
            "exclude": ["02"], "notes": ["a detection note"], "resample": 20}


def _digest(**changes) -> str | None:
    return own_solve_digest(**{**_inputs(), **changes})


def test_the_same_inputs_give_the_same_digest_whatever_their_form() -> None:
    base = _digest()
    assert base is not None and len(base) == 64
    as_float32 = {s: c.astype(np.float32).astype(np.float64) for s, c in _inputs()["corners"].items()}
    assert _digest(corners={s: c.astype(np.float32) for s, c in as_float32.items()}) == _digest(corners=as_float32)
    assert _digest(exclude=["02", "02"]) == base
    assert _digest(corners=dict(reversed(list(_inputs()["corners"].items())))) == base
    assert _digest(corners={s: c.tolist() for s, c in _inputs()["corners"].items()}) == base  # as stored (JSON)


@pytest.mark.parametrize("name, change", [
    ("a corner moved by 1e-9 px",
     lambda i: {"corners": {**i["corners"], "01": i["corners"]["01"] + np.eye(88, 2) * 1e-9}}),
    ("a view more", lambda i: {"corners": {**i["corners"], "06": i["corners"]["01"]}}),
    ("a seen corner unseen", lambda i: {"corners": {**i["corners"], "04": np.where(np.eye(88, 2, dtype=bool)[:, :1],
                                                                                  np.nan, i["corners"]["04"])}}),
    ("another failure", lambda i: {"failures": {"05": "no board found", "07": "blurred"}}),
    ("another exclusion", lambda i: {"exclude": ["02", "03"]}),
    ("no exclusion", lambda i: {"exclude": []}),
    ("another image size", lambda i: {"image_size": (640, 481)}),
    ("another model", lambda i: {"options": dataclasses.replace(i["options"], dist_model="k1k2p1p2")}),
    ("k3 kept", lambda i: {"options": dataclasses.replace(i["options"], drop_undetermined_k3=False)}),
    ("another square", lambda i: {"board": Board(11, 8, 30.5)}),
    ("another note", lambda i: {"notes": []}),
    ("no resampling", lambda i: {"resample": 0}),
])
def test_every_input_changes_the_digest(name, change) -> None:
    assert _digest(**change(_inputs())) not in (None, _digest()), name


def test_another_code_gives_another_digest(monkeypatch) -> None:
    base = _digest()
    monkeypatch.setattr(solve_digest, "code_digest", lambda: "0" * 64)
    assert _digest() not in (None, base)
    monkeypatch.setattr(solve_digest, "code_digest", lambda: None)  # the source cannot be read: nothing reused
    assert _digest() is None


def test_solve_location_carries_the_digest_of_its_arguments(simulated_views) -> None:
    board, corners, size = simulated_views
    options = CalibrationOptions(dist_model="k1k2p1p2")
    out = solve_location("LOC1", board, corners, size, {}, options, exclude=["02"], resample=0)
    assert out.own_solve_digest == own_solve_digest(board, corners, {}, size, options, ["02"], [], 0)


@pytest.fixture
def simulated_views():
    """A board seen in 6 views by a pinhole camera (corners px, 640×480), enough to calibrate."""
    import cv2

    board = Board(11, 8, 30.0)
    obj = np.array([[x * 30.0, y * 30.0, 0.0] for y in range(8) for x in range(11)])
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    corners = {}
    for i, (rx, ry) in enumerate([(0.3, 0), (-0.3, 0.1), (0, 0.35), (0.1, -0.3), (0.25, 0.25), (-0.2, -0.2)]):
        img, _ = cv2.projectPoints(obj - [150, 105, 0], np.array([rx, ry, 0.05]), np.array([0.0, 0, 700]), K, None)
        corners[f"{i + 1:02d}"] = img.reshape(-1, 2)
    return board, corners, (640, 480)


def test_an_excluded_stop_whose_board_was_not_found_does_not_change_the_digest(simulated_views) -> None:
    """The import may exclude a stop whose board was not found (a note, no view left out); the re-solve rebuilds
    the exclusions from the stored views, where that stop is no excluded view: both digests are the same."""
    assert _digest(exclude=["02", "05"]) == _digest()
    board, corners, size = simulated_views
    options = CalibrationOptions(dist_model="k1k2p1p2")
    failures = {"07": "no board found"}
    out = solve_location("LOC1", board, corners, size, failures, options, exclude=["02", "07"], resample=0)
    excluded = [v.stop for v in out.views if v.excluded]
    assert excluded == ["02"]
    assert out.own_solve_digest == own_solve_digest(board, corners, failures, size, options, excluded, [], 0)


def test_the_code_digest_covers_the_modules_the_solve_imports_and_no_others() -> None:
    """`solve_modules` is read from the imports: the calibration, its resampling and quality checks and the
    solve itself are in it; the planner, the simulator, the hand-eye and the detection pool are not."""
    modules = set(solve_digest.solve_modules())
    assert {"vantage.services.analysis", "vantage.core.calibration", "vantage.core.resampling",
            "vantage.core.quality", "vantage.core.board", "vantage.core.result"} <= modules
    assert not modules & {"vantage.core.planner", "vantage.core.simulate", "vantage.core.handeye",
                          "vantage.services.detection_pool", "vantage.services.resolve"}
