"""The checks before and after solving, on the simulator's stops (true poses, robot repeatability): the
direction and the units found from the motions alone, a pairing shifted by one named, too few rotation axes
refused, one corrupted stop named as the most influential, drift flagged, and the verdict banner."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_handeye_mounts import _observed, _scene
from vantage.core import handeye as he
from vantage.core import handeye_checks as hc
from vantage.core import handeye_motions as hm
from vantage.core.handeye_refine import invert


@pytest.fixture(scope="module")
def eye_in_hand():
    scene, truth = _scene("eye_in_hand", 16)
    C, corners = _observed(scene, 0, 0.05)
    return scene, truth, C, corners


def test_the_right_reading_is_kept(eye_in_hand) -> None:
    _, truth, C, _ = eye_in_hand
    pre = hc.prepare(truth.base_from_flange_reported, C, "eye_in_hand", mount_declared=True, units_declared=True)
    assert pre.refusal is None and pre.mount == "eye_in_hand" and pre.scale == 1.0
    assert [c.status for c in pre.checks] == ["ok", "ok", "ok"], pre.checks


def test_an_undeclared_mount_is_found_and_said(eye_in_hand) -> None:
    _, truth, C, _ = eye_in_hand
    pre = hc.prepare(truth.base_from_flange_reported, C, "eye_to_hand", mount_declared=False, units_declared=True)
    assert pre.mount == "eye_in_hand" and pre.checks[1].status == "fixed"
    assert "eye-in-hand" in pre.checks[1].message and "robot.mount" in pre.checks[1].action


def test_tool_to_base_poses_under_a_declared_mount_are_inverted(eye_in_hand) -> None:
    _, truth, C, _ = eye_in_hand
    F_inv = invert(truth.base_from_flange_reported)
    pre = hc.prepare(F_inv, C, "eye_in_hand", mount_declared=True, units_declared=True)
    assert pre.refusal is None and "tool→base" in pre.checks[1].message
    # the solve it leads to (eye-to-hand on the poses as given) recovers the camera on the flange
    assert pre.mount == "eye_to_hand"


def test_metres_are_found_or_refused_when_declared_mm(eye_in_hand) -> None:
    _, truth, C, _ = eye_in_hand
    F_m = truth.base_from_flange_reported.copy()
    F_m[:, :3, 3] /= 1000.0
    pre = hc.prepare(F_m, C, "eye_in_hand", mount_declared=True, units_declared=False)
    assert pre.scale == 1000.0 and "multiplied by 1000" in pre.checks[1].message
    refused = hc.prepare(F_m, C, "eye_in_hand", mount_declared=True, units_declared=True)
    assert refused.refusal is not None and "declared" in refused.refusal


def test_a_pairing_shifted_by_one_is_named(eye_in_hand) -> None:
    _, truth, C, _ = eye_in_hand
    G = invert(truth.base_from_flange_reported)
    check, best = hc.pairing_check(G[1:], C[:-1])  # pose i+1 filed with image i: a lost first image
    assert check.status == "fail" and best == 1 and "+1" in check.action
    assert hc.pairing_check(G, C)[0].status == "ok"


def test_rotation_about_one_axis_is_refused() -> None:
    scene, truth = _scene("eye_to_hand", 10)
    F = truth.base_from_flange_reported.copy()
    for i, T in enumerate(F):
        c, s = np.cos(0.2 * i), np.sin(0.2 * i)
        T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    C, _ = _observed(scene, 0, 0.0)
    pre = hc.prepare(F, C, "eye_to_hand", mount_declared=True, units_declared=True)
    assert pre.refusal is not None and "1 distinct axis" in pre.refusal
    assert hc.verdict(pre.checks, None, None)["verdict"] == "insufficient motion"


def test_one_bad_stop_is_the_most_influential_and_the_verdict_says_poor_data() -> None:
    scene, truth = _scene("eye_to_hand", 16)
    C, corners = _observed(scene, 0, 0.05)
    F = truth.base_from_flange_reported.copy()
    F[5, :3, 3] += (6.0, -4.0, 3.0)  # a pose recorded off by 8 mm
    r = he.solve_hand_eye(scene.stop_ids, F, C, scene.board.object_points(), scene.model.K, scene.model.dist,
                          scene.board.centre_board(), corners, shuffles=0)
    assert r.loo_cam_poses is not None and r.sd_translation_mm is not None
    influence = hc.influence_check(r.stops, list(r.loo_cam_poses), r.cam_pose, r.sd_translation_mm, r.loo_errors_mm)
    assert influence.status == "warn" and scene.stop_ids[5] in influence.message, influence
    assert hc.verdict((influence,), r.overall_mm, r.rotation_diversity_deg)["verdict"] == "poor data"


def test_clean_stops_name_no_outlier() -> None:
    scene, truth = _scene("eye_to_hand", 16)
    C, corners = _observed(scene, 0, 0.05)
    r = he.solve_hand_eye(scene.stop_ids, truth.base_from_flange_reported, C, scene.board.object_points(),
                          scene.model.K, scene.model.dist, scene.board.centre_board(), corners, shuffles=0)
    assert r.loo_cam_poses is not None and r.sd_translation_mm is not None
    check = hc.influence_check(r.stops, list(r.loo_cam_poses), r.cam_pose, r.sd_translation_mm, r.loo_errors_mm)
    assert check.status == "ok", check


def test_drift_is_flagged_when_the_last_third_is_worse() -> None:
    stops = tuple(f"{i:02d}" for i in range(12))
    steady = np.full((12, 3), 0.1)
    growing = steady * np.linspace(1.0, 6.0, 12)[:, None]
    assert hc.drift_check(stops, steady).status == "ok"
    drift = hc.drift_check(stops, growing)
    assert drift.status == "warn" and "warm up" in drift.action


def test_drift_over_its_ratio_says_why_it_did_not_warn() -> None:
    rising = np.linspace(1.0, 3.0, 8)[:, None] * np.full((8, 3), 0.01)  # × ≈ 2.5 over 8 stops
    few = hc.drift_check(tuple(f"{i:02d}" for i in range(8)), rising)
    assert few.status == "ok" and few.message == "not tested: 8 stops, needs 9", few
    small = np.linspace(1.0, 3.0, 12)[:, None] * np.full((12, 3), 0.01)  # × ≈ 2.4, growth ≈ 0.03 mm
    gap = hc.drift_check(tuple(f"{i:02d}" for i in range(12)), small)
    assert gap.status == "ok" and "under 0.1 mm" in gap.message and "no drift" not in gap.message, gap
    flat = hc.drift_check(tuple(f"{i:02d}" for i in range(12)), np.full((12, 3), 0.1))
    assert flat.message.startswith("no drift"), flat


def test_the_motions_computed_once_score_as_computed_each_time(eye_in_hand) -> None:
    """`prepare` computes each pose set's pair screws once (`Motions`) and takes the shifted pairings' from the
    whole set's: the readings and the pairing scores are the very numbers computed afresh for each."""
    _, truth, C, _ = eye_in_hand
    F = truth.base_from_flange_reported
    motions = hc.Motions(F, C)
    for inverted in (False, True):
        axis = hc.axis_residual_deg(hm.apply_reading(F, 1.0, inverted), C)
        for scale in (1.0, 1000.0, 0.001):
            reading = next(r for r in hc.readings(F, C, motions) if (r.inverted, r.scale) == (inverted, scale))
            _, dd, _ = hc.motion_residuals(hm.apply_reading(F, scale, inverted), C)
            assert (reading.axis_deg, reading.pitch_mm) == (axis, float(np.median(dd)))
    G = invert(F)
    n = len(G)
    i, j = np.triu_indices(n, 1)
    whole = hc.pair_screws(G), hc.pair_screws(C)
    for (g, c), rows in (((G[:-1], C[1:]), (j <= n - 2, i >= 1)), ((G[1:], C[:-1]), (i >= 1, j <= n - 2))):
        subset = hm.screw_residuals(hm.pair_rows(whole[0], rows[0]), hm.pair_rows(whole[1], rows[1]))
        assert all(np.array_equal(a, b) for a, b in zip(subset, hc.motion_residuals(g, c), strict=True))
    for shifted_C in (C, C[[*range(1, len(C)), 0]]):  # as recorded, and shifted by one
        fresh = hc.pairing_check(G, shifted_C)
        cached = hc.pairing_check(G, shifted_C, (hc.pair_screws(G), hc.pair_screws(shifted_C)))
        assert fresh == cached
        print(fresh[0].value)
    assert fresh[0].status == "fail"
