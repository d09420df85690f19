"""The planner's figures on fixed plans equal those recorded, so a rework of its numerics for speed changes none.

`tests/data/plan_figures.json` holds every figure the plan page and `vantage plan` print (per candidate:
usability, visible stops, ΔY, Ex/Ey/Ez, overall and its 10–90 % band and sd, the reasons; the best, its
reason, the ΔY zero and the comparison sentence; a session's own rows, ρ and band sentence) of five fixed
plans (four cell files, one measured session). Recorded at commit 7ef7847 (before the batched jacobians);
the band and sd re-recorded once when their fixed joint sample moved from the eigendecomposition of the
residuals' covariance (whose eigenvectors within near-equal eigenvalues follow the last bits of the normal
equations: summing them in another order moved a p90 by 0.003 mm) to the Cholesky factor of the centres'
covariance, which follows them continuously (`tests/test_plan_band.py` holds the new band against a brute
Monte Carlo of the model); every other figure was unchanged by that. A rework of the planner must leave them
equal: to 1e-6 mm and 1e-9 relative (three orders below the 0.001 mm the page prints), and every printed
text identical. Re-record (`python -m tests.test_plan_figures`) only for an intended change of the figures,
and say why.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import pytest

from vantage.core import planner
from vantage.core.plan_cell import cell_from_dict, plan_cell
from vantage.core.plan_session import MeasuredLocation, plan_measured
from vantage.core.simulate import Scenario, build_scene

GOLDEN = Path(__file__).parent / "data" / "plan_figures.json"
#: Candidates along benchmark 14's rail (default scene), extended past its ends so some are unusable.
_RAIL = {"start_mm": [-1400.0, -1050.0, 385.0], "direction": [1.0, 0.0, 0.0], "length_mm": 2400.0,
         "step_mm": 2400.0 / 29}
#: Figures printed to 3 decimals (mm) on the page; ΔY to 2.
_MM_FIELDS = ("predicted_ex_mm", "predicted_ey_mm", "predicted_ez_mm", "predicted_overall_mm",
              "predicted_overall_sd_mm", "predicted_overall_p10_mm", "predicted_overall_p90_mm")
_DELTA_Y_FIELDS = ("predicted_delta_y_mean_mm", "predicted_delta_y_sum_mm")


def _cells() -> dict[str, dict[str, Any]]:
    return {
        "rail_shared": {"candidates": {"rail": _RAIL}},
        "rail_per_location_averaged": {"candidates": {"rail": _RAIL}, "intrinsics": "per_location",
                                       "averaging_n": 4, "tracker": {"noise_mm": 0.01}},
        "rail_known": {"candidates": {"rail": _RAIL}, "intrinsics": "known", "corner_noise_px": 0.05},
        "grid_shared": {"candidates": {"grid": {"x_mm": [-900.0, 600.0, 500.0], "y_mm": [-1300.0, -800.0, 500.0],
                                                "z_mm": [200.0, 600.0, 400.0]}}},
    }


def _session_plan() -> dict[str, Any]:
    """A plan from the default scene's six locations measured exactly (as `tests/test_plan_session.py`)."""
    scene = build_scene(Scenario(), 4)
    measured = []
    for k, label in enumerate(scene.labels):
        cam_from_world = planner.invert(scene.world_from_cam[k])
        measured.append(MeasuredLocation(
            label=label, d_mm=float(scene.d_mm[k]), is_reference=k == 0,
            cam_from_board={sid: cam_from_world @ T for sid, T in zip(scene.stop_ids, scene.world_from_board,
                                                                      strict=True)},
            tracker_from_cam=scene.tracker_from_world @ scene.world_from_cam[k], overall_error_mm=0.02 + 0.01 * k,
            delta_y_mean_mm=None, residual_sq_px2=0.4 * k + 0.3, n_corners=88 * 8))
    return plan_measured(scene.model, scene.board, measured, dist_model="k1k2p1p2k3", tracker_noise_mm=0.02,
                         samples=21)


