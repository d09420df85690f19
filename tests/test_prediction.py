"""The location predictor (eq. 4) against the paper's Tables V and VI, and the least-squares line."""

from __future__ import annotations

import csv
from decimal import Decimal

import numpy as np
import pytest

from tests.conftest import shared_path
from vantage.core.prediction import (
    LocationDeltaY,
    f_per_cm,
    f_per_mm,
    fit_line,
    predict_delta_y,
    predict_locations,
    two_point_f,
    zero_crossing_d,
)
from vantage.core.tables import read_locations
from vantage.errors import DegenerateGeometryError, InvalidInputError


def _rows(name: str) -> list[dict[str, str]]:
    with shared_path("paper", name).open(newline="") as fh:
        return list(csv.DictReader(fh))


def _decimals(printed: str) -> int:
    """Number of decimals the paper printed in a cell ('2.15566' → 5, '53' → 0)."""
    return max(0, -Decimal(printed).as_tuple().exponent)


def _same_to_printed(value: float, printed: str) -> bool:
    return round(value, _decimals(printed)) == float(printed)


def test_printed_digit_comparison_can_fail() -> None:
    assert _same_to_printed(2.155660377, "2.15566")
    assert not _same_to_printed(2.15567, "2.15566")
    assert not _same_to_printed(-0.7169811, "-0.71")


def test_table_v_two_point_reproduces_every_printed_cell() -> None:
    """Table V: f = (46.25 − 84.25)/53 per cm at full precision from LOC1 (reference) and LOC2."""
    rows = _rows("table5_prediction.csv")
    ref = float(rows[0]["reference_dY_mm"])
    loc2 = next(r for r in rows if r["location"] == "LOC2")
    f = two_point_f(ref, float(loc2["measured_dY_mm"]), float(loc2["d_cm"]) * 10.0)
    assert f_per_cm(f) == pytest.approx(-38.0 / 53.0, rel=1e-15)
    mismatches = []
    for r in rows:
        pred = float(predict_delta_y(float(r["reference_dY_mm"]), f, float(r["d_cm"]) * 10.0))
        if not _same_to_printed(f_per_cm(f), r["f_mm_per_cm"]):
            mismatches.append((r["location"], "f", f_per_cm(f), r["f_mm_per_cm"]))
        if not _same_to_printed(pred, r["predicted_dY_mm"]):
            mismatches.append((r["location"], "predicted", pred, r["predicted_dY_mm"]))
    assert mismatches == []


def test_table_v_with_the_printed_f_does_not_reproduce_it() -> None:
    """Why full precision matters: the rounded −0.717 misses the printed LOC5 prediction by 0.03 mm."""
    rows = _rows("table5_prediction.csv")
    loc5 = next(r for r in rows if r["location"] == "LOC5")
    pred = float(predict_delta_y(84.25, f_per_mm(-0.717), float(loc5["d_cm"]) * 10.0))
    assert not _same_to_printed(pred, loc5["predicted_dY_mm"])


def test_table_v_optimum_is_117_5_cm() -> None:
    f = two_point_f(84.25, 46.25, 530.0)
    d0_cm = zero_crossing_d(84.25, f) / 10.0
    assert round(d0_cm, 1) == 117.5
    assert float(predict_delta_y(84.25, f, d0_cm * 10.0)) == pytest.approx(0.0, abs=1e-12)


def test_table_vi_given_f_reproduces_every_printed_cell() -> None:
    """Table VI: the printed f = −0.88 per cm used as given (no second location yields it exactly)."""
    rows = _rows("table6_prediction_second_scenario.csv")
    mismatches = []
    for r in rows:
        f = f_per_mm(float(r["f_mm_per_cm"]))
        pred = float(predict_delta_y(float(r["reference_dY_mm"]), f, float(r["d_cm"]) * 10.0))
        if not _same_to_printed(pred, r["predicted_dY_mm"]):
            mismatches.append((r["location"], pred, r["predicted_dY_mm"]))
    assert mismatches == []


