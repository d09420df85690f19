"""The report reads documents an earlier version stored (the analysis options, the registration's stops, the
hand-eye result, the stored uncertainty, the filter study): a key the current models do not name is left out
and logged, so the session keeps its report (same bytes), while the report's own code and the API's input
still refuse an unknown key."""

from __future__ import annotations

import copy
import logging
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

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
from vantage.core.filters import FilterSpec
from vantage.services import analysis
from vantage.services.report_base import read_stored
from vantage.services.report_model import HandEyeReport, SessionAnalysis, Uncertainty
from vantage.store.models import Session as SessionRow
from vantage.store.results import apply_filters

MODEL = CameraModel(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], dist=DIST, dist_model="k1k2p1p2k3",
                    image_size=(WIDTH, HEIGHT))

CONSISTENCY = {"label": "LOC1", "own": {"fx": 800.0}, "shared": {"fx": 800.5}, "z": {"fx": 0.4}, "worst": "fx",
               "worst_z": 0.4, "flagged": False, "limit_sigmas": 3.0, "message": "consistent"}


def _with(doc: dict[str, Any], **extra: Any) -> dict[str, Any]:
    """A deep copy of `doc` with `extra` keys added (a new object, so the JSON column is written)."""
    return {**copy.deepcopy(doc), **extra}


def _stored_session(db_factory: Any, data_dir: Any) -> int:
    """A synthetic session whose LOC1 has the stored documents the report reads: analysis options, a
    registration, a hand-eye result (robot poses consistent with the board), an uncertainty and a filter study
    of its images (each stop's image twice, a static burst)."""
    truth = make_synthetic_session(db_factory, data_dir, locations=("LOC1", "LOC2"))
    X = np.eye(4)
    X[:3, 3] = (10.0, -20.0, 100.0)
    with db_factory() as db, db.begin():
        session = db.get(SessionRow, truth.session_id)
        assert session is not None
        session.analysis = {"intrinsics": "per_location", "registration": "svd", "detector": "sb"}
        add_robot_poses(session, flanges_seeing(truth, X))
        db.flush()
        loc = next(x for x in session.locations if x.label == "LOC1")
        solve_stored_handeye(loc, BOARD, MODEL)
        loc.uncertainty = {"intrinsics_mode": "per_location", "n_views": loc.n_views, "consistency": CONSISTENCY}
        bursts = {label: [p, p] for (lb, label), p in truth.image_paths.items() if lb == "LOC1"}
        apply_filters(loc, analysis.filter_study(BOARD, MODEL, bursts, truth.tracker_mm,
                                                 candidates=(FilterSpec("mean", 1), FilterSpec("mean", 2))))
    return truth.session_id


def _plant_unknown_keys(db_factory: Any, sid: int) -> None:
    """Every stored document of LOC1 and the session gains a key no model names, at the top and one level in."""
    with db_factory() as db, db.begin():
        session = db.get(SessionRow, sid)
        assert session is not None
        session.analysis = _with(session.analysis, old_option="gone")
        loc = next(x for x in session.locations if x.label == "LOC1")
        assert loc.calibration is not None and loc.hand_eye is not None and loc.filter_study is not None
        assert loc.uncertainty is not None and loc.registrations
        reg = loc.registrations[0]
        reg.per_stop = [{**reg.per_stop[0], "old_stop_figure": 1.0}, *copy.deepcopy(reg.per_stop[1:])]
        he = _with(loc.hand_eye.result, old_handeye_key=[1, 2])
        he["solvers"] = {name: {**s, "old_solver_key": True} for name, s in he["solvers"].items()}
        loc.hand_eye.result = he
        fs = _with(loc.filter_study, old_study_key="x")
        fs["rows"] = [{**fs["rows"][0], "old_row_key": 0}, *fs["rows"][1:]]
        loc.filter_study = fs
        u = _with(loc.uncertainty, old_sigma_mm=0.1)
        u["consistency"] = {**u["consistency"], "old_consistency_key": 2}
        loc.uncertainty = u


