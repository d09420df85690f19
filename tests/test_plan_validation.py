"""The planner against rendered truth: simulate the default scene at candidate positions, import it
through the API (detection, per-location calibration, registration), and compare the measured overall
detection error with the planner's prediction for the same scene and seed, both in the import's default
intrinsics mode (`shared`: one model from every location's views).

One measured overall over 8 stops scatters around its expectation (the stops' errors are correlated
through the intrinsics; the planner's 10–90 % band says so), so each
candidate is measured at three seeds and the means are compared: Spearman rank correlation across the
candidates ≥ 0.8 and each measured/predicted ratio in [0.5, 2]. `pytest -s` prints the table the
README quotes.
"""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from scipy.stats import spearmanr

from tests.sessions_support import wait_for_job
from vantage.core.plan_cell import DEFAULT_CORNER_NOISE_PX, cell_from_dict, plan_cell
from vantage.core.simulate import scenario_from_dict, simulate_session

pytestmark = pytest.mark.slow

D_MM = [0.0, 250.0, 500.0, 800.0]
SEEDS = [4, 5, 6]


def _measured(client, tmp_path, seed: int) -> list[dict]:
    scenario = scenario_from_dict({"rail": {"d_mm": D_MM}})
    folder = tmp_path / f"seed{seed}"
    simulate_session(scenario, folder, seed, workers=1)
    assert "intrinsics" not in json.loads((folder / "session.json").read_text()).get("analysis", {})  # the default
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(folder).as_posix())
    response = client.post("/api/v1/sessions/import",
                           files={"archive": ("s.zip", buf.getvalue(), "application/zip")})
    assert response.status_code == 202, response.text
    assert wait_for_job(client, response.json()["job_url"])["status"] == "done"
    report = client.get(f"/api/v1/sessions/{response.json()['session_id']}/report").json()
    return report["locations"]


def _sigma_from_residuals(loc: dict, n_intrinsics: int = 9) -> float:  # each location's dof, as printed before
    """σ per image axis, px, from a location's reprojection RMS and the solver's degrees of freedom."""
    n_views = loc["n_views"]
    n = n_views * 88
    return loc["rms_px"] * float(np.sqrt(n / (2 * n - n_intrinsics - 6 * n_views)))


def test_predicted_error_ranks_and_scales_like_the_rendered_truth(client, tmp_path) -> None:
    predicted = np.zeros((len(SEEDS), len(D_MM)))
    measured = np.zeros_like(predicted)
    sigma = np.zeros_like(predicted)
    for s, seed in enumerate(SEEDS):
        plan = plan_cell(cell_from_dict({"rail": {"d_mm": D_MM}}), seed)
        locations = _measured(client, tmp_path, seed)
        for k, (cand, loc) in enumerate(zip(plan["candidates"], locations, strict=True)):
            assert cand["d_mm"] == loc["d_mm"] and cand["usable"]
            predicted[s, k] = cand["predicted_overall_mm"]
            measured[s, k] = loc["overall_error_mm"]
            sigma[s, k] = _sigma_from_residuals(loc)
    pred_mean, meas_mean = predicted.mean(axis=0), measured.mean(axis=0)
    ratio = meas_mean / pred_mean
    rho = float(spearmanr(pred_mean, meas_mean).statistic)
    table = {"d_mm": D_MM, "seeds": SEEDS, "corner_noise_px": DEFAULT_CORNER_NOISE_PX,
             "predicted_mm": predicted.round(4).tolist(), "measured_mm": measured.round(4).tolist(),
             "predicted_mean_mm": pred_mean.round(4).tolist(), "measured_mean_mm": meas_mean.round(4).tolist(),
             "ratio": ratio.round(2).tolist(), "spearman": rho,
             "sigma_from_residuals_px": sigma.mean(axis=0).round(4).tolist()}
    print("\nplan validation:", json.dumps(table))
    assert rho >= 0.8, table
    assert np.all((ratio >= 0.5) & (ratio <= 2.0)), table
