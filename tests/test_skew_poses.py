"""Skew γ = K[0, 1] honoured where the analysis poses views and refines the hand-eye: OpenCV's `projectPoints`,
`solvePnP` and `undistortPoints` ignore K[0, 1], so every place that hands them a skewed K must put γ back.

Synthetic corners (a 9 × 6 board of 25 mm squares seen from 400–650 mm, 640 × 480 px, Zhang's γ = 0.2045 px
and a larger 5 px) projected by `vantage.core.projection.project_cam`, the model every refinement shares; each
test fails where OpenCV's γ-less projection is used (by 0.03–0.8 px, 0.1–2 mm)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vantage.cli.main import cli
from vantage.core import handeye_refine, handeye_replicates, plan_jacobian, reposing
from vantage.core.calibration import CalibrationOptions, ViewCorrespondence, calibrate, undistort_maps
from vantage.core.camera_model import CameraModel
from vantage.core.projection import intrinsic_vector, project_cam, remove_skew, unskewed
from vantage.core.resampling import pose_std, resample_calibration, resample_intrinsics

GAMMAS = (0.2045, 5.0)  # px: Zhang's published camera, and a strongly skewed synthetic one
DIST = np.array([-0.23, 0.19, 1e-3, -5e-4, 0.0])
OBJ = np.array([[c * 25.0, r * 25.0, 0.0] for r in range(6) for c in range(9)])
POSES = [(np.array([0.15, -0.25, 0.05]), np.array([-90.0, -60.0, 420.0])),
         (np.array([-0.3, 0.1, -0.1]), np.array([-120.0, -40.0, 520.0])),
         (np.array([0.05, 0.35, 0.2]), np.array([-60.0, -90.0, 650.0]))]


def _K(gamma: float) -> np.ndarray:
    return np.array([[832.5, gamma, 303.96], [0.0, 832.53, 206.59], [0.0, 0.0, 1.0]])


def _project(K: np.ndarray, dist: np.ndarray, r: np.ndarray, t: np.ndarray, obj: np.ndarray = OBJ) -> np.ndarray:
    """px of board points (mm) under cam_from_board (r rad, t mm): the skew-honouring model of the module doc."""
    return project_cam(Rotation.from_rotvec(r).apply(obj) + t,
                       intrinsic_vector(K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], dist))


def _views(K: np.ndarray, noise_px: float = 0.0, seed: int = 0) -> list[ViewCorrespondence]:
    rng = np.random.default_rng(seed)
    return [ViewCorrespondence(f"v{i}", _project(K, DIST, r, t) + rng.normal(0, noise_px, (len(OBJ), 2)), OBJ)
            for i, (r, t) in enumerate(POSES)]


def _independent_pose(view: ViewCorrespondence, K: np.ndarray, dist: np.ndarray, r0: np.ndarray,
                      t0: np.ndarray) -> np.ndarray:
    """(rvec, tvec) by MINPACK over `project_cam` (no OpenCV, no shared Jacobian)."""
    fit = least_squares(lambda x: (_project(K, dist, x[:3], x[3:], view.object_points_mm)
                                   - view.image_points_px).ravel(), np.concatenate([r0, t0]),
                        method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return np.asarray(fit.x)


@pytest.mark.parametrize("gamma", GAMMAS)
def test_solve_and_refine_pose_under_a_skewed_model_find_the_true_pose(gamma: float) -> None:
    K = _K(gamma)
    for view, (r, t) in zip(_views(K), POSES, strict=True):
        rs, ts = reposing.solve_pose(view, K, DIST)
        assert np.abs(rs - r).max() < 1e-9 and np.abs(ts - t).max() < 1e-6  # OpenCV's γ-less pose: 0.1–2 mm off
        rr, tr = reposing.refine_pose(view, K, DIST, r + 1e-3, t + 0.5)
        assert np.abs(rr - r).max() < 1e-9 and np.abs(tr - t).max() < 1e-6


def test_a_skewed_pose_is_the_least_squares_minimum_not_that_of_the_points_moved_by_the_skew() -> None:
    """With noise the pose of OpenCV on K₀·K⁻¹-moved points (an unskewed equivalent, differently weighted) is
    refined to the skewed model's own minimum, which an independent solver confirms."""
    K = _K(GAMMAS[1])
    for view in _views(K, noise_px=0.3, seed=4):
        rs, ts = reposing.solve_pose(view, K, DIST)
        ref = _independent_pose(view, K, DIST, rs, ts)
        assert np.abs(rs - ref[:3]).max() < 1e-9 and np.abs(ts - ref[3:]).max() < 1e-6
        moved = ViewCorrespondence(view.name, remove_skew(view.image_points_px, K), OBJ)
        r0, t0 = reposing.solve_pose(moved, unskewed(K), DIST)  # the equivalent unskewed problem: near, not equal
        assert np.abs(t0 - ts).max() < 0.05


