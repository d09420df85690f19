"""The evidence check reports what the data say about |ΔY| and the detection error, the paper's included."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from tests.conftest import shared_path
from vantage.core.evidence import evidence_check
from vantage.errors import InvalidInputError

#: d (cm from LOC1) of the Table IV locations, from Table V; LOC6's d is printed nowhere.
TABLE_V_D_CM = {"LOC1": 0.0, "LOC2": 53.0, "LOC3": 114.5, "OPTIMUM": 121.0, "LOC4": 150.0, "LOC5": 189.0}


def _table4() -> list[dict[str, str]]:
    with shared_path("paper", "table4_locations.csv").open(newline="") as fh:
        return list(csv.DictReader(fh))


def _spearman_by_hand(x: list[float], y: list[float]) -> float:
    """ρ = 1 − 6Σd²/(n(n² − 1)) on ranks (valid without ties, as in Table IV)."""
    rx = np.argsort(np.argsort(x))
    ry = np.argsort(np.argsort(y))
    n = len(x)
    return 1.0 - 6.0 * float(np.sum((rx - ry) ** 2)) / (n * (n * n - 1))


def test_paper_table_iv_least_error_is_loc2_not_the_optimum() -> None:
    rows = _table4()
    labels = [r["location"] for r in rows]
    delta_y = [float(r["averaged_displacement_mm"]) for r in rows]
    err = [float(r["overall_error_mm"]) for r in rows]
    d_mm = [TABLE_V_D_CM[k] * 10.0 if k in TABLE_V_D_CM else None for k in labels]
    ev = evidence_check(labels, delta_y, err, d_mm=d_mm, d0_mm=84.25 * 530.0 / 38.0)
    assert ev.n == 7
    assert (ev.least_error_label, ev.least_error_mm) == ("LOC2", 0.93)
    assert (ev.least_abs_delta_y_label, ev.least_abs_delta_y_mm,
            ev.least_abs_delta_y_error_mm) == ("OPTIMUM", 0.25, 1.25)
    assert not ev.least_error_at_least_abs_delta_y
    assert ev.spearman_rho == pytest.approx(_spearman_by_hand([abs(v) for v in delta_y], err), abs=1e-12)
    assert 0.05 < ev.spearman_p < 0.5  # ρ ≈ 0.57 over 7 locations is not significant at 5 %
    assert ev.least_error_d_mm == 530.0
    assert ev.least_error_to_d0_mm == pytest.approx(1175.066 - 530.0, abs=0.01)
    # d0 = 117.5 cm lies 3.0 cm from LOC3 (114.5) and 3.5 cm from the paper's OPTIMUM (121).
    assert ev.nearest_d0_label == "LOC3"
    facts = " ".join(ev.facts())
    assert "LOC2" in facts and "NOT" in facts


def test_a_perfect_rule_is_reported_as_such() -> None:
    ev = evidence_check(["A", "B", "C", "D"], [-30.0, 10.0, 1.0, 50.0], [2.0, 1.2, 0.9, 3.0])
    assert ev.spearman_rho == pytest.approx(1.0)
    assert ev.least_error_at_least_abs_delta_y and ev.least_error_label == "C"


def test_bad_inputs_raise() -> None:
    with pytest.raises(InvalidInputError, match="at least 3"):
        evidence_check(["A", "B"], [1.0, 2.0], [1.0, 2.0])
    with pytest.raises(InvalidInputError, match="same at every location"):
        evidence_check(["A", "B", "C"], [1.0, 2.0, 3.0], [1.0, 1.0, 1.0])
    with pytest.raises(InvalidInputError, match="NaN"):
        evidence_check(["A", "B", "C"], [1.0, np.nan, 3.0], [1.0, 2.0, 1.5])
    with pytest.raises(InvalidInputError, match="one each"):
        evidence_check(["A", "B", "C"], [1.0, 2.0], [1.0, 2.0, 1.5])