def test_table_vi_f_is_not_a_full_precision_two_point_f() -> None:
    """The f of Table VI is −0.88 rounded: LOC4's two-point f is −0.8757, and using it fails the table."""
    rows = {r["location"]: r for r in _rows("table6_prediction_second_scenario.csv")}
    f4 = two_point_f(53.75, -21.125, 855.0)
    assert round(f_per_cm(f4), 2) == -0.88
    pred3 = float(predict_delta_y(53.75, f4, 437.0))
    assert not _same_to_printed(pred3, rows["LOC3"]["predicted_dY_mm"])


def test_predict_locations_on_the_paper_csv_through_the_table_reader() -> None:
    locs = read_locations(shared_path("paper", "table5_prediction.csv"))
    assert locs[0].label == "REF" and locs[0].d_mm == 0.0 and locs[0].delta_y_mm == 84.25
    pred = predict_locations(locs, "REF", with_label="LOC2")
    assert pred.method == "two_point"
    assert round(pred.d0_mm / 10.0, 1) == 117.5
    by = {r.label: r for r in pred.rows}
    assert round(by["LOC3"].predicted_delta_y_mm, 5) == 2.15566
    assert by["LOC4"].residual_mm == pytest.approx(-26.875 - by["LOC4"].predicted_delta_y_mm)


