"""The hand-eye on partial views (a ChArUco board partly seen, a chessboard cut by the image border): the
observed corners with their ids (NaN rows for the unseen ones) enter the refinement, not the poses' own
projections; the exact leave-one-out; and the intrinsics drift check (`vantage.core.handeye_intrinsics`: fx,
fy, cx, cy of the first vs the last third of the stops). The simulator's eye-in-hand robot, its corners
projected through the true camera with 0.05 px noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vantage.core import handeye as he
from vantage.core import handeye_checks as hc
from vantage.core.handeye_intrinsics import intrinsics_drift_check
from vantage.core.simulate import build_scene, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.errors import InvalidInputError


def _scene(stops: int):
    sc = scenario_from_dict({"path": {"kind": "pickplace", "stops": stops}, "rail": {"locations": 1},
                             "robot": {"enabled": True, "mount": "eye_in_hand"}})
    scene = build_scene(sc, 4)
    return scene, robot_truth(scene)


def _pnp(P, corners, K, dist):
    out = []
    for c in corners:
        seen = np.isfinite(c).all(axis=1)
        ok, rvec, tvec = cv2.solvePnP(P[seen], c[seen], K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        out.append(he.rigid(cv2.Rodrigues(rvec)[0], tvec.ravel()))
    return np.array(out)


def test_partial_views_use_their_observed_corners() -> None:
    scene, truth = _scene(12)
    K, dist, P = scene.model.K, scene.model.dist, scene.board.object_points()
    C_true = np.array([v.cam_from_board for v in scene.views[0]])
    corners = he.project_corners(C_true, P, K, dist)
    corners = corners + 0.05 * np.random.default_rng(1).standard_normal(corners.shape)
    # every other view cut by an image border through its board: the corners right of it (40 %) are not seen
    cut = corners.copy()
    for i in range(0, len(cut), 2):
        cut[i][cut[i][:, 0] > np.quantile(cut[i][:, 0], 0.6)] = np.nan
    seen = np.isfinite(cut).all(axis=-1).sum(axis=1)
    assert (seen[::2] < len(P)).all() and (seen[::2] >= 6).all(), seen
    C = _pnp(P, cut, K, dist)
    r = he.solve_hand_eye(scene.stop_ids, truth.base_from_flange_reported, C, P, K, dist,
                          scene.board.centre_board(), cut, mount="eye_in_hand", shuffles=0)
    cam, cam_true = r.flange_from_cam, truth.flange_from_cam
    err_mm = float(np.linalg.norm(cam[:3, 3] - cam_true[:3, 3]))
    err_deg = he.rotation_angle_deg(cam[:3, :3], cam_true[:3, :3])
    print(f"partial views: {err_mm:.4f} mm, {err_deg:.5f} deg; {r.corners_source}; rms {r.reprojection_rms_px:.4f}")
    assert r.method == "refined" and "observed corners by id: 6 partial views" in r.corners_source
    assert err_mm < 1.0 and err_deg < 0.05
    # the unseen corners count nowhere: the RMS is the noise of the seen ones (0.05 px per coordinate)
    assert 0.03 < r.reprojection_rms_px < 0.08
    # a view that sees too few corners is refused by name
    few = cut.copy()
    few[3][5:] = np.nan
    with pytest.raises(InvalidInputError, match=rf"stop {scene.stop_ids[3]}: 5 corners seen"):
        he.solve_hand_eye(scene.stop_ids, truth.base_from_flange_reported, C, P, K, dist,
                          scene.board.centre_board(), few, mount="eye_in_hand", shuffles=0)


def _tilted_views(P: np.ndarray, n: int, seed: int) -> np.ndarray:
    """(n, 4, 4) cam_from_board, mm: the board 500–700 mm ahead, tilted up to ±30° about its x and y axes
    (views that tell the focal length from the depth, as a calibration capture's do)."""
    rng = np.random.default_rng(seed)
    centre = P.mean(axis=0)
    out = []
    for _ in range(n):
        R = cv2.Rodrigues(np.radians([rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-10, 10)]))[0]
        t = np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), rng.uniform(500, 700)]) - R @ centre
        out.append(he.rigid(R, t))
    return np.array(out)


def test_intrinsics_drift_names_a_focal_length_that_grows() -> None:
    scene, _ = _scene(3)
    K, dist, P = scene.model.K, scene.model.dist, scene.board.object_points()
    C_true = _tilted_views(P, 30, 5)
    rng = np.random.default_rng(2)
    steady = he.project_corners(C_true, P, K, dist) + 0.05 * rng.standard_normal((len(C_true), len(P), 2))
    stops = tuple(f"{i + 1:02d}" for i in range(30))
    ok = intrinsics_drift_check(stops, P, steady, K, dist, scene.model.image_size)
    print(ok.value)
    assert ok.status == "ok", ok
    # the last third of the stops seen with a focal length +0.7 % (the camera warming up)
    warm = K.copy()
    warm[0, 0] *= 1.007
    warm[1, 1] *= 1.007
    drifted = steady.copy()
    drifted[20:] = he.project_corners(C_true[20:], P, warm, dist) + 0.05 * rng.standard_normal((10, len(P), 2))
    bad = intrinsics_drift_check(stops, P, drifted, K, dist, scene.model.image_size)
    print(bad.value, "|", bad.message)
    assert bad.status == "warn" and bad.message.startswith(("fx", "fy")) and "fx +0.7" in bad.value
    assert "warm" in bad.action
    # and the verdict says so
    assert hc.verdict((bad,), 0.3, 60.0)["verdict"] == "poor data"
    # without detected corners it says it was not tested
    none = intrinsics_drift_check(stops, P, None, K, dist, scene.model.image_size)
    assert none.status == "ok" and none.message.startswith("not tested")


def test_exact_leave_one_out_matches_full_re_solves() -> None:
    """`loo_exact` (Gauss–Newton from the one-step estimate) lands where scipy's full re-solve does, on
    partial views too."""
    from vantage.core.handeye_refine import RefinementProblem, loo_exact, refine, robust_weights

    scene, truth = _scene(10)
    K, dist, P = scene.model.K, scene.model.dist, scene.board.object_points()
    C_true = np.array([v.cam_from_board for v in scene.views[0]])
    corners = he.project_corners(C_true, P, K, dist) + 0.1 * np.random.default_rng(3).standard_normal((10, len(P), 2))
    corners[1][corners[1][:, 0] > np.quantile(corners[1][:, 0], 0.5)] = np.nan
    C = _pnp(P, corners, K, dist)
    F = he.invert(truth.base_from_flange_reported)  # the dual problem, as solve_hand_eye poses it
    start = he.closed_form(F, C, scene.board.centre_board(), ("tsai",))["tsai"]
    problem = RefinementProblem(F, P, corners, K, dist, start.base_from_cam, start.flange_from_board)
    res = refine(problem)
    r = problem.residuals(res.x)
    fast = loo_exact(problem, res.x, res.jac, r * robust_weights(r), 10, 2 * len(P))
    for i, x_i in enumerate(fast):
        full = refine(problem, res.x, np.arange(10) != i).x
        np.testing.assert_allclose(x_i, full, atol=2e-7)