_KEYS = ("candidates", "best", "message", "delta_y_zero_d_mm", "delta_y_zero_all_d_mm", "comparison")


def _plans() -> dict[str, dict[str, Any]]:
    out = {}
    for name, data in _cells().items():
        plan = plan_cell(cell_from_dict(data), 4)
        out[name] = {key: plan[key] for key in _KEYS}
    session = _session_plan()
    out["session_shared"] = {**{key: session[key] for key in _KEYS}, "own_locations": session["own_locations"]}
    return out


@pytest.fixture(scope="module")
def recorded() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(GOLDEN.read_text(encoding="utf-8"))
    return data


@pytest.fixture(scope="module")
def plans() -> dict[str, dict[str, Any]]:
    return _plans()


def _same_number(new: float | None, old: float | None, digits: int, where: str) -> None:
    if old is None or new is None:
        assert new is None and old is None, where
        return
    assert math.isclose(new, old, rel_tol=1e-9, abs_tol=1e-6), f"{where}: {new!r} != recorded {old!r}"
    assert f"{new:.{digits}f}" == f"{old:.{digits}f}", where


@pytest.mark.parametrize("name", [*_cells(), "session_shared"])
def test_plan_figures_equal_the_recorded_ones(name: str, plans, recorded) -> None:
    new, old = plans[name], recorded[name]
    assert len(new["candidates"]) == len(old["candidates"])
    assert sum(c["usable"] for c in old["candidates"]) >= 3  # the plan exercises the propagation
    for k, (a, b) in enumerate(zip(new["candidates"], old["candidates"], strict=True)):
        where = f"{name} candidate {k}"
        for key in ("usable", "visible_stops", "visible_stop_ids", "reasons", "label", "d_mm", "position_mm"):
            assert a[key] == b[key], f"{where} {key}"
        for key in _MM_FIELDS:
            _same_number(a[key], b[key], 3, f"{where} {key}")
        for key in _DELTA_Y_FIELDS:
            _same_number(a[key], b[key], 2, f"{where} {key}")
    assert new["message"] == old["message"] and new["comparison"] == old["comparison"], name
    assert (new["best"] is None) == (old["best"] is None), name
    if old["best"] is not None:
        assert new["best"]["reason"] == old["best"]["reason"]
        assert new["best"]["position_mm"] == old["best"]["position_mm"]
    _same_number(new["delta_y_zero_d_mm"], old["delta_y_zero_d_mm"], 1, f"{name} delta_y_zero_d_mm")
    if "own_locations" in old:  # the session's own poses: predicted vs measured, ρ and the band sentence
        a, b = new["own_locations"], old["own_locations"]
        assert a["note"] == b["note"] and a["n"] == b["n"]
        _same_number(a["spearman"], b["spearman"], 2, f"{name} spearman")
        for k, (ra, rb) in enumerate(zip(a["rows"], b["rows"], strict=True)):
            assert ra["usable"] == rb["usable"] and ra["label"] == rb["label"]
            for key in ("predicted_overall_mm", "predicted_overall_p10_mm", "predicted_overall_p90_mm"):
                _same_number(ra[key], rb[key], 3, f"{name} own row {k} {key}")
            _same_number(ra["predicted_delta_y_mean_mm"], rb["predicted_delta_y_mean_mm"], 2, f"{name} own row {k} ΔY")


def test_the_fixed_plans_cover_unusable_candidates_and_every_mode(recorded) -> None:
    reasons = [r for plan in recorded.values() for c in plan["candidates"] for r in c["reasons"]]
    assert any(r.startswith("unusable:") for r in reasons)
    assert {name.split("_")[1] for name in recorded} >= {"shared", "per", "known"}


if __name__ == "__main__":  # re-record: only for an intended change of the figures
    GOLDEN.write_text(json.dumps(_plans(), indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    sys.stdout.write(f"wrote {GOLDEN}\n")