def _line_data(seed: int, n: int = 8, sigma: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = np.linspace(0.0, 1900.0, n)
    return d, 84.0 - 0.074 * d + rng.normal(0.0, sigma, n)


def test_lstsq_matches_numpy_polyfit_and_its_covariance() -> None:
    d, y = _line_data(0)
    fit = fit_line(d, y)
    coef, cov = np.polyfit(d, y, 1, cov="unscaled")
    resid = y - np.polyval(coef, d)
    s2 = np.sum(resid**2) / (len(d) - 2)
    assert fit.f_mm_per_mm == pytest.approx(coef[0], rel=1e-12)
    assert fit.intercept_mm == pytest.approx(coef[1], rel=1e-12)
    assert fit.f_se_mm_per_mm == pytest.approx(np.sqrt(s2 * cov[0, 0]), rel=1e-9)
    assert fit.intercept_se_mm == pytest.approx(np.sqrt(s2 * cov[1, 1]), rel=1e-9)
    assert fit.r2 == pytest.approx(np.corrcoef(d, y)[0, 1] ** 2, rel=1e-12)


def test_prediction_interval_and_fieller_interval_cover_at_their_level() -> None:
    """Seeded Monte Carlo: 95 % intervals cover the truth 95 % ± 3·√(0.95·0.05/M) of the time."""
    true_a, true_f, sigma, m = 84.0, -0.074, 3.0, 1500
    rng = np.random.default_rng(7)
    d = np.linspace(0.0, 1900.0, 6)
    d_new, d0_true = 1300.0, -true_a / true_f
    pi_hits = fieller_hits = 0
    for _ in range(m):
        y = true_a + true_f * d + rng.normal(0.0, sigma, d.size)
        fit = fit_line(d, y)
        y_new = true_a + true_f * d_new + rng.normal(0.0, sigma)
        pi_hits += abs(y_new - fit.predict(d_new)) <= fit.prediction_halfwidth(d_new)
        lo_hi = fit.d0_interval_mm()
        fieller_hits += lo_hi is not None and lo_hi[0] <= d0_true <= lo_hi[1]
    tol = 3.0 * np.sqrt(0.95 * 0.05 / m)
    assert abs(pi_hits / m - 0.95) < tol
    assert abs(fieller_hits / m - 0.95) < tol


def test_fieller_interval_solves_its_defining_equation_and_is_close_to_delta_method() -> None:
    d, y = _line_data(3, n=10, sigma=1.0)
    fit = fit_line(d, y)
    lo, hi = fit.d0_interval_mm()
    for x in (lo, hi):
        lhs = abs(fit.intercept_mm + fit.f_mm_per_mm * x)
        rhs = fit.t_crit * fit.s_mm * np.sqrt(1 / fit.n + (x - fit.d_mean_mm) ** 2 / fit.sxx_mm2)
        assert lhs == pytest.approx(rhs, rel=1e-9)
    assert lo < fit.d0_mm < hi
    # A well-determined slope: Fieller ≈ d0 ± t·se(delta) within a few per cent of the half-width.
    assert (hi - lo) / 2 == pytest.approx(fit.t_crit * fit.d0_se_mm, rel=0.05)


def test_fieller_is_unbounded_when_the_slope_is_not_significant() -> None:
    d = np.linspace(0.0, 1000.0, 5)
    fit = fit_line(d, [15.0, 5.0, 10.0, 5.0, 16.0])  # slope 0.0008 mm/mm, se ≈ 0.007
    assert abs(fit.f_mm_per_mm) < fit.f_se_mm_per_mm
    assert fit.d0_interval_mm() is None


def test_paper_table_v_lstsq_line() -> None:
    """All six Table V locations (LOC1 = reference at d = 0): the fitted line and its optimum."""
    locs = read_locations(shared_path("paper", "table5_prediction.csv"))
    pred = predict_locations(locs, "REF", lstsq=True)
    fit = pred.fit
    assert fit is not None and fit.n == 6
    d = np.array([loc.d_mm for loc in locs])
    y = np.array([loc.delta_y_mm for loc in locs])
    slope, intercept = np.polyfit(d, y, 1)
    assert pred.f_mm_per_mm == pytest.approx(slope, rel=1e-12)
    assert pred.d0_mm == pytest.approx(-intercept / slope, rel=1e-12)
    for row in pred.rows:
        assert row.pi_low_mm < row.measured_delta_y_mm < row.pi_high_mm


def test_bad_inputs_raise() -> None:
    with pytest.raises(InvalidInputError, match="at least 3"):
        fit_line([0.0, 1.0], [1.0, 2.0])
    with pytest.raises(DegenerateGeometryError, match="same d"):
        fit_line([5.0, 5.0, 5.0], [1.0, 2.0, 3.0])
    with pytest.raises(InvalidInputError, match="NaN"):
        fit_line([0.0, 1.0, np.nan], [1.0, 2.0, 3.0])
    with pytest.raises(InvalidInputError, match="d = 0"):
        two_point_f(1.0, 2.0, 0.0)
    with pytest.raises(DegenerateGeometryError, match="f = 0"):
        zero_crossing_d(5.0, 0.0)
    locs = [LocationDeltaY("A", 0.0, 10.0), LocationDeltaY("B", 100.0, 5.0)]
    with pytest.raises(InvalidInputError, match="not among"):
        predict_locations(locs, "Z", with_label="B")
    with pytest.raises(InvalidInputError, match="exactly one"):
        predict_locations(locs, "A", with_label="B", f_mm_per_mm=-0.1)
    with pytest.raises(InvalidInputError, match="unique"):
        predict_locations([*locs, LocationDeltaY("A", 5.0, 1.0)], "A", with_label="B")


def test_d_is_rebased_on_the_reference() -> None:
    """Rail positions instead of distances: the answer is the same, in mm from the reference."""
    locs = [LocationDeltaY("A", 1000.0, 84.25), LocationDeltaY("B", 1530.0, 46.25)]
    pred = predict_locations(locs, "A", with_label="B")
    assert pred.d0_mm == pytest.approx(84.25 * 530.0 / 38.0, rel=1e-12)
    assert pred.rows[1].d_mm == pytest.approx(530.0)


def test_a_flat_line_has_no_d0_interval() -> None:
    """Equal ΔY at every location (e.g. one calibration added at three distances): no crossing to bound."""
    from vantage.core.prediction import fit_line

    assert fit_line([0.0, 100.0, 200.0], [5.0, 5.0, 5.0]).d0_interval_mm() is None
