"""A ChArUco session through the real import (API → job → report): partial views kept with their true
corners (per-view object points in the calibration), fx/cx/cy from all views within the uncut views'
1σ, and bad ChArUco input refused naming the field, nothing stored."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from sqlalchemy import func, select

from tests.sessions_support import wait_for_job
from vantage.core.calibration import CalibrationOptions, ViewCorrespondence, calibrate
from vantage.core.simulate import Scenario, build_scene, geometry, scenario_from_dict, simulate_session, with_overrides
from vantage.core.targets import Charuco, describe, detect_charuco, view_points
from vantage.store.models import BoardSpec, CameraLocation, Job, JobStatus, Session, View

pytestmark = pytest.mark.slow

SEED = 8
STOPS = 12


def _scenario() -> Scenario:
    """One location, 12 stops, 3 of them cut by the image border; obliquity ≤ 45° before the cut (seen
    past ≈ 55–60° at these ~25 px squares the 4×4 markers are no longer readable, and with them the corners)."""
    s = with_overrides(Scenario(), locations=1, stops=STOPS, path="pickplace", target="charuco")
    d = s.to_dict()
    d["render"]["partial_fraction"] = 0.25
    d["path"]["max_obliquity_deg"] = 45.0
    return scenario_from_dict(d)


@pytest.fixture(scope="module")
def charuco_session(tmp_path_factory) -> tuple[Path, Path, dict]:
    folder = tmp_path_factory.mktemp("charuco") / "s"
    gt = simulate_session(_scenario(), folder, SEED, zip_output=True, workers=1)
    return folder, gt.zip_path, gt.data


def _import(client, data: bytes):
    return client.post("/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")})


def test_simulated_charuco_session_declares_its_target(charuco_session) -> None:
    folder, _, truth = charuco_session
    board = json.loads((folder / "session.json").read_text())["board"]
    assert board["type"] == "charuco" and board["dictionary"] == "DICT_4X4_50" and board["marker_mm"] == 15.0
    views = truth["locations"][0]["views"]
    cut = [v for v in views if v["partial"]]
    assert len(cut) == round(0.25 * STOPS)
    assert all(0 < len(v["visible_corner_ids"]) < 8 * 6 for v in cut)


def test_partial_charuco_views_are_imported_with_their_true_corners(client, charuco_session, db_factory) -> None:
    folder, zip_path, truth = charuco_session
    r = _import(client, zip_path.read_bytes())
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    scene = build_scene(_scenario(), SEED)
    board = scene.board
    assert isinstance(board, Charuco)
    with db_factory() as db:
        spec = db.scalars(select(BoardSpec)).one()
        assert spec.target_type == "charuco" and spec.target["dictionary"] == "DICT_4X4_50"
        loc = db.scalars(select(CameraLocation)).one()
        stored = {v.stop_id: v for v in loc.views}
    by_stop = {v["stop"]: v for v in truth["locations"][0]["views"]}
    partial_used = 0
    for k, view in enumerate(scene.views[0]):
        stop = scene.stop_ids[k]
        row = stored[stop]
        visible = by_stop[stop].get("visible_corner_ids", list(range(board.n_corners)))
        if len(visible) >= 6:
            assert row.detected, (stop, row.failure_reason)
        if not row.detected:
            continue
        corners = np.asarray(row.corners_px, dtype=np.float64).reshape(-1, 2)
        px, obj = view_points(board, corners)
        ids = np.flatnonzero(np.isfinite(corners).all(axis=1))
        assert set(ids) <= set(visible)
        truth_px = geometry.project(scene.model, view.cam_from_board, board.object_points())[ids]
        assert np.sqrt(np.mean(np.sum((px - truth_px) ** 2, axis=1))) < 0.1, stop
        np.testing.assert_allclose(obj, board.object_points()[ids])
        residuals = np.asarray(row.residuals_px, dtype=np.float64).reshape(-1, 2)
        assert residuals.shape == corners.shape and np.isfinite(residuals[ids]).all()
        if by_stop[stop]["partial"]:
            partial_used += 1
            assert len(ids) < board.n_corners
    assert partial_used >= 1
    session_id = r.json()["session_id"]
    report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    assert np.isfinite(report["locations"][0]["delta_y_mean_mm"])
    # the board it declares, printable: the route serves the SVG of exactly this target
    svg = client.get(client.app.url_path_for("board_svg", session_id=session_id))
    assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml")
    assert "ChArUco 8x6 inner corners, 20 mm squares, 15 mm DICT_4X4_50 markers" in svg.text
    assert 'width="200.0000mm"' in svg.text
    assert client.get(client.app.url_path_for("board_svg", session_id=session_id + 99)).status_code == 404
    # the plan of the session plans for its own target, and says which
    plan = client.get(client.app.url_path_for("plan_session", session_id=session_id))
    assert plan.status_code == 200, plan.text
    assert plan.json()["assumptions"]["target"] == describe(board)
    # the placements filter by target type
    url = client.app.url_path_for("list_placements")
    assert client.get(url, params={"board_type": "charuco"}).json()["total"] == 1
    assert client.get(url, params={"board_type": "chessboard"}).json()["total"] == 0
    bad = client.get(url, params={"board_type": "charucoo"})
    assert bad.status_code == 422 and "board_type filter 'charucoo': one of chessboard" in bad.json()["detail"]


def test_cut_views_keep_fx_cx_cy_within_the_uncut_views_sigma(charuco_session) -> None:
    """The calibration with the cut views (per-view object points) against the one without them."""
    folder, _, truth = charuco_session
    scene = build_scene(_scenario(), SEED)
    board = scene.board
    views, uncut = [], []
    for v in truth["locations"][0]["views"]:
        o = detect_charuco(cv2.imread(str(folder / "LOC1" / f"{v['stop']}.png"), cv2.IMREAD_GRAYSCALE), board)
        if not o.found:
            continue
        c = ViewCorrespondence(v["stop"], *view_points(board, o.grid(board.n_corners)))
        views.append(c)
        if not v["partial"]:
            uncut.append(c)
    assert len(views) > len(uncut) >= 6
    opts = CalibrationOptions(dist_model="k1k2")
    all_views = calibrate(views, scene.model.image_size, opts, board=board)
    base = calibrate(uncut, scene.model.image_size, opts, board=board)
    for name in ("fx", "cx", "cy"):
        sigma = base.std[name]
        assert sigma is not None
        assert abs(getattr(all_views, name) - getattr(base, name)) <= sigma, (name, getattr(all_views, name),
                                                                               getattr(base, name), sigma)


def _zip_with(zip_path: Path, change) -> bytes:
    with zipfile.ZipFile(zip_path) as z:
        files = {n: z.read(n) for n in z.namelist()}
    m = json.loads(files["session.json"])
    change(m["board"])
    files["session.json"] = json.dumps(m).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for n, data in files.items():
            z.writestr(n, data)
    return buf.getvalue()


@pytest.mark.parametrize(("change", "expected"), [
    (lambda b: b.update(type="charucoboard"), ("http", "board.type: unknown target type 'charucoboard'")),
    (lambda b: b.update(dictionary="DICT_4X4_5"), ("http", "board.dictionary: unknown dictionary 'DICT_4X4_5'")),
    (lambda b: b.update(marker_mm=20.0), ("http", "board.marker_mm: a ChArUco marker must be positive and smaller "
                                                  "than its 20 mm square, got 20")),
    (lambda b: b.update(type="aprilgrid"), ("http", "board.type: 'aprilgrid' targets have no detector")),
    (lambda b: b.update(first_marker=40), ("http", "board.dictionary: a 9x7-square ChArUco board needs 31 markers "
                                                   "from id 40, DICT_4X4_50 holds 50")),
    (lambda b: b.update(dictionary="DICT_4X4_100", first_marker=60), ("job", "are not on the declared board")),
    (lambda b: b.update(dictionary="DICT_6X6_250"), ("job", "no DICT_6X6_250 marker found; the image holds")),
])
def test_bad_charuco_input_is_refused_naming_the_field(client, charuco_session, db_factory, migrated, change,
                                                       expected) -> None:
    _, zip_path, _ = charuco_session
    r = _import(client, _zip_with(zip_path, change))
    job_id = None
    if expected[0] == "http":
        assert r.status_code == 422, r.text
        assert expected[1] in r.json()["detail"], r.json()["detail"]
    else:
        assert r.status_code == 202, r.text
        job = wait_for_job(client, r.json()["job_url"])
        assert job["status"] == "failed" and expected[1] in job["error"], job["error"]
        assert not job["error"].startswith("internal error")
        job_id = job["id"]
    with db_factory() as db:  # nothing stored: no rows, only the failed job's own, no image or staged file
        for model in (Session, CameraLocation, View, BoardSpec):
            assert db.scalar(select(func.count()).select_from(model)) == 0, model.__name__
        jobs = db.scalars(select(Job)).all()
        assert all(j.status == JobStatus.FAILED for j in jobs) and [j.id for j in jobs] == ([job_id] if job_id else [])
    for sub in ("images", "staging"):
        folder = migrated.data_dir / sub
        assert not folder.exists() or not [p for p in folder.rglob("*") if p.is_file()], sub


def test_charuco_bursts_and_robot_poses_feed_the_studies_and_the_hand_eye(client, tmp_path) -> None:
    """A ChArUco session with bursts and robot poses, one view cut by the border: the averaging study reads
    the ChArUco bursts and the hand-eye solves (the cut view's corners are then the poses' projections)."""
    s = with_overrides(Scenario(), locations=1, stops=6, burst=4, path="pickplace", robot=True, target="charuco")
    d = s.to_dict()
    d["render"]["partial_fraction"] = 0.2
    d["path"]["max_obliquity_deg"] = 45.0
    d["burst"]["levels"] = [1, 2, 4]
    gt = simulate_session(scenario_from_dict(d), tmp_path / "s", 8, zip_output=True, workers=1)
    assert any(v["partial"] for v in gt.data["locations"][0]["views"])
    r = _import(client, gt.zip_path.read_bytes())
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    loc = client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()["locations"][0]
    trials = {t["n_frames"]: t for t in loc["averaging"]}
    # 4 frames a stop: two disjoint groups (a scatter) up to N = 2, one group at N = 4
    assert all(trials[n]["rms_px"] is not None for n in (1, 2, 4)), trials
    assert all(trials[n]["corner_scatter_px"] is not None for n in (1, 2)), trials
    assert loc["handeye"] is not None and "message" not in loc["handeye"], loc["handeye"]
    # the partial ChArUco views' own corners, by id (not corners projected from the board poses)
    assert loc["handeye"]["corners"].startswith("detected (observed corners by id: "), loc["handeye"]["corners"]
