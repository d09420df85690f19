"""The corner-noise model σ(view) (`vantage.core.corner_noise`): fitted on synthetic residuals of a known
shape, its fallbacks, the view geometry it reads, and its hook in the planner's propagation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vantage.core import planner
from vantage.core.corner_noise import (
    MIN_VIEWS,
    NoiseShape,
    fit_shape,
    view_geometry,
    view_rms_px,
    weigh_normal,
)
from vantage.core.plan_cell import scenario_cell
from vantage.core.simulate import Scenario, build_scene
from vantage.errors import InvalidInputError

CORNERS = 88  # the default board's 11 × 8 inner corners


def _views(rng: np.random.Generator, n: int, a: float, b: float, sigma0: float = 0.03
           ) -> tuple[np.ndarray, np.ndarray, list[float], list[int]]:
    """n views of random square size (px) and obliquity (deg) whose residuals (px) are drawn with
    σ = sigma0 · (s / 20)^(−a) · sec(θ)^b, and their `view_rms_px`."""
    square = rng.uniform(10.0, 40.0, n)
    oblique = rng.uniform(5.0, 55.0, n)
    sigma = sigma0 * (square / 20.0) ** (-a) / np.cos(np.radians(oblique)) ** b
    got = [view_rms_px(rng.normal(0.0, s, (CORNERS, 2))) for s in sigma]
    return square, oblique, [g[0] for g in got], [g[1] for g in got]


@pytest.mark.parametrize(("a", "b"), [(1.0, 0.5), (0.0, 1.5), (0.6, 0.0)])
def test_fit_recovers_a_known_shape(a: float, b: float) -> None:
    rng = np.random.default_rng(7)
    square, oblique, rms, corners = _views(rng, 120, a, b)
    shape = fit_shape(square, oblique, rms, corners)
    # 120 views of 88 corners: the log σ of one view scatters by ≈ 1/√(2·170) ≈ 0.054
    assert shape.a_square == pytest.approx(a, abs=0.12)
    assert shape.b_oblique == pytest.approx(b, abs=0.2)
    assert shape.views == 120 and shape.r2 is not None and shape.r2 > 0.5
    # normalised: the corner-weighted mean of g² over the fitted views is 1 (the pooled σ is kept)
    g = shape.factor(square, oblique)
    assert float(np.sum(np.array(corners) * g**2) / np.sum(corners)) == pytest.approx(1.0, rel=1e-9)


def test_fit_is_robust_to_a_few_wild_views() -> None:
    rng = np.random.default_rng(11)
    square, oblique, rms, corners = _views(rng, 100, 1.0, 0.5)
    for k in range(5):  # five views whose detector failed on a few corners: σ × 8
        rms[k] *= 8.0
    shape = fit_shape(square, oblique, rms, corners)
    assert shape.a_square == pytest.approx(1.0, abs=0.2)


def test_no_spread_or_too_few_views_give_the_pooled_sigma() -> None:
    rng = np.random.default_rng(3)
    square, oblique, rms, corners = _views(rng, MIN_VIEWS - 1, 1.0, 1.0)
    few = fit_shape(square, oblique, rms, corners)
    assert few.flat and few.views == 0 and few.r2 is None
    same = fit_shape([20.0] * 30, [30.0] * 30, [0.03] * 30, [CORNERS] * 30)
    assert same.flat
    assert np.all(few.factor(square, oblique) == 1.0)


def test_bad_input_names_what_was_wrong() -> None:
    with pytest.raises(InvalidInputError, match="3 square sizes, 2 obliquities"):
        fit_shape([1.0, 2.0, 3.0], [1.0, 2.0], [0.1, 0.1, 0.1], [9, 9, 9])
    with pytest.raises(InvalidInputError, match="3 seen corners"):
        view_rms_px(np.array([[0.1, 0.1]] * 3 + [[np.nan, np.nan]] * 5))


def test_view_rms_takes_the_pose_off_the_degrees_of_freedom() -> None:
    r = np.full((10, 2), 0.1)
    sigma, n = view_rms_px(r)
    assert n == 10 and sigma == pytest.approx(0.1 * math.sqrt(20 / 14))


def test_view_geometry_of_known_poses() -> None:
    centre = np.array([75.0, 52.5, 0.0])
    t = np.array([0.0, 0.0, 1000.0]) - centre  # the board centre on the optical axis at 1 m, facing the camera
    square, oblique = view_geometry(np.eye(3), t, 1600.0, 15.0, centre)
    assert float(square) == pytest.approx(24.0) and float(oblique) == pytest.approx(0.0, abs=1e-6)
    a = math.radians(30.0)
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    square, oblique = view_geometry(Rx, np.array([0.0, 0.0, 1000.0]) - Rx @ centre, 1600.0, 15.0, centre)
    assert float(oblique) == pytest.approx(30.0, abs=1e-9) and float(square) == pytest.approx(24.0)


def test_the_planner_propagates_each_views_sigma() -> None:
    """The hook: each stop's normal equations divided by g²; g ≡ 2 doubles every predicted error (linear
    propagation, no tracker noise), and a shape that raises the noise of small squares raises the prediction."""
    cell = scenario_cell(Scenario(), 4)
    cand = planner.Candidate(build_scene(Scenario(), 4).world_from_cam[0])
    base = planner.predict_candidate(cell, cand, planner.NoiseModel(intrinsics="known"))
    twice = planner.predict_candidate(cell, cand, planner.NoiseModel(intrinsics="known", shape=NoiseShape(scale=2.0)))
    assert base.overall_mm is not None and twice.overall_mm is not None
    assert twice.overall_mm == pytest.approx(2 * base.overall_mm, rel=1e-9)
    # the scene's squares are ≈ 20 px: with s₀ = 40 px, a = 1 gives g ≈ 2 on every stop
    small = planner.predict_candidate(cell, cand, planner.NoiseModel(
        intrinsics="known", shape=NoiseShape(a_square=1.0, square_ref_px=40.0)))
    assert small.overall_mm is not None and small.overall_mm > 1.5 * base.overall_mm
    normal = np.ones((1, 2, 6, 6))
    assert weigh_normal(None, normal, np.tile(np.eye(3), (1, 2, 1, 1)), np.ones((1, 2, 3)), 1.0, 1.0,
                        np.zeros(3)) is normal


def test_a_session_plan_fits_its_views_noise_and_reports_it() -> None:
    """`plan_measured` fits the shape to the session's own views (`MeasuredLocation.view_sigma_px`): views whose
    σ grows as their squares shrink (a = 1, exactly) give a ≈ 1 in `assumptions.corner_noise_shape`, and raise
    the prediction of the locations that see smaller squares relative to the others; `noise_shape=False` keeps
    one σ for every view."""
    from vantage.core.corner_noise import view_geometry as geometry
    from vantage.core.plan_session import MeasuredLocation, plan_measured

    scene = build_scene(Scenario(), 4)
    board = scene.board
    located = []
    for k, label in enumerate(scene.labels):
        cam_from_world = planner.invert(scene.world_from_cam[k])
        poses = {sid: cam_from_world @ T for sid, T in zip(scene.stop_ids, scene.world_from_board, strict=True)}
        sigma = {sid: (0.03 * 20.0 / float(geometry(T[:3, :3], T[:3, 3], scene.model.fx, board.square_mm,
                                                   board.centre_board())[0]), CORNERS) for sid, T in poses.items()}
        located.append(MeasuredLocation(
            label=label, d_mm=float(scene.d_mm[k]), is_reference=k == 0, cam_from_board=poses,
            tracker_from_cam=scene.tracker_from_world @ scene.world_from_cam[k], overall_error_mm=None,
            delta_y_mean_mm=None, residual_sq_px2=float(sum(s**2 * 2 * CORNERS for s, _ in sigma.values())),
            n_corners=CORNERS * len(poses), view_sigma_px=sigma))
    kw = dict(dist_model="k1k2p1p2k3", tracker_noise_mm=0.0)
    shaped = plan_measured(scene.model, board, located, **kw)
    flat = plan_measured(scene.model, board, located, noise_shape=False, **kw)
    got = shaped["assumptions"]["corner_noise_shape"]
    assert got["views"] == len(located) * len(scene.stop_ids)
    assert got["a_square"] == pytest.approx(1.0, abs=0.05) and got["r2"] > 0.95
    assert flat["assumptions"]["corner_noise_shape"] is None
    ratio = [s["predicted_overall_mm"] / f["predicted_overall_mm"]
             for s, f in zip(shaped["own_locations"]["rows"], flat["own_locations"]["rows"], strict=True)]
    assert max(ratio) / min(ratio) > 1.02  # the locations' order of noise changes, not only its level
