"""session.json's `tracker.sigma_mm` (σ per axis of a tracker reading, mm): validated with errors that name the
field, refused without a tracker.csv, stored on the session and read back with its readings (`tracker_of`, what a
re-solve adjusts), the weight of the readings in the joint stage, "declared" or "assumed" in its report block; the
same in an extension's session.json, whose σ replaces the session's."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import PurePosixPath

import numpy as np
import pytest

from tests.sessions_support import exclude_views, post_extension, wait_for_job
from vantage.core.board import Board
from vantage.core.joint_tracker import TRACKER_SIGMA_MM
from vantage.core.robot_pose import FlangePoses
from vantage.errors import InvalidInputError
from vantage.services import joint_inputs, joint_stage
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.import_extend import unweighted_sigma_note
from vantage.services.import_plan import ImportPlan, plan_extension, plan_import
from vantage.services.manifest import TrackerIn, parse_extension, parse_manifest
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


@pytest.mark.parametrize("tracker, needle", [
    ({"sigma_mm": 0}, "tracker.sigma_mm: Input should be greater than 0"),
    ({"sigma_mm": float("inf")}, "tracker.sigma_mm: Input should be a finite number"),
    ({"sigma_mm": 11}, "tracker.sigma_mm: Input should be less than or equal to 10"),
    ({}, "tracker.sigma_mm: missing required field"),
    ({"sigma_mm": 0.02, "noise_mm": 0.02}, "tracker.noise_mm: unknown field"),
])
def test_an_extension_manifest_declares_it_with_the_imports_validation(tracker: object, needle: str) -> None:
    """An extension's session.json may declare `tracker.sigma_mm` (the σ of its tracker.csv), validated as the
    import's is; the plan carries it (through its JSON, as the job reads it back) and refuses it without a
    tracker.csv in the extension."""
    with pytest.raises(InvalidInputError) as exc:
        parse_extension(json.dumps({"locations": [], "tracker": tracker}, allow_nan=True).encode())
    assert str(exc.value).startswith("session.json: ") and needle in str(exc.value), str(exc.value)
    raw = json.dumps({"tracker": {"sigma_mm": 0.04}}).encode()
    assert parse_extension(raw).tracker == TrackerIn(sigma_mm=0.04)
    assert parse_extension(b'{"locations": []}').tracker is None
    plan = plan_extension([PurePosixPath("session.json"), PurePosixPath("tracker.csv")], raw, {"LOC1"})
    assert plan.tracker_sigma_mm == 0.04 and ImportPlan.from_json(plan.to_json()).tracker_sigma_mm == 0.04
    assert plan_extension([PurePosixPath("tracker.csv")], None, {"LOC1"}).tracker_sigma_mm is None
    with pytest.raises(InvalidInputError, match=r"^session\.json: tracker\.sigma_mm is declared but the extension "
                                                r"has no tracker\.csv"):
        plan_extension([PurePosixPath("session.json"), PurePosixPath("LOC1/bursts/01/000.png")], raw, {"LOC1"})


def test_a_declared_sigma_without_a_joint_adjustment_is_said_to_weigh_nothing() -> None:
    """An extension's `tracker.sigma_mm` is stored whatever the session's adjustment, but weighs the readings only
    in the joint adjustment of robot poses: a sequential session, or a joint one without robot poses, gets a note
    naming the σ and why; a joint session with poses, or an extension declaring no σ, none."""
    files = [PurePosixPath("session.json"), PurePosixPath("tracker.csv")]
    declared = plan_extension(files, json.dumps({"tracker": {"sigma_mm": 0.04}}).encode(), {"LOC1"})
    undeclared = plan_extension([PurePosixPath("tracker.csv")], None, {"LOC1"})
    poses = FlangePoses({"01": np.eye(4)})
    sequential, joint = AnalysisOptions(), AnalysisOptions(adjustment="joint")
    note = unweighted_sigma_note(declared, sequential, poses)
    assert note is not None and "tracker.sigma_mm 0.04 mm is stored" in note and "adjustment sequential" in note
    no_poses = unweighted_sigma_note(declared, joint, FlangePoses())
    assert no_poses is not None and "no robot poses" in no_poses, no_poses
    assert unweighted_sigma_note(declared, joint, poses) is None
    assert unweighted_sigma_note(undeclared, sequential, poses) is None


def _tracker_blocks(client, session_id: int) -> list[dict]:
    report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    return [loc["handeye"]["adjustment"]["tracker"] for loc in report["locations"]]


@pytest.mark.slow
def test_an_extension_declares_the_sigma_stored_and_read_back_by_the_re_solve(client, simulated, db_factory) -> None:
    """A joint session imported without a σ (assumed), then extended with its tracker.csv and session.json
    `tracker.sigma_mm` 0.05: the σ is stored on the session, the extension's adjustment weighs the readings by it
    ("declared"), and a re-solve after an exclusion reads it back. A bad σ in an extension is a 422 naming the
    field, and changes nothing."""
    folder, _ = simulated(locations=2, stops=6, robot=True)
    archive = io.BytesIO()
    with zipfile.ZipFile(archive, "w") as z:
        for path in sorted(folder.rglob("*")):
            rel = path.relative_to(folder).as_posix()
            if path.is_file() and rel != "ground_truth.json":
                data = path.read_bytes()
                if rel == "session.json":
                    doc = json.loads(data)
                    doc.setdefault("analysis", {})["adjustment"] = "joint"
                    data = json.dumps(doc).encode()
                z.writestr(rel, data)
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", archive.getvalue(), "application/zip")})
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    sid = r.json()["session_id"]
    assert all(t["tracker_sigma_source"].startswith("assumed") for t in _tracker_blocks(client, sid))
    tracker_csv = (folder / "tracker.csv").read_bytes()
    bad = post_extension(client, sid, {"tracker.csv": tracker_csv,
                                "session.json": json.dumps({"tracker": {"sigma_mm": -1}}).encode()})
    assert bad.status_code == 422 and "tracker.sigma_mm: Input should be greater than 0" in bad.json()["detail"]
    with db_factory() as db:
        assert db.get(SessionRow, sid).tracker_sigma_mm is None
    r = post_extension(client, sid, {"tracker.csv": tracker_csv,
                              "session.json": json.dumps({"tracker": {"sigma_mm": 0.05}}).encode()})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    with db_factory() as db:
        assert db.get(SessionRow, sid).tracker_sigma_mm == 0.05
    for t in _tracker_blocks(client, sid):
        assert t["tracker_sigma_mm"] == 0.05 and t["tracker_sigma_source"].startswith("declared"), t
    job, _ = exclude_views(client, sid, "LOC2", ["02"])
    assert job["status"] == "done", job
    for t in _tracker_blocks(client, sid):
        assert t["tracker_sigma_mm"] == 0.05 and t["tracker_sigma_source"].startswith("declared"), t
