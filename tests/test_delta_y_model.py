"""The geometric ΔY model against ground truth: exact on its own curve, near the simulator's true zero on the
true ΔY of a rail, preferred to the line where ΔY bends, not where it is straight; in the session report."""

from __future__ import annotations

import numpy as np
import pytest

from vantage.core import delta_y_model
from vantage.core.simulate import build_scene, ground_truth, scenario_from_dict
from vantage.errors import InvalidInputError


def test_recovers_its_own_parameters() -> None:
    d = np.linspace(0, 1330, 6)
    y = delta_y_model.model_delta_y(d, -67.0, 870.0, 690.0)
    fit = delta_y_model.fit_geometric(d, y + np.array([0.01, -0.02, 0.0, 0.02, -0.01, 0.0]))
    assert fit.A_mm == pytest.approx(-67.0, abs=0.2)
    assert fit.d0_mm == pytest.approx(870.0, abs=0.5)
    assert fit.L_mm == pytest.approx(690.0, abs=3.0)
    assert abs(fit.d0_mm - 870.0) < 4 * fit.d0_se_mm + 0.05


@pytest.mark.parametrize("rail", [{}, {"start_mm": [-1400.0, -1050.0, 385.0], "length_mm": 2400.0, "locations": 7},
                                  {"start_mm": [-1400.0, -1050.0, 385.0], "length_mm": 1600.0, "locations": 6}])
def test_true_rail_delta_y_zero_and_choice_over_the_line(rail: dict) -> None:
    """On the simulator's true ΔY (no measurement noise; the tilted stops make it only roughly the model's
    shape) the model's zero is nearer the true balanced position than the line's, within 2σ + 5 mm of it,
    and the model is chosen. (Seen: 4, 22, 25 mm off, the line 17, 86, 94 mm.)"""
    truth = ground_truth(build_scene(scenario_from_dict({"rail": rail}), 4))
    d = np.array([loc["d_mm"] for loc in truth["locations"]])
    y = np.array([loc["delta_y_mean_mm"] for loc in truth["locations"]])
    fit = delta_y_model.fit_geometric(d, y)
    true_d0 = truth["balanced_position"]["d_mm"]
    slope, intercept = np.polyfit(d, y, 1)
    assert abs(fit.d0_mm - true_d0) < 2 * fit.d0_se_mm + 5.0, (fit.d0_mm, fit.d0_se_mm, true_d0)
    assert abs(fit.d0_mm - true_d0) < abs(-intercept / slope - true_d0)
    assert delta_y_model.choose(delta_y_model.line_s_mm(d, y), fit.s_mm) == "geometric"


def test_a_straight_delta_y_keeps_the_line() -> None:
    rng = np.random.default_rng(1)
    d = np.linspace(0, 400, 6)
    y = 20.0 - 0.05 * d + rng.normal(0, 0.3, d.size)  # far inside the linear part: no bend to fit
    # L is not fixed by straight data (only A/L is): the fit says so, with no σ, and it does every time
    for _ in range(3):
        with pytest.raises(delta_y_model.UndeterminedFitError) as err:
            delta_y_model.fit_geometric(d, y)
        assert str(err.value) == delta_y_model.UNDETERMINED
    assert "explained by the line" in delta_y_model.UNDETERMINED
    assert not any(ch.isdigit() for ch in delta_y_model.UNDETERMINED)


def test_a_bent_delta_y_is_determined() -> None:
    rng = np.random.default_rng(2)
    d = np.linspace(0, 2000, 6)
    y = delta_y_model.model_delta_y(d, 50.0, 1000.0, 600.0) + rng.normal(0, 0.05, d.size)
    fit = delta_y_model.fit_geometric(d, y)
    assert abs(fit.L_mm - 600.0) < 5 * fit.L_se_mm and fit.L_se_mm < 100


def test_too_few_locations_are_refused() -> None:
    with pytest.raises(InvalidInputError, match="4 or more locations"):
        delta_y_model.fit_geometric([0, 100, 200], [1.0, 0.0, -1.0])


@pytest.mark.slow  # set-up > 3 CPU-s (the edit loop's budget); `make test` and CI run it
def test_report_has_the_geometric_model_next_to_the_line(client, simulated) -> None:
    from tests.test_plan_api import _import

    _, zip_path = simulated(locations=4, stops=6, path="pickplace")
    session_id = _import(client, zip_path)
    report = client.get(f"/api/v1/sessions/{session_id}/report").json()
    geo = report["prediction_geometric"]
    assert geo["fit"]["n"] == 4 and geo["chosen"] in ("geometric", "line")
    assert len(geo["fit"]["rows"]) == 4 and len(geo["fit"]["curve"]) == 81
    for row, loc in zip(geo["fit"]["rows"], report["locations"], strict=True):
        assert row["measured_delta_y_mm"] == loc["delta_y_mean_mm"]
        assert row["residual_mm"] == pytest.approx(row["measured_delta_y_mm"] - row["predicted_delta_y_mm"])
    assert report["prediction"]["d0_mm"] is not None  # the line's answer stays where it was
    page = client.get(f"/sessions/{session_id}")
    assert 'id="geometric-model"' in page.text
