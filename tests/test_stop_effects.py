"""ΔY over one stop set (`vantage.core.stop_effects`): a missing view must not move the answer silently."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import select

from tests.sessions_support import wait_for_job
from vantage.core.prediction_crossing import normal_quantile
from vantage.core.stop_effects import stop_set_delta_y
from vantage.errors import InvalidInputError
from vantage.services import report as report_svc
from vantage.services.report import build_report
from vantage.store.models import CameraLocation, View


def _table(a: dict[str, float], b: dict[str, float], noise: float = 0.0, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    return {label: {s: al + bs + rng.normal(0, noise) for s, bs in b.items()} for label, al in a.items()}


def test_a_missing_stop_is_filled_by_the_stop_effects_not_by_the_other_stops() -> None:
    a = {"LOC1": 12.0, "LOC2": 3.0, "LOC3": -7.5}
    b = {"01": 4.0, "02": -1.0, "03": 9.0, "04": -6.0, "05": 0.5}
    full = _table(a, b)
    truth = {label: float(np.mean(list(row.values()))) for label, row in full.items()}
    gap = {k: dict(v) for k, v in full.items()}
    del gap["LOC2"]["03"]
    ss = stop_set_delta_y(gap)
    assert ss.method == "stop effects" and ss.missing == {"LOC1": (), "LOC2": ("03",), "LOC3": ()}
    assert ss.stops == tuple(sorted(b))
    for label in a:
        assert ss.delta_y_mm[label] == pytest.approx(truth[label], abs=1e-9)
    # the plain mean over the remaining views is off by the missing stop's effect
    plain = float(np.mean(list(gap["LOC2"].values())))
    assert abs(plain - truth["LOC2"]) > 1.0
    assert ss.residual_sd_mm == pytest.approx(0.0, abs=1e-9) and ss.sigma_added_mm["LOC1"] == 0.0


def test_the_added_sigma_covers_what_the_model_cannot_see() -> None:
    a = {"LOC1": 12.0, "LOC2": 3.0, "LOC3": -7.5, "LOC4": -15.0}
    b = {f"{k:02d}": v for k, v in enumerate([4.0, -1.0, 9.0, -6.0, 0.5, 2.0, -3.0, 1.0])}
    misses = []
    for seed in range(200):
        full = _table(a, b, noise=0.2, seed=seed)
        truth = float(np.mean(list(full["LOC3"].values())))
        del full["LOC3"]["02"]
        ss = stop_set_delta_y(full)
        misses.append(abs(ss.delta_y_mm["LOC3"] - truth) / ss.sigma_added_mm["LOC3"])
    # a 1σ band: about 68 % of the draws within it (binomial sd over 200 draws ≈ 3.3 %)
    assert 0.55 < float(np.mean(np.array(misses) < 1.0)) < 0.85, np.mean(np.array(misses) < 1.0)


def test_without_residual_freedom_the_common_stops_are_used_and_named() -> None:
    ss = stop_set_delta_y({"LOC1": {"01": 1.0, "02": 3.0}, "LOC2": {"01": 0.0}})
    assert ss.method == "common stops" and ss.stops == ("01",) and ss.left_out == ("02",)
    assert ss.delta_y_mm == {"LOC1": 1.0, "LOC2": 0.0}
    with pytest.raises(InvalidInputError, match="LOC2"):
        stop_set_delta_y({"LOC1": {"01": 1.0}, "LOC2": {}})


@pytest.mark.slow
@pytest.mark.parametrize("naive", [False, True])
def test_on_renders_removing_any_one_view_moves_d0_by_less_than_its_sigma(client, simulated, migrated, db_factory,
                                                                          monkeypatch, naive) -> None:
    """Every view in turn left out of the ΔY comparison (marked excluded, its location's ΔY the mean of the views
    left, without a re-solve: only the stop set changes): the recommended d0 moves by less than its reported σ
    and the caveat names the stop. `naive`: the same with each location's own mean (no common stop set), which
    this scene must fail — so the test can."""
    _, zip_path = simulated(locations=4, stops=6)
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", zip_path.read_bytes(), "application/zip")})
    assert r.status_code == 202 and wait_for_job(client, r.json()["job_url"])["status"] == "done"
    sid = r.json()["session_id"]
    with db_factory() as db:
        base = build_report(db, sid).recommendation
        assert base is not None and base.interval_mm is not None and base.stops_left_out is None
        views = db.scalars(select(View).join(CameraLocation).where(CameraLocation.session_id == sid)).all()
        moved = []
        for view in views:
            view.excluded = True
            loc = db.get(CameraLocation, view.location_id)
            stored = loc.delta_y_mean_mm
            # what a re-solve stores: the mean over the views left (the calibration's own change aside)
            loc.delta_y_mean_mm = float(np.mean([v.delta_y_mm for v in loc.views if v.detected and not v.excluded]))
            db.flush()
            db.expire_all()
            if naive:
                monkeypatch.setattr(report_svc, "stop_set", lambda session: None)
            rec = build_report(db, sid).recommendation
            monkeypatch.undo()
            assert rec is not None and rec.interval_mm is not None
            lo, hi = rec.interval_mm
            sigma = (hi - lo) / (2 * normal_quantile(rec.confidence))
            label = db.get(CameraLocation, view.location_id).label
            if not naive:
                assert any(f"{label} lacks stop {view.stop_id}" in c for c in rec.conflicts), rec.conflicts
                assert rec.stops_left_out is not None and rec.stops_left_out.missing == {label: [view.stop_id]}
            assert rec.d_mm is not None and base.d_mm is not None
            moved.append((abs(rec.d_mm - base.d_mm) / sigma, label, view.stop_id))
            view = db.get(View, view.id)
            view.excluded = False
            db.get(CameraLocation, view.location_id).delta_y_mean_mm = stored
            db.flush()
            db.expire_all()
        db.rollback()
    assert len(moved) == 24
    if naive:  # the plain mean over each location's own views: the stop set moves d0 by many σ
        assert max(moved)[0] > 3.0, sorted(moved)[-3:]
    else:
        assert max(moved)[0] < 1.0, sorted(moved)[-3:]
