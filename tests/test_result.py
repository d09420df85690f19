"""A location's typed result without a database: solved from seeded synthetic corners, written into
(transient) ORM rows and read back equal; the zero bracket of ΔY against its closed form."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from bench import corner_sim

from vantage.core import prediction as pred
from vantage.core.calibration import CalibrationOptions
from vantage.core.result import LocationResult, ViewResult
from vantage.core.rotation import matrix_from_rvec
from vantage.services import analysis
from vantage.store.models import CameraLocation
from vantage.store.results import location_result, put_location_result, registration_of, registration_row


def _solved(exclude: tuple[str, ...] = (), failures: dict[str, str] | None = None) -> LocationResult:
    sc = corner_sim.scene(4)
    views = corner_sim.draw_views(sc, 1, 11)
    corners = {v.name: v.image_points_px for v in views}
    for stop in failures or {}:
        corners.pop(stop)
    return analysis.solve_location("LOC2", sc.board, corners, sc.model.image_size, failures or {},
                                   CalibrationOptions(), exclude=list(exclude), resample=4)


def test_result_to_rows_and_back_is_equal() -> None:
    stops = sorted(v.name for v in corner_sim.draw_views(corner_sim.scene(4), 1, 11))
    result = _solved(exclude=(stops[1],), failures={stops[0]: "not_found: no board"})
    assert {v.stop for v in result.views} == set(stops)
    assert not result.view(stops[0]).detected and result.view(stops[1]).excluded
    location = CameraLocation(label="LOC2", d_mm=300.0, is_reference=False)  # transient: no database
    put_location_result(location, result)
    back = location_result(location)
    assert back == result  # every field, arrays exactly (JSON lists of floats read back exactly)
    assert back.replicates is None and result.replicates is not None  # σ stored, replicates not
    # The comparison can fail: one Δy changed by a micrometre is a different result.
    v = result.used_views()[0]
    changed = dataclasses.replace(result, views=tuple(dataclasses.replace(w, delta_y_mm=(w.delta_y_mm or 0.0) + 1e-3)
                                                      if w.stop == v.stop else w for w in result.views))
    assert changed != result
    # Written twice (a re-solve) the rows are updated in place, not duplicated.
    put_location_result(location, result)
    assert len(location.views) == len(stops) and location_result(location) == result


def test_result_fields_carry_their_frames() -> None:
    result = _solved()
    v = result.used_views()[0]
    T = v.cam_from_board
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    assert np.allclose(T[:3, 3], v.tvec_mm)
    # corners_cam_mm are the labelled corners p1…p4 in the camera frame, Δy = (y1 + y2) − (y3 + y4) (eq. 1).
    assert v.corners_cam_mm is not None and v.delta_y_mm is not None
    y = v.corners_cam_mm[:, 1]
    assert v.delta_y_mm == pytest.approx((y[0] + y[1]) - (y[2] + y[3]), abs=1e-12)
    dys = [u.delta_y_mm for u in result.used_views()]
    assert result.delta_y_mean_mm == pytest.approx(np.mean(dys)) and result.delta_y_sum_mm == pytest.approx(np.sum(dys))
    with pytest.raises(ValueError, match="no board pose"):
        _ = ViewResult(stop="99", detected=False).cam_from_board


def test_zero_bracket_interpolates_between_the_sign_change() -> None:
    # ΔY(d) = 50·sin((700 − d)/600): zero at d = 700, between the locations at 600 and 900.
    rows = [pred.LocationDeltaY(f"L{i}", d, 50 * np.sin((700.0 - d) / 600.0))
            for i, d in enumerate([900.0, 0.0, 300.0, 600.0, 1200.0])]  # any order: sorted by d
    b = pred.zero_bracket(rows)
    assert b is not None and b.between == ("L3", "L0")
    ya, yb = 50 * np.sin(100 / 600), 50 * np.sin(-200 / 600)
    assert b.d_mm == pytest.approx(600 + 300 * ya / (ya - yb), abs=1e-9)
    assert abs(b.d_mm - 700.0) < 5.0  # the chord's zero is near the sine's
    assert b.f_mm_per_mm == pytest.approx((yb - ya) / 300.0)
    assert pred.zero_bracket([pred.LocationDeltaY("a", 0.0, 1.0), pred.LocationDeltaY("b", 100.0, 2.0)]) is None
    exact = pred.zero_bracket([pred.LocationDeltaY("a", 0.0, -1.0), pred.LocationDeltaY("b", 100.0, 0.0),
                               pred.LocationDeltaY("c", 200.0, 1.0)])
    assert exact is not None and exact.d_mm == pytest.approx(100.0)  # a location at exactly ΔY = 0


def test_registration_to_a_row_and_back() -> None:
    """tracker_from_cam and its per-stop errors survive the row (R through its Z-Y-X angles, to rounding)."""
    result = _solved()
    rng = np.random.default_rng(3)
    centres = analysis.centres_by_stop(corner_sim.scene(4).board, result.views)
    angle = np.array([0.2, -0.4, 1.1])
    R, t = matrix_from_rvec(angle), np.array([1200.0, -300.0, 850.0])
    tracker = {s: R @ c + t + rng.normal(0, 0.05, 3) for s, c in centres.items()}
    r = analysis.register_location(corner_sim.scene(4).board, result, tracker)
    assert r is not None and not r.degenerate
    back = registration_of(registration_row(r))
    assert back.stops == r.stops and back.method == r.method
    np.testing.assert_allclose(back.R, r.R, atol=1e-12)
    np.testing.assert_array_equal(back.t_mm, r.t_mm)
    np.testing.assert_array_equal(back.errors_mm, r.errors_mm)
    assert back.overall_mm == r.overall_mm and back.rms_mm == r.rms_mm and back.loo_overall_mm == r.loo_overall_mm