@pytest.mark.parametrize("gamma", GAMMAS)
def test_reposer_under_skewed_replicates_equals_each_views_own_minimum(gamma: float) -> None:
    """σ(ΔY)'s re-posing (all views under many models at once) with skewed replicates, γ varying among them too."""
    K0 = _K(gamma)
    views = _views(K0, noise_px=0.1, seed=1)
    poses = [reposing.solve_pose(v, K0, DIST) for v in views]
    rvecs, tvecs = np.array([p[0] for p in poses]), np.array([p[1] for p in poses])
    Ks = np.array([K0, _K(gamma * 1.3), _K(gamma * 0.6)])
    Ks[1, 0, 0] += 0.8
    Ks[2, 1, 2] -= 0.5
    dists = np.array([DIST, DIST * 1.01, DIST * 0.99])
    for dist_cols in (5, 8):  # the vectorised projection, and a rational model's OpenCV branch
        d = np.zeros((3, dist_cols))
        d[:, :5] = dists
        R = reposing.Reposer(views, rvecs, tvecs).repose(Ks, d, K0, d[0])
        for k in range(3):
            for i, v in enumerate(views):
                ref = _independent_pose(v, Ks[k], d[k], rvecs[i], tvecs[i])
                assert np.abs(R[k, i] - Rotation.from_rotvec(ref[:3]).as_matrix()).max() < 1e-9


def test_reposers_thin_prism_branch_honours_skew() -> None:
    """A 12-coefficient model goes to OpenCV one model at a time: its γ is put back (thin-prism terms 0 here,
    so the vectorised 8-coefficient answer is the reference)."""
    K0 = _K(GAMMAS[1])
    views = _views(K0, noise_px=0.1, seed=2)
    poses = [reposing.solve_pose(v, K0, DIST) for v in views]
    rvecs, tvecs = np.array([p[0] for p in poses]), np.array([p[1] for p in poses])
    Ks = np.array([_K(4.0), _K(6.0)])
    d8, d12 = np.zeros((2, 8)), np.zeros((2, 12))
    d8[:, :5] = d12[:, :5] = DIST
    a = reposing.Reposer(views, rvecs, tvecs).repose(Ks, d8, K0, d8[0])
    b = reposing.Reposer(views, rvecs, tvecs).repose(Ks, d12, K0, d12[0])
    assert np.abs(a - b).max() < 1e-9


@pytest.mark.parametrize("gamma", GAMMAS)
def test_pose_sigma_and_rms_under_a_skewed_model_see_no_residual_on_exact_corners(gamma: float) -> None:
    """`pose_std` (σ(ΔY) from one pose, a shared model's per-view RMS): exact corners leave no residual."""
    K = _K(gamma)
    for view, (r, t) in zip(_views(K), POSES, strict=True):
        _, rms = pose_std(view, K, DIST, r, t)
        assert rms < 1e-6  # OpenCV's γ-less projection: γ·y'' = 0.01–0.8 px