def test_a_stored_document_with_an_unknown_key_still_gives_the_report(client, db_factory, migrated,
                                                                       caplog: pytest.LogCaptureFixture) -> None:
    sid = _stored_session(db_factory, migrated.data_dir)
    url = f"/api/v1/sessions/{sid}/report"
    before = client.get(url)
    assert before.status_code == 200, before.text
    loc1 = next(loc for loc in before.json()["locations"] if loc["label"] == "LOC1")
    assert loc1["handeye"] and "message" not in loc1["handeye"] and loc1["filters"]["rows"]
    assert loc1["uncertainty"]["consistency"]["label"] == "LOC1"

    _plant_unknown_keys(db_factory, sid)
    with caplog.at_level(logging.WARNING, logger="vantage.services.report_base"):
        after = client.get(url)
    assert after.status_code == 200, after.text
    assert after.content == before.content  # the unknown keys are left out, nothing else changes
    logged = "\n".join(r.getMessage() for r in caplog.records if r.name == "vantage.services.report_base")
    for key, where in [("old_option", "the analysis options"),
                       ("old_stop_figure", "the registration of location LOC1"),
                       ("old_handeye_key", "the hand-eye result of location LOC1"),
                       ("old_solver_key", "the hand-eye result of location LOC1"),
                       ("old_study_key", "the filter study of location LOC1"),
                       ("old_row_key", "the filter study of location LOC1"),
                       ("old_sigma_mm", "the uncertainty of location LOC1"),
                       ("old_consistency_key", "the uncertainty of location LOC1")]:
        assert any(key in line and line.startswith(where) for line in logged.splitlines()), (key, logged)
    # the HTML document reads the same report
    assert client.get(client.app.url_path_for("get_report_html", session_id=str(sid))).status_code == 200


def test_the_report_code_and_the_api_still_refuse_an_unknown_key(client, db_factory, migrated) -> None:
    # built by the report's own code (keywords or a plain validation): a key without its field is an error
    with pytest.raises(ValidationError, match="old_option"):
        SessionAnalysis.model_validate({"intrinsics": "shared", "old_option": 1})
    with pytest.raises(ValidationError, match="old_option"):
        SessionAnalysis(intrinsics="shared", old_option=1)  # type: ignore[call-arg]
    # read as stored: the key is dropped, the declared fields are still checked
    assert read_stored(SessionAnalysis, {"intrinsics": "shared", "old_option": 1}, "test").intrinsics == "shared"
    with pytest.raises(ValidationError, match="n_views"):
        read_stored(Uncertainty, {"n_views": "many", "old": 1}, "test")
    with pytest.raises(ValidationError, match="n_stops"):
        read_stored(HandEyeReport, {"n_stops": [], "old": 1}, "test")
    # the API's input: a body with an unknown key is a 422 naming it, and nothing is written
    truth = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1",))
    r = client.patch(f"/api/v1/sessions/{truth.session_id}", json={"name": "renamed", "old_field": 1})
    assert r.status_code == 422 and "old_field" in r.text
    with db_factory() as db:
        session = db.get(SessionRow, truth.session_id)
        assert session is not None and session.name == "synthetic rail"


def test_a_fresh_imports_report_reads_its_stored_documents_without_leaving_anything_out(
        client, imported_session, caplog: pytest.LogCaptureFixture) -> None:
    # Every document the import just stored is named by the current models: nothing is left out, nothing logged.
    # (A location's own verdict sits in a `Verdict | NoVerdict` union; pydantic tries both members, and the empty
    # one used to drop — and log — every key of a full verdict as "stored by another version".)
    with caplog.at_level(logging.WARNING, logger="vantage.services.report_base"):
        r = client.get(f"/api/v1/sessions/{imported_session.session_id}/report")
        assert r.status_code == 200, r.text
    assert any(loc["uncertainty"] for loc in r.json()["locations"])
    assert [rec.getMessage() for rec in caplog.records if rec.name == "vantage.services.report_base"] == []


def test_a_stored_verdict_missing_a_field_is_an_error_not_an_empty_verdict() -> None:
    from vantage.services.report_study_model import NoVerdict, OwnIntrinsics, Verdict

    verdict = {"notes": [], "ok": True, "checks": [], "coverage_counts": [[1]], "worst_views": [], "warnings": []}
    own = {"fx": 800.0, "fy": 800.0, "cx": 320.0, "cy": 240.0, "std": {}, "std_resampled": None, "rms_px": 0.2}
    assert isinstance(read_stored(OwnIntrinsics, {**own, "verdict": verdict}, "t").verdict, Verdict)
    assert isinstance(read_stored(OwnIntrinsics, {**own, "verdict": {}}, "t").verdict, NoVerdict)
    with pytest.raises(ValidationError, match="ok"):
        read_stored(OwnIntrinsics, {**own, "verdict": {k: v for k, v in verdict.items() if k != "ok"}}, "t")
