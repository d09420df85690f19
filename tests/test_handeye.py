"""Hand-eye calibration (eye-to-hand) against the simulator's truth: the camera in the robot base frame,
the board on the flange, the robot-based detection error against the injected noise, the diagnostics.

These tests use the simulator's geometry without rendering: the corners are the true board poses
projected through the true intrinsics, plus Gaussian pixel noise where a test says so. The rendered
pipeline (detection, calibration, import) is in test_handeye_import.py.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from vantage.core import handeye as he
from vantage.core import handeye_refine
from vantage.core.simulate import build_scene, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.errors import InvalidInputError

LOCATION = 2


def _case(stops: int = 30, path: dict | None = None, robot: dict | None = None, seed: int = 4,
          pixel_noise_px: float = 0.0, noise_seed: int = 1):
    sc = scenario_from_dict({"path": {"kind": "pickplace", "stops": stops, **(path or {})},
                             "robot": {"enabled": True, **(robot or {})}})
    scene = build_scene(sc, seed)
    truth = robot_truth(scene)
    C_true = np.array([v.cam_from_board for v in scene.views[LOCATION]])
    P = scene.board.object_points()
    corners = he.project_corners(C_true, P, scene.model.K, scene.model.dist)
    corners = corners + pixel_noise_px * np.random.default_rng(noise_seed).standard_normal(corners.shape)
    # The camera's own board poses, as a calibration would estimate them from these corners.
    C = np.array([_pnp(P, c, scene.model.K, scene.model.dist) for c in corners]) if pixel_noise_px else C_true
    return scene, truth, C, P, corners


def _pnp(P, corners, K, dist):
    ok, rvec, tvec = cv2.solvePnP(P, corners, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return T


def _solve(scene, truth, C, P, corners, **kw):
    return he.solve_hand_eye(scene.stop_ids, truth.base_from_flange_reported, C, P, scene.model.K, scene.model.dist,
                             scene.board.centre_board(), corners, **kw)


def _expected_overall_mm(scene, truth, pixel_noise_px: float, samples: int = 100) -> float:
    """E‖e‖ of the board-centre error the injected noise causes at the true transforms, by Monte Carlo
    (independent draws, not the test's own realisation).

    Robot: reported = true · [Rod(δθ) | δp] moves the robot-predicted centre by δp + R·(δθ × r), r = the
    board centre in the flange frame. Camera: the centre of the PnP pose from corners with N(0, σ_px²)
    noise, minus the true centre, turned into the base frame. Averaged over the stops."""
    s = truth.spec
    rng = np.random.default_rng(7)
    c = scene.board.centre_board()
    r = (truth.flange_from_board @ np.append(c, 1.0))[:3]
    R_base_cam = truth.base_from_cam[LOCATION][:3, :3]
    P, K, dist = scene.board.object_points(), scene.model.K, scene.model.dist
    norms = []
    for i, R in enumerate(truth.base_from_flange_true[:, :3, :3]):
        dp = s.position_noise_mm * rng.standard_normal((samples, 3))
        dth = math.radians(s.rotation_noise_deg) * rng.standard_normal((samples, 3))
        e = dp + np.cross(dth, r) @ R.T
        if pixel_noise_px:
            T = scene.views[LOCATION][i].cam_from_board
            clean = he.project_corners(T[None], P, K, dist)[0]
            true_c = T[:3, :3] @ c + T[:3, 3]
            for k in range(samples):
                est = _pnp(P, clean + pixel_noise_px * rng.standard_normal(clean.shape), K, dist)
                e[k] += R_base_cam @ (est[:3, :3] @ c + est[:3, 3] - true_c)
        norms.append(np.linalg.norm(e, axis=1).mean())
    return float(np.mean(norms))


def test_recovers_base_from_cam_on_the_pick_and_place_scene_with_default_noise() -> None:
    """Default repeatability (0.01 mm, 0.002° σ) and 0.05 px corner noise (what the renderer's noise
    leaves on sub-pixel corners): within 1 mm and 0.05° — here well inside both."""
    scene, truth, C, P, corners = _case(stops=30, pixel_noise_px=0.05)
    r = _solve(scene, truth, C, P, corners)
    B = truth.base_from_cam[LOCATION]
    assert he.rotation_angle_deg(r.base_from_cam[:3, :3], B[:3, :3]) < 0.05
    assert np.linalg.norm(r.base_from_cam[:3, 3] - B[:3, 3]) < 1.0
    X = truth.flange_from_board
    assert he.rotation_angle_deg(r.flange_from_board[:3, :3], X[:3, :3]) < 0.05
    assert np.linalg.norm(r.flange_from_board[:3, 3] - X[:3, 3]) < 1.0
    assert r.method == "refined" and r.warnings == ()
    assert set(r.solvers) == set(he.SOLVERS)


def test_recovery_with_eight_stops_as_in_the_default_session() -> None:
    scene, truth, C, P, corners = _case(stops=8, pixel_noise_px=0.05)
    r = _solve(scene, truth, C, P, corners)
    B = truth.base_from_cam[LOCATION]
    assert he.rotation_angle_deg(r.base_from_cam[:3, :3], B[:3, :3]) < 0.05
    assert np.linalg.norm(r.base_from_cam[:3, 3] - B[:3, 3]) < 1.0
    # The jackknife σ is an honest error bar: the true error is within 4σ per axis.
    assert r.sd_translation_mm is not None
    assert np.all(np.abs(r.base_from_cam[:3, 3] - B[:3, 3]) < 4 * r.sd_translation_mm + 1e-3)


@pytest.mark.parametrize("pixel_noise_px", [0.05, 0.1])
def test_robot_based_error_matches_the_injected_noise(pixel_noise_px: float) -> None:
    """The overall error (mean ‖e‖) is within 20 % of E‖e‖ implied by the injected noise: the robot's
    default repeatability and Gaussian noise on the corners (through the camera's own PnP poses).

    (Where the robot's noise dominates the camera's, the reprojection optimum is not the base-frame
    one and the error comes out above the expectation: +20 % at 0.03 mm / 0.005° and 0.05 px, +48 %
    with noiseless corners — see the module docstring of vantage.core.handeye.)"""
    scene, truth, C, P, corners = _case(stops=30, pixel_noise_px=pixel_noise_px)
    r = _solve(scene, truth, C, P, corners, shuffles=0)
    expected = _expected_overall_mm(scene, truth, pixel_noise_px)
    assert r.overall_mm == pytest.approx(expected, rel=0.2), (r.overall_mm, expected)
    # Leave-one-out predicts unseen stops: no smaller than the fit, and within 20 % of the expectation too.
    assert r.loo_overall_mm is not None and r.loo_overall_mm >= r.overall_mm
    assert r.loo_overall_mm == pytest.approx(expected, rel=0.2)


def test_error_grows_with_the_noise() -> None:
    quiet = _solve(*_case(stops=20), shuffles=0)
    loud = _solve(*_case(stops=20, robot={"position_noise_mm": 0.2}), shuffles=0)
    assert loud.overall_mm > 5 * quiet.overall_mm


def test_rotation_diversity_warning_on_the_linear_translation_only_path() -> None:
    """A linear path with the board never tilted: every flange orientation is the same."""
    scene, truth, C, P, corners = _case(stops=10, path={"kind": "linear", "tilt_min_deg": 0.0, "tilt_max_deg": 0.0})
    r = _solve(scene, truth, C, P, corners)
    assert r.rotation_diversity_deg < 0.1  # the repeatability noise only (0.002° σ)
    assert any("rotation diversity" in w for w in r.warnings)
    assert any("ill-conditioned" in w for w in r.warnings), r.warnings
    d = r.to_dict()
    for key in ("ex_mm", "overall_mm", "rms_mm", "max_mm"):  # numbers, never NaN
        assert math.isfinite(d[key]), key
    json.dumps(d, allow_nan=False)  # what the API and PostgreSQL's JSON accept


def test_no_diversity_warning_with_tilts() -> None:
    r = _solve(*_case(stops=10))
    assert r.rotation_diversity_deg > he.MIN_DIVERSITY_DEG
    assert not any("diversity" in w for w in r.warnings)


def test_one_step_leave_one_out_agrees_with_full_re_solves() -> None:
    case = _case(stops=12, pixel_noise_px=0.05)
    fast = _solve(*case, shuffles=0)
    exact = _solve(*case, shuffles=0, loo="exact")
    assert fast.loo_errors_mm is not None and exact.loo_errors_mm is not None
    np.testing.assert_allclose(fast.loo_errors_mm, exact.loo_errors_mm, rtol=0.02, atol=1e-4)


def test_stop_order_does_not_change_the_refined_result() -> None:
    scene, truth, C, P, corners = _case(stops=15, pixel_noise_px=0.05)
    r = _solve(scene, truth, C, P, corners, shuffles=3)
    assert r.order_spread_mm is not None and r.order_spread_deg is not None  # the start solver's, reported
    order = np.random.default_rng(9).permutation(15)
    shuffled = he.solve_hand_eye([scene.stop_ids[i] for i in order], truth.base_from_flange_reported[order], C[order],
                                 P, scene.model.K, scene.model.dist, scene.board.centre_board(), corners[order])
    assert np.linalg.norm(shuffled.base_from_cam[:3, 3] - r.base_from_cam[:3, 3]) < 1e-3
    assert he.rotation_angle_deg(shuffled.base_from_cam[:3, :3], r.base_from_cam[:3, :3]) < 1e-4


def test_analytic_jacobian_equals_forward_differences() -> None:
    scene, truth, C, P, corners = _case(stops=6, pixel_noise_px=0.05)
    found = he.closed_form(truth.base_from_flange_reported, C, scene.board.centre_board())
    start = found["park"]
    problem = handeye_refine.RefinementProblem(truth.base_from_flange_reported, P, corners, scene.model.K,
                                               scene.model.dist, start.base_from_cam, start.flange_from_board)
    x = np.array([1e-4, -2e-4, 3e-4, 0.2, -0.1, 0.3, -1e-4, 2e-4, 1e-4, 0.1, 0.2, -0.3])
    analytic, numeric = problem.jacobian(x), problem.jacobian_numeric(x)
    scale = np.abs(numeric).max(axis=0)
    assert np.max(np.abs(analytic - numeric) / scale) < 2e-3


def test_solver_spread_and_per_solver_entries() -> None:
    r = _solve(*_case(stops=10, pixel_noise_px=0.05))
    d = r.to_dict()
    healthy = [s for s in d["solvers"].values() if s["ok"] and not s["outlier"]]
    assert len(healthy) >= 2
    worst_mm = max(s["translation_to_refined_mm"] for s in healthy)
    assert 0 < d["solver_spread_mm"] <= 2 * worst_mm + 1e-9  # pairwise ≤ twice the largest distance to one point
    assert 0 < d["solver_spread_deg"] < 1.0
    assert np.asarray(d["base_from_cam"]).shape == (4, 4)


def test_failing_solvers_are_reported_never_nan() -> None:
    """On pure translations OpenCV's solvers fail for real: Shah, Li and Andreff raise (determinant of R
    null), Park's SVD does not converge, Tsai and Horaud return rotations far off. Each is reported as
    failed or implausible with its reason; the refinement starts from a healthy one and nothing is NaN."""
    scene, truth, C, P, corners = _case(stops=10, path={"kind": "linear", "tilt_min_deg": 0.0, "tilt_max_deg": 0.0})
    r = _solve(scene, truth, C, P, corners)
    d = r.to_dict()
    failed = [n for n, s in d["solvers"].items() if not s["ok"]]
    implausible = [n for n, s in d["solvers"].items() if s["outlier"]]
    assert failed and implausible, d["solvers"]
    for name in failed:
        assert d["solvers"][name]["reason"] and d["solvers"][name]["base_from_cam"] is None
    assert r.start not in failed + implausible
    assert any("failed" in w and failed[0] in w for w in d["warnings"])
    assert np.all(np.isfinite(np.asarray(d["base_from_cam"]))) and math.isfinite(d["overall_mm"])
    assert d["loo_overall_mm"] is None or math.isfinite(d["loo_overall_mm"])


def test_corners_from_the_poses_when_no_detection() -> None:
    scene, truth, C, P, corners = _case(stops=10)
    r = he.solve_hand_eye(scene.stop_ids, truth.base_from_flange_reported, C, P, scene.model.K, scene.model.dist,
                          scene.board.centre_board())
    assert r.corners_source.startswith("projected")
    assert np.linalg.norm(r.base_from_cam[:3, 3] - truth.base_from_cam[LOCATION][:3, 3]) < 1.0


def test_numpy_projection_equals_opencv() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform([-400, -300, 800], [400, 300, 2000], (500, 3))
    K = np.array([[1650.0, 0.0, 643.0], [0.0, 1655.0, 477.0], [0.0, 0.0, 1.0]])
    for dist in ([-0.1, 0.05, 0.001, -0.002], [-0.1, 0.05, 0.001, -0.002, 0.01],
                 [0.2, -0.1, 0.001, 0.002, 0.01, 0.25, -0.05, 0.02]):
        ref = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, np.array(dist))[0].reshape(-1, 2)
        np.testing.assert_allclose(he.project_points(p, K, dist), ref, atol=1e-9)


@pytest.mark.parametrize("bad, message", [
    ("few", "at least 3 stops"),
    ("nan", "NaN"),
    ("improper", "proper rotation"),
    ("shape", "image points must be"),
    ("dup", "unique"),
])
def test_bad_input(bad: str, message: str) -> None:
    scene, truth, C, P, corners = _case(stops=6)
    F = truth.base_from_flange_reported.copy()
    stops = list(scene.stop_ids)
    if bad == "few":
        F, C, corners, stops = F[:2], C[:2], corners[:2], stops[:2]
    elif bad == "nan":
        F[3, 0, 3] = np.nan
    elif bad == "improper":
        F[2, :3, :3] *= -1.0
    elif bad == "shape":
        corners = corners[:, :10]
    elif bad == "dup":
        stops[1] = stops[0]
    with pytest.raises(InvalidInputError, match=message):
        he.solve_hand_eye(stops, F, C, P, scene.model.K, scene.model.dist, scene.board.centre_board(), corners)


def test_jackknife_rotation_sigma_counts_tiny_turns() -> None:
    """The jackknife σ of base_from_cam's rotation over the leave-one-out solutions' turns away from the full one,
    each as its exact rotation vector (scipy's log, independent of `rotation_log`): most of these turns are under
    1e-5 rad, which OpenCV's Rodrigues (the route before) returned as zero, so the σ read ≈ 14 % low."""
    from scipy.spatial.transform import Rotation

    scene, truth, C, P, corners = _case(stops=30, pixel_noise_px=0.05)
    r = _solve(scene, truth, C, P, corners, shuffles=0)
    assert r.loo_cam_poses is not None and r.sd_rotation_deg is not None
    B = r.base_from_cam
    turns = Rotation.from_matrix(np.array([Bi[:3, :3] @ B[:3, :3].T for Bi in r.loo_cam_poses])).as_rotvec()
    assert np.count_nonzero(np.linalg.norm(turns, axis=1) < 1e-5) >= 5  # below OpenCV's cut
    n = len(turns)
    expected = math.degrees(math.sqrt((n - 1) / n * float(np.sum((turns - turns.mean(axis=0)) ** 2))))
    assert r.sd_rotation_deg == pytest.approx(expected, rel=1e-9, abs=0)