def test_vectorised_projection_with_jacobian_is_the_shared_model_with_skew() -> None:
    K = np.array([_K(GAMMAS[0]), _K(GAMMAS[1])])
    r, t = POSES[0]
    p = np.broadcast_to(Rotation.from_rotvec(r).apply(OBJ) + t, (2, len(OBJ), 3)).copy()
    dist = np.array([DIST, DIST])
    uv, jac = reposing.project_with_jacobian(p, K, dist)
    uv_r, jac_r = handeye_replicates.project_with_jacobian(p[1], K[1], np.concatenate([DIST, np.zeros(7)]))
    for k in range(2):
        ref = project_cam(p[k], intrinsic_vector(K[k, 0, 0], K[k, 1, 1], K[k, 0, 2], K[k, 1, 2], K[k, 0, 1], DIST))
        assert np.abs(uv[k] - ref).max() < 1e-9
        for j in range(3):
            step = np.zeros(3)
            step[j] = 1e-4
            iv = intrinsic_vector(K[k, 0, 0], K[k, 1, 1], K[k, 0, 2], K[k, 1, 2], K[k, 0, 1], DIST)
            numeric = (project_cam(p[k] + step, iv) - project_cam(p[k] - step, iv)) / 2e-4
            assert np.abs(jac[k, :, :, j] - numeric).max() < 1e-6
    # handeye_replicates' OpenCV branch (a 12-coefficient model, thin-prism terms 0) agrees with the vectorised one
    assert np.abs(uv_r - uv[1]).max() < 1e-9 and np.abs(jac_r - jac[1]).max() < 1e-9
    long = handeye_refine.project_points(p[1], K[1], np.concatenate([DIST, np.zeros(7)]))
    assert np.abs(long - uv[1]).max() < 1e-9


def test_handeye_refinement_jacobian_honours_skew() -> None:
    """The hand-eye refinement's analytic Jacobian against forward differences of its own (skewed) residuals
    at the start, where the analytic one is exact: OpenCV's γ-less rows differ by γ/fy of the v row."""
    K = _K(GAMMAS[1])
    X = handeye_refine.rigid(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [20.0, -10.0, 60.0])
    B = handeye_refine.rigid(Rotation.from_rotvec([2.9, 0.2, -0.1]).as_matrix(), [600.0, 100.0, 900.0])
    cams = np.array([handeye_refine.rigid(Rotation.from_rotvec(r).as_matrix(), t) for r, t in POSES])
    F = B @ cams @ handeye_refine.invert(X)  # base_from_flange = base_from_cam · cam_from_board · board_from_flange
    observed = handeye_refine.project_corners(cams, OBJ, K, DIST)
    problem = handeye_refine.RefinementProblem(F, OBJ, observed, K, DIST, B, X)
    x = np.zeros(12)
    analytic, numeric = problem.jacobian(x), problem.jacobian_numeric(x)
    rows_u = np.arange(0, len(analytic), 2)
    scale = np.abs(numeric).max(axis=0)
    assert np.max(np.abs(analytic - numeric) / scale) < 2e-4
    assert np.max(np.abs(analytic[rows_u] - numeric[rows_u]) / scale) < 2e-4


@pytest.mark.parametrize("gamma", GAMMAS)
def test_planner_projection_and_jacobian_honour_skew(gamma: float) -> None:
    """The planner's projection (pose and intrinsics columns) against the shared model with γ, by central
    differences; γ itself is held (the planner frees none)."""
    K = _K(gamma)
    model = CameraModel(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], dist=DIST, dist_model="k1k2p1p2k3",
                        image_size=(640, 480), skew=gamma)
    cols, tie = plan_jacobian.free_intrinsics(model, "k1k2p1p2k3", fix_aspect_ratio=False)
    r, t = POSES[1]
    v = Rotation.from_rotvec(r).apply(OBJ)
    uv, J = plan_jacobian.residual_jacobian(model, v + t, v, cols, tie)  # J (6 + q, 2, N)
    theta = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *DIST])

    def pixels(x: np.ndarray) -> np.ndarray:  # x: ω (3) rad, δt (3) mm, then the intrinsics of `cols`
        th = theta.copy()
        th[cols] = x[6:]
        p = v + t + np.cross(x[:3], v) + x[3:6]
        return project_cam(p, intrinsic_vector(th[0], th[1], th[2], th[3], gamma, th[4:]))

    x0 = np.concatenate([np.zeros(6), theta[cols]])
    assert np.abs(uv - pixels(x0)).max() < 1e-9
    steps = np.concatenate([[1e-6] * 3, [1e-4] * 3, [1e-3] * 4, [1e-6] * (len(cols) - 4)])
    for c, h in enumerate(steps):
        e = np.zeros(len(x0))
        e[c] = h
        numeric = (pixels(x0 + e) - pixels(x0 - e)) / (2 * h)
        scale = np.abs(numeric).max() + 1.0
        assert np.abs(J[c].T - numeric).max() / scale < 1e-6, c


