"""Every page and view of a robot session answers for degenerate robot motions: rotation about z only (a
SCARA or palletiser), pure translations, one pose at every stop, one stop at z = 1e15 mm. A hand-eye
solver that fails (or every one) is a row saying so, never a 500 — the templates assume no field exists."""

from __future__ import annotations

import numpy as np
import pytest

from tests.factories import (
    BOARD,
    DIST,
    HEIGHT,
    WIDTH,
    K,
    add_robot_poses,
    flanges_seeing,
    make_synthetic_session,
    solve_stored_handeye,
)
from vantage.core.camera_model import CameraModel
from vantage.store.models import Session as SessionRow


def _rz(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _motion(kind: str, i: int) -> np.ndarray:
    """base_from_flange (4, 4), mm, of stop number i under a degenerate motion."""
    T = np.eye(4)
    T[:3, 3] = (400.0 + 40.0 * i, 100.0 * (i % 3), 300.0 + 25.0 * (i % 2))
    if kind == "rotation_about_z_only":
        T[:3, :3] = _rz(15.0 * i)
    elif kind == "one_pose_at_every_stop":
        T[:3, 3] = (500.0, 0.0, 300.0)
    elif kind == "one_stop_at_z_1e15":
        T[:3, :3] = _rz(15.0 * i) @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
        if i == 2:
            T[2, 3] = 1e15
    return T  # "pure_translations": identity rotation


MOTIONS = ["rotation_about_z_only", "pure_translations", "one_pose_at_every_stop", "one_stop_at_z_1e15"]


@pytest.mark.parametrize("kind", MOTIONS)
def test_every_page_answers_for_a_degenerate_robot_motion(client, db_factory, migrated, kind: str) -> None:
    truth = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2"))
    sid = truth.session_id
    model = CameraModel(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], dist=DIST, dist_model="k1k2p1p2k3",
                        image_size=(WIDTH, HEIGHT))
    with db_factory() as db, db.begin():
        session = db.get(SessionRow, sid)
        assert session is not None
        session.robot_name = f"degenerate {kind}"
        add_robot_poses(session, {stop: _motion(kind, i) for i, stop in enumerate(truth.all_stops())})
        db.flush()
        results = []
        for loc in session.locations:
            solve_stored_handeye(loc, BOARD, model)
            assert loc.hand_eye is not None
            results.append(loc.hand_eye.result)
    # the case must exercise what broke the page: at least one solver failed, or the whole solve refused
    assert any("message" in r or any(not s["ok"] for s in r["solvers"].values()) for r in results), results
    if kind in ("rotation_about_z_only", "pure_translations", "one_pose_at_every_stop"):
        # refused before solving, with the banner's verdict and the one action that would help
        for r in results:
            assert "message" in r and r["verdict"]["verdict"] == "insufficient motion", r
            assert "tilt the flange" in r["verdict"]["action"]

    pages = {
        "session page": client.app.url_path_for("session_page", session_id=str(sid)),
        "viewer page": client.app.url_path_for("session_viewer_page", session_id=str(sid)),
        "sessions page": client.app.url_path_for("sessions_page"),
        "placements page": client.app.url_path_for("placements_page"),
        "report": f"/api/v1/sessions/{sid}/report",
        "session": f"/api/v1/sessions/{sid}",
        "placements": "/api/v1/placements",
        "placements.csv": "/api/v1/placements.csv",
        "export": f"/api/v1/sessions/{sid}/export.zip",
        "recording": f"/api/v1/sessions/{sid}/recording.rrd",
    }
    for name, url in pages.items():
        r = client.get(url)
        assert r.status_code == 200, (name, r.status_code, r.text[:2000])
    page = client.get(pages["session page"]).text
    assert 'id="handeye"' in page
    for r in results:
        for s_name, s in r.get("solvers", {}).items():
            if not s["ok"]:
                assert s_name in page and "failed" in page


def test_a_consistent_robot_shows_the_frames_exports_checks_and_verdict(client, db_factory, migrated) -> None:
    """Robot poses that agree with the camera's (base = world, the board 100 mm off the flange): the page shows
    the camera's rotation as rpy, quaternion and 4×4 beside its position, the exports and the checks."""
    truth = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2"))
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = _rz(20.0), (10.0, -20.0, 100.0)
    model = CameraModel(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], dist=DIST, dist_model="k1k2p1p2k3",
                        image_size=(WIDTH, HEIGHT))
    with db_factory() as db, db.begin():
        session = db.get(SessionRow, truth.session_id)
        assert session is not None
        add_robot_poses(session, flanges_seeing(truth, X))
        db.flush()
        for loc in session.locations:
            solve_stored_handeye(loc, BOARD, model)
        h = session.locations[0].hand_eye.result
    assert "message" not in h, h
    assert h["verdict"]["verdict"] in ("good", "poor data", "insufficient motion")
    page = client.get(f"/sessions/{truth.session_id}").text
    assert "handeye-verdict" in page and "roll, pitch, yaw" in page and "quaternion x, y, z, w" in page
    assert "&lt;origin xyz=" in page and "static_transform_publisher" in page and "base_link" in page
    assert "pose direction and units" in page and "image–pose pairing" in page
    assert ("Split-half cross-validation" in page) == (h.get("split_half") is not None)
