"""Planning from measured locations (`core.plan_session`) on exact simulated measurements: the same numbers as
planning the scenario itself — its own locations' ΔY and error, its aim, the rail's ΔY zero — with or
without a tracker registration; one location only or no board poses explained."""

from __future__ import annotations

import pytest

from vantage.core import planner
from vantage.core.plan_cell import cell_from_dict, plan_cell
from vantage.core.plan_session import MeasuredLocation, band_sentence, plan_measured
from vantage.core.simulate import Scenario, build_scene, ground_truth
from vantage.errors import InvalidInputError

SIGMA = 0.021


@pytest.fixture(scope="module")
def scene():
    return build_scene(Scenario(), 4)


def _measured(scene, registered: bool = True, labels: slice = slice(None)) -> list[MeasuredLocation]:
    out = []
    for k, label in list(enumerate(scene.labels))[labels]:
        cam_from_world = planner.invert(scene.world_from_cam[k])
        out.append(MeasuredLocation(
            label=label, d_mm=float(scene.d_mm[k]), is_reference=k == 0,
            cam_from_board={sid: cam_from_world @ T for sid, T in zip(scene.stop_ids, scene.world_from_board,
                                                                      strict=True)},
            tracker_from_cam=scene.tracker_from_world @ scene.world_from_cam[k] if registered else None,
            overall_error_mm=None, delta_y_mean_mm=None, residual_sq_px2=1.0, n_corners=88 * 8))
    return out


def test_exact_measurements_give_the_scenarios_own_plan(scene) -> None:
    cell_plan = plan_cell(cell_from_dict({"corner_noise_px": SIGMA}), 4)
    out = plan_measured(scene.model, scene.board, _measured(scene), dist_model="k1k2p1p2k3",
                        tracker_noise_mm=0.02, corner_noise_px=SIGMA)
    truth = ground_truth(scene)
    for row, cand, loc in zip(out["own_locations"]["rows"], cell_plan["candidates"], truth["locations"], strict=True):
        assert row["predicted_delta_y_mean_mm"] == pytest.approx(loc["delta_y_mean_mm"], abs=1e-6)
        assert row["predicted_overall_mm"] == pytest.approx(cand["predicted_overall_mm"], rel=1e-6)
    # the aim point and the up direction are recovered, so the candidates' ΔY zero is the true one
    assert out["delta_y_zero_d_mm"] == pytest.approx(truth["balanced_position"]["d_mm"], abs=0.5)
    assert "the point nearest to the locations' optical axes" in out["assumptions"]["aim"]
    assert out["assumptions"]["frame"].startswith("the tracker frame")


def test_without_a_registration_the_world_is_the_reference_camera(scene) -> None:
    kwargs = dict(dist_model="k1k2p1p2k3", tracker_noise_mm=0.02, corner_noise_px=SIGMA)
    registered = plan_measured(scene.model, scene.board, _measured(scene), **kwargs)
    camera = plan_measured(scene.model, scene.board, _measured(scene, registered=False), **kwargs)
    assert camera["assumptions"]["frame"].startswith("the reference location's camera frame")
    for a, b in zip(registered["own_locations"]["rows"], camera["own_locations"]["rows"], strict=True):
        assert b["predicted_overall_mm"] == pytest.approx(a["predicted_overall_mm"], rel=1e-6)  # frame-invariant
    assert camera["delta_y_zero_d_mm"] == pytest.approx(registered["delta_y_zero_d_mm"], abs=0.5)


def test_one_location_predicts_itself_and_says_there_is_no_line(scene) -> None:
    out = plan_measured(scene.model, scene.board, _measured(scene, labels=slice(0, 1)), dist_model="k1k2p1p2k3",
                        tracker_noise_mm=0.02, corner_noise_px=SIGMA)
    assert out["candidates"] == [] and out["message"] == "no candidates to plan"
    assert out["own_locations"]["rows"][0]["usable"] and out["own_locations"]["spearman"] is None


def test_no_board_poses_are_refused(scene) -> None:
    empty = [MeasuredLocation("LOC1", 0.0, True, {}, None, None, None, 0.0, 0)]
    with pytest.raises(InvalidInputError, match="no analysed location"):
        plan_measured(scene.model, scene.board, empty, dist_model="k1k2p1p2k3", tracker_noise_mm=0.02)


def _row(label: str, measured: float | None, p10: float = 0.02, p90: float = 0.04) -> dict:
    return {"label": label, "measured_overall_mm": measured, "predicted_overall_p10_mm": p10,
            "predicted_overall_p90_mm": p90}


def test_the_band_sentence_is_computed_from_the_band() -> None:
    below = band_sentence([_row("LOC1", 0.01), _row("LOC2", 0.015)])
    assert "0 of 2 measured overall errors within their predicted 10–90 % band" in below
    assert "2 below it (LOC1, LOC2" in below and "above" not in below
    mixed = band_sentence([_row("LOC1", 0.03), _row("LOC2", 0.05), _row("LOC3", 0.02)])  # edges count inside
    assert "2 of 3" in mixed and "1 above it (LOC3" not in mixed and "1 above it (LOC2" in mixed
    assert "below" not in mixed
    assert "no location has both" in band_sentence([_row("LOC1", None)])


def test_a_session_plans_in_its_own_intrinsics_mode_and_its_note_reads_its_band(scene) -> None:
    measured = _measured(scene)
    kwargs = dict(dist_model="k1k2p1p2k3", tracker_noise_mm=0.02, corner_noise_px=SIGMA)
    shared = plan_measured(scene.model, scene.board, measured, **kwargs)
    per = plan_measured(scene.model, scene.board, measured, intrinsics="per_location", **kwargs)
    assert shared["assumptions"]["intrinsics"] == "shared" and per["assumptions"]["intrinsics"] == "per_location"
    for a, b in zip(shared["own_locations"]["rows"], per["own_locations"]["rows"], strict=True):
        assert a["predicted_overall_mm"] < b["predicted_overall_mm"]
    # measured values far below every band: the sentence must not say they are inside it
    rows = shared["own_locations"]["rows"]
    low = [MeasuredLocation(**{**m.__dict__, "overall_error_mm": r["predicted_overall_p10_mm"] / 2})
           for m, r in zip(measured, rows, strict=True)]
    note = plan_measured(scene.model, scene.board, low, **kwargs)["own_locations"]["note"]
    assert f"0 of {len(rows)} measured overall errors within" in note and f"{len(rows)} below it" in note