def test_jackknife_of_a_skewed_calibration_holds_gamma_and_matches_the_unskewed_equivalent() -> None:
    """OpenCV's calibrateCamera refuses a non-zero K[0, 1] (it raised out of the jackknife): each replicate is
    solved on the points moved by K₀·K⁻¹ with γ held, so its σ are those of the equivalent unskewed problem."""
    K = _K(GAMMAS[1])
    views = _views(K, 0.1) + [ViewCorrespondence(v.name + "b", v.image_points_px + 0.05, OBJ)
                              for v in _views(K, 0.1, seed=3)]
    skewed = calibrate(views, (640, 480), CalibrationOptions(skew=True))
    reps = resample_calibration(skewed, 6)
    assert reps is not None and np.all(reps.K[:, 0, 1] == skewed.K[0, 1])
    moved = [ViewCorrespondence(v.name, remove_skew(v.image_points_px, skewed.K), OBJ) for v in views]
    ref = resample_intrinsics(moved, (640, 480), skewed.options, unskewed(skewed.K), skewed.dist, 6)
    assert ref is not None
    for name in ("fx", "fy", "cx", "cy"):
        a, b = reps.std[name], ref.std[name]
        assert a is not None and b is not None and abs(a - b) < 0.02 * b, name


def test_calibrate_skew_with_the_default_jackknife_runs(tmp_path: Path) -> None:
    """`vantage calibrate --skew` with resampling on (the default): on OpenCV 5 it was an internal error."""
    views = _views(_K(GAMMAS[1]), 0.1) + _views(_K(GAMMAS[1]), 0.1, seed=3)
    doc = {"image_size": [640, 480], "board": {"cols": 9, "rows": 6, "square_mm": 25.0}, "corner_order": "as_given",
           "views": [{"name": f"v{i}", "image_points": v.image_points_px.tolist()} for i, v in enumerate(views)]}
    path = tmp_path / "corners.json"
    path.write_text(json.dumps(doc))
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(path), "--model", "k1k2", "--skew", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    assert abs(out["skew"] - GAMMAS[1]) < 1.0 and out["std_resampled"]["method"] == "jackknife"
    assert all(out["std_resampled"][k] > 0 for k in ("fx", "fy", "cx", "cy"))


@pytest.mark.parametrize("gamma", GAMMAS)
def test_undistortion_map_of_a_skewed_model_samples_where_the_model_projects(gamma: float) -> None:
    """The recording's undistortion map: each pixel of the undistorted image (K without distortion) samples
    the source pixel the skewed model projects its ray to (OpenCV's map alone is off by γ·y'': 0.05–1.1 px)."""
    K = _K(gamma)
    model = CameraModel(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], dist=DIST, dist_model="k1k2p1p2k3",
                        image_size=(640, 480), skew=gamma)
    map1, map2 = undistort_maps(model)
    v, u = np.mgrid[20:480:40, 20:640:40]
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1).astype(np.float64)
    rays = pix @ np.linalg.inv(K).T
    src = _project(K, DIST, np.zeros(3), np.zeros(3), rays)
    got = np.stack([map1[v.ravel(), u.ravel()], map2[v.ravel(), u.ravel()]], axis=1)
    assert np.abs(got - src).max() < 2e-3  # float32 maps
