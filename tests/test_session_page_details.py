"""The session page: renaming through the API, verdicts that do not contradict themselves, what the
registration's geometry allows, which export formats can carry a model, and distinct simulated names."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr

from tests.factories import make_synthetic_session
from vantage.api import security
from vantage.api.app import create_app
from vantage.core import quality
from vantage.core import registration as reg_core
from vantage.core.simulate import Scenario, build_scene, with_overrides
from vantage.core.simulate.writer import session_json
from vantage.services import location_details
from vantage.settings import Settings
from vantage.store.models import CameraLocation
from vantage.store.models import Session as SessionRow

TOKEN = "s3cret-token-for-the-tests-0123456789"
ORIGIN = "http://testserver"


# --- rename and notes ---------------------------------------------------------------------------------------


def test_patch_renames_and_edits_notes_and_the_store_has_it(client, db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir, name="old name").session_id
    url = client.app.url_path_for("update_session", session_id=str(sid))
    r = client.patch(url, json={"name": "  rail test 7  "})
    assert r.status_code == 200, r.text
    assert r.json()["name"] == "rail test 7" and r.json()["id"] == sid
    r = client.patch(url, json={"notes": "refocused\nafter stop 04"})
    assert r.status_code == 200 and r.json()["notes"] == "refocused\nafter stop 04"
    with db_factory() as db:
        row = db.get(SessionRow, sid)
        assert row is not None and (row.name, row.notes) == ("rail test 7", "refocused\nafter stop 04")
    assert client.get(f"/sessions/{sid}").text.count("rail test 7") >= 2  # the page's title and heading


@pytest.mark.parametrize("body", [{"name": ""}, {"name": "   "}, {"name": "x" * 201}, {"name": "a\x00b"},
                                  {"name": "tab\there"}, {"notes": "nul\x00"}, {"title": "x"}, {"name": 7}])
def test_patch_refuses_bad_names_and_notes_and_changes_nothing(client, db_factory, migrated, body) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir, name="kept").session_id
    r = client.patch(f"/api/v1/sessions/{sid}", json=body)
    assert r.status_code == 422, r.text
    with db_factory() as db:
        assert db.get(SessionRow, sid).name == "kept"


def test_patch_of_a_missing_session_is_404(client) -> None:
    r = client.patch("/api/v1/sessions/4242", json={"name": "x"})
    assert r.status_code == 404 and "session 4242 does not exist" in r.json()["detail"]


@pytest.fixture
def guarded(migrated: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(migrated.model_copy(update={"token": SecretStr(TOKEN)})),
                    follow_redirects=False) as c:
        yield c


def test_cookie_patch_and_delete_need_the_csrf_header_from_this_origin(guarded, db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir, name="guarded").session_id
    r = guarded.post("/login", data={"token": TOKEN, "next": "/"}, headers={"Origin": ORIGIN})
    assert r.status_code == 303
    url = f"/api/v1/sessions/{sid}"
    assert guarded.patch(url, json={"name": "x"}, headers={"Origin": ORIGIN}).status_code == 403
    assert guarded.delete(url, headers={"Origin": ORIGIN}).status_code == 403
    other = {"X-Requested-With": security.CSRF_HEADER_VALUE, "Origin": "http://evil.example"}
    assert guarded.patch(url, json={"name": "x"}, headers=other).status_code == 403
    ok = {"X-Requested-With": security.CSRF_HEADER_VALUE, "Origin": ORIGIN}
    assert guarded.patch(url, json={"name": "renamed"}, headers=ok).status_code == 200
    with db_factory() as db:
        assert db.get(SessionRow, sid).name == "renamed"


# --- verdicts ------------------------------------------------------------------------------------------------


PARAMS = {"fx": 1650.0, "fy": 1650.0, "cx": 640.0, "cy": 480.0}


def _counts(cells: int) -> np.ndarray:
    counts = np.zeros((10, 10), dtype=np.int64)
    counts.flat[:cells] = 5
    return counts


def test_coverage_and_few_views_are_advice_while_the_sigma_checks_pass() -> None:
    std = {k: 0.002 * v / 3 for k, v in PARAMS.items()}  # 3σ = 0.2 % of each value
    checks = {c.name: c for c in quality.judge(0.03, PARAMS, std, _counts(33), 6)}
    assert checks["coverage"].status == "advice" and checks["coverage"].kind == "advice"
    assert checks["n_views"].status == "advice"
    assert all(c.status == "good" for n, c in checks.items() if n not in ("coverage", "n_views"))
    # Every message states the measured value and the limit; advice says what to do.
    assert "33 of 100" in checks["coverage"].message and "75 %" in checks["coverage"].message
    assert "6 views" in checks["n_views"].message and "10 recommended" in checks["n_views"].message
    assert "0.20 %" in checks["n_views"].message and "limit 5 %" in checks["n_views"].message
    assert "σ of the intrinsics are large" not in checks["n_views"].message
    assert "within their limits" in checks["n_views"].action and "heatmap" in checks["coverage"].action
    assert "0.030 px" in checks["rms_px"].message and "0.5 px limit" in checks["rms_px"].message


def test_few_views_are_bad_when_a_sigma_check_fails_and_the_rms_limit_still_decides() -> None:
    std = {k: 0.08 * v / 3 for k, v in PARAMS.items()}  # 3σ = 8 %
    checks = {c.name: c for c in quality.judge(0.7, PARAMS, std, _counts(90), 4)}
    assert checks["conf_fx"].status == "bad" and "8.00 %" in checks["conf_fx"].message and checks["conf_fx"].action
    assert checks["n_views"].status == "bad" and "8.00 %" in checks["n_views"].message
    assert "not determined well enough" in checks["n_views"].action
    assert checks["rms_px"].status == "bad" and "exclude the worst views" in checks["rms_px"].action
    assert checks["coverage"].status == "good" and checks["coverage"].action == ""


def test_the_report_rejudges_a_stored_verdict_with_todays_wording(db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1",)).session_id
    old = {"ok": False, "coverage_counts": _counts(40).tolist(), "warnings": [],
           "checks": [{"name": "n_views", "value": 6.0, "threshold": 10.0, "status": "bad",
                       "message": "6 views (10–20 recommended); σ of the intrinsics are large"}]}
    with db_factory() as db, db.begin():
        loc = db.query(CameraLocation).filter_by(session_id=sid).one()
        assert loc.calibration is not None
        loc.calibration.verdict = old
        loc.calibration.std = {"fx": 1.0, "fy": 1.0, "cx": 1.5, "cy": 1.5}
    with db_factory() as db:
        loc = db.query(CameraLocation).filter_by(session_id=sid).one()
        judged = location_details.calibration_checks(loc.calibration, loc.n_views)
    assert judged is not None and judged["status"] == "advice"
    names = {c["name"]: c for c in judged["checks"]}
    assert names["n_views"]["status"] == "advice" and "σ of the intrinsics are large" not in names["n_views"]["message"]
    assert names["coverage"]["value"] == pytest.approx(0.40)


# --- registration geometry and export formats ----------------------------------------------------------------


def test_collinearity_sentence_and_weak_rotation_sigma() -> None:
    ratio, note = reg_core.collinearity([1000.0, 5.0, 1.0])
    assert ratio == pytest.approx(0.005) and "not observable" in note and "Move the robot" in note
    ratio, note = reg_core.collinearity([400.0, 180.0, 0.0])
    assert ratio == pytest.approx(0.45) and "above the 0.01" in note and "plane" in note
    rng = np.random.default_rng(1)
    c = np.column_stack([np.linspace(-500, 500, 12), rng.normal(0, 100, 12), rng.normal(0, 60, 12)])
    r = reg_core.register(c, c + rng.normal(0, 0.05, c.shape), method="svd")
    assert reg_core.weak_rotation_sd_deg(r.errors_mm, r.singular_values_mm) == r.weak_rotation_sd_deg
    assert reg_core.weak_rotation_sd_deg(r.errors_mm[:3], r.singular_values_mm) is None


def test_export_formats_say_which_can_carry_the_model(db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1",)).session_id
    from vantage.services import analysis

    with db_factory() as db, db.begin():
        loc = db.query(CameraLocation).filter_by(session_id=sid).one()
        board = analysis.board_from_spec(loc.session.board_spec)
        plain = {f["format"]: f for f in location_details.export_formats(loc, board)}
        assert all(f["ok"] for f in plain.values()), plain  # k1 k2 only: every format carries it
        assert any("per-view extrinsics" in x for x in plain["ros"]["loses"])
        assert plain["opencv"]["loses"] == []
        assert loc.calibration is not None
        loc.calibration.dist = [-0.05, 0.01, 0.0, 0.0, 0.02]  # k3 ≠ 0
        db.flush()
        with_k3 = {f["format"]: f for f in location_details.export_formats(loc, board)}
    assert not with_k3["kalibr"]["ok"] and "k3=0.02" in with_k3["kalibr"]["reason"]
    assert with_k3["opencv"]["ok"] and with_k3["mrcal"]["ok"]


def test_the_download_of_a_format_that_cannot_carry_the_model_names_why(client, db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1",)).session_id
    with db_factory() as db, db.begin():
        loc = db.query(CameraLocation).filter_by(session_id=sid).one()
        assert loc.calibration is not None
        loc.calibration.dist = [-0.05, 0.01, 0.0, 0.0, 0.02]
    report = client.get(f"/api/v1/sessions/{sid}/report").json()
    offered = [f["format"] for f in report["locations"][0]["export_formats"] if f["ok"]]
    assert "kalibr" not in offered
    page = client.get(f"/sessions/{sid}").text
    assert "format=kalibr" not in page and "not kalibr: Kalibr radtan cannot carry distortion coefficient(s) k3" in page
    for fmt in offered:
        assert client.get(f"/api/v1/sessions/{sid}/locations/LOC1/calibration?format={fmt}").status_code == 200


# --- simulated names ------------------------------------------------------------------------------------------


def test_simulated_sessions_get_distinct_default_names() -> None:
    names = set()
    for seed, path, locations in ((4, "pickplace", 3), (5, "pickplace", 3), (4, "linear", 3), (4, "pickplace", 4)):
        scene = build_scene(with_overrides(Scenario(), locations=locations, stops=5, path=path,
                                           image_size=(640, 480)), seed)
        names.add(session_json(scene)["name"])
    assert len(names) == 4, names
    assert "Simulated pickplace path, 3 locations × 5 stops, seed 4" in names
    named = with_overrides(Scenario(), locations=2, stops=3, image_size=(640, 480))
    named.name = "my rail"
    assert session_json(build_scene(named, 1))["name"] == "my rail"


def test_id_columns_in_the_lists(client, db_factory, migrated) -> None:
    sid = make_synthetic_session(db_factory, migrated.data_dir).session_id
    sessions = client.get("/").text
    assert "<th>ID</th><th>Session</th>" in sessions and f'<td class="id">{sid}</td>' in sessions
    placements = client.get("/placements").text
    assert "<th>Session ID</th>" in placements and placements.count(f'<td class="id">{sid}</td>') == 3
