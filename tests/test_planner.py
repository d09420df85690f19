"""The planner's numerics against ground truth: the closed-form ΔY, and the first-order error prediction
against a Monte Carlo of the real solver (calibrateCamera + the registration) on exact projections plus
Gaussian corner noise; cell files refused naming the field; bad geometry explained, never a crash."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from vantage.cli.main import cli
from vantage.core import planner
from vantage.core.board import board_centres_cam, delta_y, labelled_corners_cam
from vantage.core.calibration import ViewCorrespondence, calibrate
from vantage.core.plan_cell import cell_from_dict, load_cell, plan_cell, scenario_cell
from vantage.core.registration import register
from vantage.core.simulate import Scenario, build_scene, ground_truth, load_scenario
from vantage.errors import InvalidInputError

SEED = 4


@pytest.fixture(scope="module")
def scene():
    return build_scene(Scenario(), SEED)


def test_cell_stops_equal_the_simulators(scene) -> None:
    cell = scenario_cell(Scenario(), SEED)
    assert np.allclose(cell.world_from_board, np.array(scene.world_from_board), atol=1e-12)
    assert np.allclose(cell.ref_from_world, scene.tracker_from_world)
    assert cell.stop_ids == tuple(scene.stop_ids)


def test_closed_form_delta_y_equals_the_corners_at_any_pose(scene) -> None:
    """Δy from rotations alone equals eq. 1 on the camera-frame corners, for arbitrary camera poses."""
    rng = np.random.default_rng(0)
    for pairing in ("x_edges", "y_edges"):
        board = planner.Board(11, 8, 15.0, pairing=pairing)
        for _ in range(5):
            R = cv2.Rodrigues(rng.normal(size=3))[0]
            cam_from_world = np.eye(4)
            cam_from_world[:3, :3], cam_from_world[:3, 3] = R, rng.normal(scale=500, size=3)
            poses = [cam_from_world @ T for T in scene.world_from_board]
            expected = delta_y(labelled_corners_cam(board, [cv2.Rodrigues(T[:3, :3])[0].ravel() for T in poses],
                                                    [T[:3, 3] for T in poses]))
            got = planner.delta_y_closed_form(board, cam_from_world, np.array(scene.world_from_board))
            assert np.allclose(got, expected, atol=1e-9)


def test_rail_delta_y_equals_ground_truth(scene) -> None:
    out = plan_cell(cell_from_dict({}), SEED)
    truth = ground_truth(scene)
    assert [c["label"] for c in out["candidates"]] == scene.labels
    for c, loc in zip(out["candidates"], truth["locations"], strict=True):
        assert c["predicted_delta_y_mean_mm"] == pytest.approx(loc["delta_y_mean_mm"], abs=1e-9)
        assert c["predicted_delta_y_sum_mm"] == pytest.approx(loc["delta_y_sum_mm"], abs=1e-9)
        assert c["usable"] and c["visible_stops"] == 8
    assert out["delta_y_zero_d_mm"] == pytest.approx(truth["balanced_position"]["d_mm"], abs=0.01)


def _monte_carlo_overall(scene, k: int, sigma: float, trials: int, rng) -> np.ndarray:
    obj = scene.board.object_points()
    cam_from_world = planner.invert(scene.world_from_cam[k])
    out = []
    for _ in range(trials):
        views = []
        for i, T in enumerate(scene.world_from_board):
            T_cb = cam_from_world @ T
            uv = cv2.projectPoints(obj, cv2.Rodrigues(T_cb[:3, :3])[0], T_cb[:3, 3], scene.model.K,
                                   scene.model.dist)[0].reshape(-1, 2)
            views.append(ViewCorrespondence(scene.stop_ids[i], uv + rng.normal(0, sigma, uv.shape), obj))
        result = calibrate(views, scene.model.image_size)
        centres = board_centres_cam(scene.board, [v.rvec for v in result.views], [v.tvec_mm for v in result.views])
        readings = scene.smr_tracker_true + rng.normal(0, 0.02, scene.smr_tracker_true.shape)
        out.append(register(centres, readings, stops=scene.stop_ids, allow_degenerate=True).overall_mm)
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("k", [0, 3])
def test_first_order_prediction_matches_a_monte_carlo_of_the_solver(scene, k: int) -> None:
    """Mean and spread of the overall error over 40 noise draws: within the Monte Carlo's own standard
    error (mean: sd/√40 ≈ 6 %, so 4 of them ≈ 25 %; spread: 35 %)."""
    sigma = 0.021
    cell = scenario_cell(Scenario(), SEED)
    pred = planner.predict_candidate(cell, planner.Candidate(scene.world_from_cam[k]),
                                     planner.NoiseModel(corner_noise_px=sigma, tracker_noise_mm=0.02,
                                                        intrinsics="per_location"))
    mc = _monte_carlo_overall(scene, k, sigma, 40, np.random.default_rng(10 + k))
    se = mc.std() / np.sqrt(len(mc))
    assert abs(pred.overall_mm - mc.mean()) < 4 * se, (pred.overall_mm, mc.mean(), se)
    assert pred.overall_sd_mm == pytest.approx(mc.std(), rel=0.35)


def test_known_intrinsics_predict_less_than_per_location(scene) -> None:
    cell = scenario_cell(Scenario(), SEED)
    cand = planner.Candidate(scene.world_from_cam[0])
    per = planner.predict_candidate(cell, cand, planner.NoiseModel(intrinsics="per_location"))
    known = planner.predict_candidate(cell, cand, planner.NoiseModel(intrinsics="known"))
    assert known.overall_mm < per.overall_mm
    halved = planner.predict_candidate(cell, cand, planner.NoiseModel(intrinsics="known", averaging_n=4))
    assert halved.overall_mm == pytest.approx(known.overall_mm / 2, rel=1e-6)  # σ/√N, linear propagation


def test_shared_intrinsics_pool_the_locations_information(scene) -> None:
    """The shared solve's intrinsics information is the candidate's own plus (L − 1) × the pool's mean: with
    L copies of one location it lies between per_location (L = 1) and known (L → ∞), approaching known."""
    cell = scenario_cell(Scenario(), SEED)
    cand = planner.Candidate(scene.world_from_cam[2])

    def overall(mode: str, L: int | None = None, pool: list | None = None) -> float:
        got = planner.predict_candidate(cell, cand, planner.NoiseModel(intrinsics=mode, shared_locations=L),
                                        pool=pool)
        assert got.overall_mm is not None
        return got.overall_mm

    per, known = overall("per_location"), overall("known")
    assert overall("shared", 1, [cand]) == pytest.approx(per, rel=1e-9)
    six = overall("shared", 6, [cand])
    assert known < six < per
    assert overall("shared", 10**7, [cand]) == pytest.approx(known, rel=1e-3)
    # the pool of the scene's six locations: its mean information, times five, joins the candidate's own
    pool = [planner.Candidate(T) for T in scene.world_from_cam]
    pooled = overall("shared", None, pool)
    assert known < pooled < per
    S = planner.pooled_information(cell, pool, planner.NoiseModel(), planner.VisibilityLimits())
    one = planner.pooled_information(cell, pool[:1], planner.NoiseModel(shared_locations=2),
                                     planner.VisibilityLimits())
    assert S is not None and one is not None and np.all(np.isfinite(S))
    assert planner.pooled_information(cell, pool, planner.NoiseModel(intrinsics="per_location"),
                                      planner.VisibilityLimits()) is None


def test_a_cell_plans_in_the_imports_default_mode_and_says_so() -> None:
    shared = plan_cell(cell_from_dict({"rail": {"locations": 4}}), SEED)
    per = plan_cell(cell_from_dict({"rail": {"locations": 4}, "intrinsics": "per_location"}), SEED)
    assert shared["assumptions"]["intrinsics"] == "shared"
    assert "the import's default" in shared["assumptions"]["intrinsics_note"]
    assert per["assumptions"]["intrinsics"] == "per_location"
    for a, b in zip(shared["candidates"], per["candidates"], strict=True):
        assert a["predicted_overall_mm"] < b["predicted_overall_mm"]  # four locations' views pin the intrinsics
    out = CliRunner().invoke(cli, ["plan", "--help"])
    assert "shared" in out.output


def test_unknown_and_out_of_range_cell_fields_name_the_field() -> None:
    cases = [
        ({"candidates": {"rail": {"start_mm": [0, 0, 0], "direction": [1, 0, 0], "length_mm": 10,
                                  "step_mm": 5, "stepp": 1}}}, "candidates.rail.stepp"),
        ({"candidates": {"grid": {"x_mm": [0, 10, 0], "y_mm": [0, 1, 1], "z_mm": [0, 1, 1]}}}, "candidates.grid.x_mm"),
        ({"candidates": {"ring": {}}}, "candidates.ring"),
        ({"corner_noise_px": -0.1}, "corner_noise_px"),
        ({"averaging_n": 0}, "averaging_n"),
        ({"intrinsics": "pooled"}, "intrinsics"),
        ({"visibility": {"min_stops": 2}}, "visibility.min_stops"),
        ({"rail": {"locatons": 3}}, "rail.locatons"),
        ({"camera": {"width_px": -5}}, "camera.width_px"),
    ]
    for data, field in cases:
        with pytest.raises(InvalidInputError, match=field.replace(".", r"\.")):
            cell_from_dict(data)


def test_simulate_reads_a_cell_file(tmp_path) -> None:
    path = tmp_path / "cell.json"
    path.write_text(json.dumps({"rail": {"locations": 3}, "corner_noise_px": 0.05,
                                "candidates": {"grid": {"x_mm": [0, 0, 1], "y_mm": [-1500, -1000, 500],
                                                        "z_mm": [400, 400, 1]}}}))
    assert load_scenario(path).rail.locations == 3
    assert load_cell(path).noise.corner_noise_px == 0.05


def test_bad_geometry_is_explained_not_a_crash() -> None:
    # on a line through the aim point at its height: far away (squares too small), at the aim point
    # itself, beyond it (the board's back faces the camera), and too close (the board leaves the image)
    cell = cell_from_dict({"candidates": {"grid": {"x_mm": [0, 0, 1], "y_mm": [-10000, 1000, 1000],
                                                   "z_mm": [0, 0, 1]}}})
    out = plan_cell(cell, SEED)
    by_y = {round(c["position_mm"][1]): c for c in out["candidates"]}
    assert any("squares are too small" in r for r in by_y[-10000]["reasons"])
    assert by_y[0]["reasons"] == ["unusable: camera position equals its aim point"]
    assert any("back of the board" in r for r in by_y[1000]["reasons"])
    for y in (-10000, 0, 1000):
        assert not by_y[y]["usable"] and by_y[y]["reasons"][0].startswith("unusable:")
    assert out["best"]["usable"] and out["best"]["position_mm"][1] > -4000  # the near ones are usable
    close = plan_cell(cell_from_dict({"candidates": {"grid": {"x_mm": [0, 0, 1], "y_mm": [-300, -300, 1],
                                                              "z_mm": [100, 100, 1]}}}), SEED)
    assert close["best"] is None
    assert "the board leaves the image" in close["candidates"][0]["reasons"][1]
    assert "none of the 1 candidates is usable" in close["message"]


def test_board_never_fits_the_image() -> None:
    out = plan_cell(cell_from_dict({"camera": {"lens_mm": 60.0}}), SEED)
    assert out["best"] is None
    assert "the board leaves the image (6 candidates)" in out["message"]
    assert all(np.isfinite(c["predicted_delta_y_mean_mm"]) for c in out["candidates"])  # the ΔY curve stays


def test_cli_plan_json_contract(tmp_path) -> None:
    path = tmp_path / "cell.json"
    path.write_text(json.dumps({"candidates": {"rail": {"start_mm": [-840, -1050, 385], "direction": [1, 0, 0],
                                                        "length_mm": 1330, "step_mm": 50}}}))
    result = CliRunner().invoke(cli, ["plan", str(path), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    assert len(out["candidates"]) == 27 and out["kind"] == "rail"
    keys = {"position_mm", "d_mm", "usable", "visible_stops", "predicted_delta_y_mean_mm", "predicted_ex_mm",
            "predicted_ey_mm", "predicted_ez_mm", "predicted_overall_mm", "reasons"}
    assert keys <= set(out["candidates"][0])
    best = out["best"]
    assert best["usable"] and best["predicted_overall_mm"] == min(
        c["predicted_overall_mm"] for c in out["candidates"] if c["usable"])
    assert 0 <= out["delta_y_zero_d_mm"] <= 1330
    assert out["assumptions"]["corner_noise_px"] == 0.021 and out["assumptions"]["averaging_n"] == 1
    table = CliRunner().invoke(cli, ["plan", str(path)])
    assert table.exit_code == 0 and "best: least predicted overall error" in table.output
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"averaging_n": 1.5}))
    refused = CliRunner().invoke(cli, ["plan", str(bad)])
    assert refused.exit_code != 0 and "averaging_n" in refused.output


def test_cli_plan_rrd_holds_the_candidates(tmp_path) -> None:
    from rerun.chunk import RrdReader

    path = tmp_path / "cell.json"
    path.write_text(json.dumps({"candidates": {"rail": {"start_mm": [-840, -1050, 385], "direction": [1, 0, 0],
                                                        "length_mm": 1330, "step_mm": 133}}}))
    rrd = tmp_path / "plan.rrd"
    result = CliRunner().invoke(cli, ["plan", str(path), "--rrd", str(rrd)])
    assert result.exit_code == 0, result.output
    assert rrd.read_bytes()[:4] == b"RRF2"
    entities = {str(c.entity_path) for c in RrdReader(rrd).stream().to_chunks()}
    assert {"/world/plan/candidates", "/world/plan/best"} <= entities


@pytest.mark.parametrize("dist", [[-0.1, 0.05, 0.001, -0.002, 0.01], [0.2, -0.1, 0.001, 0.002, 0.03, 0.1, -0.05, 0.02],
                                  [-0.1, 0.05, 0.0, 0.0, 0.0]])
def test_vectorised_projection_and_jacobians_equal_opencv(dist: list[float]) -> None:
    """`plan_propagation.residual_jacobian` (numpy, batched) against cv2.projectPoints at rvec = 0 (there the
    perturbation ω is rvec's): pixels, ∂/∂ω, ∂/∂δt and ∂/∂(fx, fy, cx, cy, dist); and the tied-fy column
    ∂/∂fx + (fy/fx)·∂/∂fy."""
    from vantage.core import plan_propagation as prop
    from vantage.core.camera_model import CameraModel

    model = CameraModel(fx=1650.0, fy=1640.0, cx=641.0, cy=478.0, dist=np.array(dist),
                        dist_model="rational" if len(dist) == 8 else "k1k2p1p2k3", image_size=(1280, 960))
    rng = np.random.default_rng(3)
    X = rng.uniform([-300, -200, 800], [300, 200, 1500], size=(50, 3))
    cols = list(range(4 + len(dist)))
    uv, J = prop.residual_jacobian(model, X, X, cols, False)           # rvec = tvec = 0: R·X_board = X
    J = J.transpose(2, 1, 0)                                           # (50, 2, 6 + p), OpenCV's layout
    ref, jac = cv2.projectPoints(X, np.zeros(3), np.zeros(3), model.K, model.dist)
    assert np.allclose(uv, ref.reshape(-1, 2), atol=1e-9)
    assert np.allclose(prop.project(model, X), uv, atol=1e-12)
    jac = jac.reshape(50, 2, -1)
    assert np.allclose(J[..., :3], jac[:, :, 0:3], rtol=1e-7, atol=1e-7)
    assert np.allclose(J[..., 3:6], jac[:, :, 3:6], rtol=1e-7, atol=1e-9)
    assert np.allclose(J[..., 8:], jac[:, :, 8:8 + 2 + len(dist)], rtol=1e-7, atol=1e-7)
    assert np.allclose(J[..., 6:8], jac[:, :, 6:8], rtol=1e-9)
    _, tied = prop.residual_jacobian(model, X, X, [0, 2, 3], True)
    tied = tied.transpose(2, 1, 0)
    assert np.allclose(tied[..., 6], jac[:, :, 6] + jac[:, :, 7] * (model.fy / model.fx), rtol=1e-9)


def test_expected_norm_equals_a_large_sample() -> None:
    from vantage.core.plan_propagation import expected_norm

    rng = np.random.default_rng(5)
    for lam in ([1.0, 1.0, 1.0], [1.0, 1e-2, 1e-4], [4.0, 1.0, 0.25]):
        z = rng.standard_normal((1_000_000, 3))
        assert expected_norm(np.array(lam)) == pytest.approx(np.sqrt(z**2 @ np.array(lam)).mean(), rel=2e-3)


@pytest.mark.parametrize(("dist", "cols", "tie"), [
    ([-0.1, 0.05, 0.001, -0.002, 0.01], [0, 1, 2, 3, 4, 5, 6, 7, 8], False),
    ([-0.1, 0.05, 0.001, -0.002, 0.01], [0, 2, 3, 4, 5], True),                      # fy tied to fx
    ([0.2, -0.1, 0.001, 0.002, 0.03, 0.1, -0.05, 0.02], list(range(12)), False),       # rational
    ([-0.1, 0.05, 0.0, 0.0, 0.0], None, False),                                       # known intrinsics
])
def test_survey_normal_equations_equal_the_jacobians_product(dist: list[float], cols: list[int] | None,
                                                             tie: bool) -> None:
    """`survey` sums JᵀJ as its u rows' and v rows' products over their own columns (`row_split_layout`):
    equal to the full product of `residual_jacobian`'s jacobian, for every intrinsics layout."""
    from vantage.core import plan_propagation as prop
    from vantage.core.camera_model import CameraModel

    model = CameraModel(fx=1650.0, fy=1640.0, cx=641.0, cy=478.0, dist=np.array(dist),
                        dist_model="rational" if len(dist) == 8 else "k1k2p1p2k3", image_size=(1280, 960))
    board = planner.Board(11, 8, 15.0)
    rng = np.random.default_rng(8)
    R = np.array([[cv2.Rodrigues(rng.normal(scale=0.3, size=3))[0] for _ in range(3)] for _ in range(2)])
    t = rng.uniform([-60, -40, 700], [60, 40, 900], size=(2, 3, 3))
    obj = board.object_points()
    _, _, normal, has = prop.survey(model, R, t, planner.board_outline_board(board, 0.0), obj,
                                    (board.rows, board.cols), board.centre_board(), (0.0, 89.0, 1.0, 1), cols, tie)
    assert has.all()
    v = np.einsum("cmij,nj->cmni", R, obj)
    _, J = prop.residual_jacobian(model, v + t[:, :, None, :], v, [] if cols is None else cols, tie)
    J = J.reshape(2, 3, J.shape[2], -1)
    expected = J @ np.swapaxes(J, -1, -2)
    assert np.allclose(normal, expected, rtol=1e-12, atol=1e-9 * np.abs(expected).max())


def test_the_plans_products_stay_under_blas_threading_and_equal_one_product(monkeypatch) -> None:
    from vantage.core import plan_propagation as prop

    sizes = []
    real = np.matmul

    def recording(a, b, **kw):
        sizes.append(a.shape[0] * a.shape[1] * b.shape[1])
        return real(a, b, **kw)

    a, b = np.random.default_rng(3).standard_normal((2000, 3)), np.random.default_rng(4).standard_normal((3, 88))
    monkeypatch.setattr(prop.np, "matmul", recording)
    got = prop.single_threaded_product(a, b)
    assert len(sizes) > 1 and max(sizes) < prop._THREADED_PRODUCT
    assert np.allclose(got, a @ b, rtol=1e-15, atol=1e-15)
    assert prop.single_threaded_product(a[:10], b).shape == (10, 88)


def test_the_joint_sample_in_blocks_equals_one_product_and_stays_under_blas_threading(monkeypatch) -> None:
    """`joint_sample` takes its candidates in cache-sized blocks and z's rows in products under BLAS's threading
    cut-off (12 stops: one 256 × 36 × 36 product would be over it): the same sample as one product."""
    from vantage.core import plan_propagation as prop

    C, M = 11, 12
    rng = np.random.default_rng(12)
    root = np.tril(rng.standard_normal((C, 3 * M, 3 * M)))
    weights = rng.uniform(0.0, 1.0, (C, M))
    weights[3, 5] = 0.0                                                 # a stop not visible
    z = prop._unit_normals((prop._JOINT_SAMPLES, 3 * M), 20261217 + M)
    e = z @ np.swapaxes(root, -1, -2)
    expected = (np.sqrt(e[..., 0::3] ** 2 + e[..., 1::3] ** 2 + e[..., 2::3] ** 2) @ weights[:, :, None])[..., 0]
    sizes = []
    real = np.matmul

    def recording(a, b, **kw):
        sizes.append(a.shape[-2] * a.shape[-1] * b.shape[-1])
        return real(a, b, **kw)

    monkeypatch.setattr(prop.np, "matmul", recording)
    got = prop.joint_sample(root, weights)
    assert got.shape == (C, prop._JOINT_SAMPLES)
    assert max(sizes) < prop._THREADED_PRODUCT and len(sizes) > C  # split by rows of z, several blocks
    assert np.allclose(got, expected, rtol=1e-13, atol=0.0)


def test_band_percentiles_equal_numpys() -> None:
    from vantage.core.plan_propagation import percentiles

    rng = np.random.default_rng(9)
    for n in (256, 7, 2, 1):
        sample = rng.standard_normal((5, n))
        qs = (10.0, 90.0, 0.0, 50.0, 100.0)
        for q, got in zip(qs, percentiles(sample, qs), strict=True):
            assert np.array_equal(got, np.percentile(sample, q, axis=1)), (n, q)


def test_the_sphere_quadrature_in_blocks_equals_one_product() -> None:
    from vantage.core import plan_propagation as prop

    lam = np.random.default_rng(2).uniform(1e-4, 1.0, (7, 13, 3))        # 91 covariances: two blocks
    expected = prop._CHI3_MEAN * np.sqrt(lam @ prop._SPHERE_SQ.T).mean(axis=-1)
    got = prop.expected_norm(lam)
    assert got.shape == (7, 13)
    assert np.allclose(got, expected, rtol=1e-15, atol=0.0)
