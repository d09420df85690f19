"""The plan's 10–90 % band and sd against a brute Monte Carlo of the same first-order model, and its sample's
independence from the last bits of the normal equations.

The band (`plan_propagation.band`) is a fixed 256-point sample r = P·L·z of the registration's residuals,
L the Cholesky factor of the centres' covariance Σ. Here the same model's residuals, N(0, P·Σ·Pᵀ), are
drawn 40 000 times another way (numpy's SVD-based multivariate normal, another seed) for candidates of
the three intrinsics modes: the band's p10 and p90 must sit at the brute sample's 10th and 90th
percentiles within the sampling error of a 256-point quantile (3 standard errors of the quantile's
probability, √(p(1 − p)/256) ≈ 0.019), and its sd within 3 standard errors of a 256-point sd.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vantage.core import plan_propagation as prop
from vantage.core import planner
from vantage.core.plan_cell import candidate_poses, cell_from_dict, scenario_cell

SEED = 4
_RAIL = {"start_mm": [-840.0, -1050.0, 385.0], "direction": [1.0, 0.0, 0.0], "length_mm": 1330.0,
         "step_mm": 1330.0 / 4}
_CELLS = {
    "shared": {"candidates": {"rail": _RAIL}},
    "per_location": {"candidates": {"rail": _RAIL}, "intrinsics": "per_location", "averaging_n": 4,
                     "tracker": {"noise_mm": 0.01}},
    "known": {"candidates": {"rail": _RAIL}, "intrinsics": "known", "corner_noise_px": 0.05},
}
_BRUTE = 40_000


def _models(data: dict) -> tuple[list[planner.CandidatePrediction], tuple[np.ndarray, ...]]:
    """The planner's predictions of a cell's candidates and, for the same candidates, the model behind
    them (Σ, P, mask), built as `planner.predict_candidates` builds it."""
    cell_file = cell_from_dict(data)
    cell = scenario_cell(cell_file.scenario, SEED)
    _, candidates, unplaceable, _ = candidate_poses(cell_file)
    assert not unplaceable
    own = candidate_poses(dataclasses.replace(cell_file, candidates=None))
    pool = [c for k, c in enumerate(own[1]) if k not in dict(own[2])]
    noise, limits = cell_file.noise, cell_file.limits
    predictions = planner.predict_candidates(cell, candidates, noise, limits, pool=pool)
    board = cell.board
    world_from_cam = np.array([c.world_from_cam for c in candidates])
    T_cb = np.einsum("cij,mjk->cmik", planner.invert_many(world_from_cam), cell.world_from_board)
    R, t = T_cb[..., :3, :3], T_cb[..., :3, 3]
    known = noise.intrinsics == "known"
    cols, tie = prop.free_intrinsics(cell.model, noise.dist_model, noise.fix_aspect_ratio)
    code, _, normal, _ = prop.survey(cell.model, R, t, planner.board_outline_board(board, cell.board_margin_mm),
                                     board.object_points(), (board.rows, board.cols), board.centre_board(),
                                     (limits.margin_px, limits.max_obliquity_deg, limits.min_square_px,
                                      limits.min_stops), None if known else cols, tie)
    ref_from_cam = np.einsum("ij,cjk->cik", cell.ref_from_world, world_from_cam)
    pooled = planner.pooled_information(cell, pool, noise, limits)
    Sigma, P, mask, _ = prop.residual_model(normal, code < 0, R, t, board.centre_board(), ref_from_cam,
                                            noise.sigma_px, noise.tracker_noise_mm, not known, pooled)
    return predictions, (Sigma, P, mask)


def _brute_overall(Sigma: np.ndarray, P: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(_BRUTE,) the weighted mean over the visible stops of ‖r_m‖, r ~ N(0, P·Σ·Pᵀ), mm."""
    E = P @ Sigma @ P.T
    r = rng.multivariate_normal(np.zeros(len(E)), (E + E.T) / 2, size=_BRUTE, method="svd")
    norms = np.linalg.norm(r.reshape(_BRUTE, -1, 3), axis=2)
    weights = mask / mask.sum()
    return norms @ weights


@pytest.mark.parametrize("mode", list(_CELLS))
def test_the_band_matches_a_brute_monte_carlo_of_its_model(mode: str) -> None:
    predictions, (Sigma, P, mask) = _models(_CELLS[mode])
    rng = np.random.default_rng(97)
    n = prop._JOINT_SAMPLES
    checked = 0
    for c, pred in enumerate(predictions):
        if not pred.usable:
            continue
        brute = _brute_overall(Sigma[c], P[c], mask[c], rng)
        # the same model: the brute sample's mean is the planner's overall (its quadrature), within its error
        assert pred.overall_mm == pytest.approx(brute.mean(), abs=4 * brute.std() / math.sqrt(_BRUTE))
        for p, got in ((0.1, pred.overall_p10_mm), (0.9, pred.overall_p90_mm)):
            allowed = 3 * math.sqrt(p * (1 - p) / n) + 3 * math.sqrt(p * (1 - p) / _BRUTE)
            assert abs(float(np.mean(brute <= got)) - p) <= allowed, (mode, c, p, got, np.quantile(brute, p))
        sd = brute.std()
        kurtosis = float(np.mean((brute - brute.mean()) ** 4)) / sd**4
        sd_se = sd * math.sqrt((kurtosis - 1) / (4 * n))
        assert abs(pred.overall_sd_mm - sd) <= 3 * sd_se, (mode, c, pred.overall_sd_mm, sd)
        checked += 1
    assert checked >= 3


def test_a_band_without_the_registrations_projection_would_fail_the_comparison() -> None:
    """The comparison above tells a wrong band apart: the centres' errors before the registration (Σ
    without P) put the brute sample's percentiles far outside the band's sampling error."""
    predictions, (Sigma, P, mask) = _models(_CELLS["known"])
    c = next(k for k, p in enumerate(predictions) if p.usable)
    brute = _brute_overall(Sigma[c], np.eye(len(P[c])), mask[c], np.random.default_rng(3))
    p10 = predictions[c].overall_p10_mm
    assert abs(float(np.mean(brute <= p10)) - 0.1) > 3 * math.sqrt(0.09 / prop._JOINT_SAMPLES)


@pytest.mark.parametrize("mode", ["shared", "known"])
def test_the_band_follows_the_normal_equations_continuously(mode: str) -> None:
    """Perturbing the normal equations in their last bits (relative 1e-15, as another order of summing
    them would) moves the band no more than it moves the overall error itself (a smooth function of
    them): the Cholesky factor is unique. A sample through eigenvectors within near-equal eigenvalues
    moved p10/p90 by 0.5–3e-3 mm under the same perturbation, the overall by ≤ 2e-9 mm."""
    cell_file = cell_from_dict({**_CELLS[mode], "candidates": {"rail": {**_RAIL, "step_mm": 1330.0 / 29}}})
    cell = scenario_cell(cell_file.scenario, SEED)
    _, candidates, _, _ = candidate_poses(cell_file)
    world_from_cam = np.array([c.world_from_cam for c in candidates])
    T_cb = np.einsum("cij,mjk->cmik", planner.invert_many(world_from_cam), cell.world_from_board)
    R, t = T_cb[..., :3, :3], T_cb[..., :3, 3]
    board, limits, noise = cell.board, cell_file.limits, cell_file.noise
    known = noise.intrinsics == "known"
    cols, tie = prop.free_intrinsics(cell.model, noise.dist_model, noise.fix_aspect_ratio)
    code, _, normal, _ = prop.survey(cell.model, R, t, planner.board_outline_board(board, cell.board_margin_mm),
                                     board.object_points(), (board.rows, board.cols), board.centre_board(),
                                     (limits.margin_px, limits.max_obliquity_deg, limits.min_square_px,
                                      limits.min_stops), None if known else cols, tie)
    usable = (code < 0).sum(axis=1) >= limits.min_stops
    assert usable.sum() >= 20
    ref_from_cam = np.einsum("ij,cjk->cik", cell.ref_from_world, world_from_cam[usable])
    bits = np.random.default_rng(5).uniform(-1e-15, 1e-15, normal[usable].shape)
    bits = bits + np.swapaxes(bits, -1, -2)

    def figures(n: np.ndarray) -> dict[str, np.ndarray]:
        return prop.propagate(n, code[usable] < 0, R[usable], t[usable], board.centre_board(), ref_from_cam,
                              noise.sigma_px, noise.tracker_noise_mm, not known)

    exact, perturbed = figures(normal[usable]), figures(normal[usable] * (1 + bits))
    moved = {k: float(np.max(np.abs(perturbed[k] - exact[k]))) for k in
             ("overall_mm", "overall_p10_mm", "overall_p90_mm", "overall_sd_mm")}
    for key in ("overall_p10_mm", "overall_p90_mm", "overall_sd_mm"):
        assert moved[key] <= 10 * moved["overall_mm"] + 1e-13, moved


def test_a_covariance_cholesky_refuses_is_sampled_through_its_eigendecomposition() -> None:
    """A Σ that is not numerically positive definite (a zero direction) still gives a finite band, the one
    of its eigendecomposition's root; the other candidates of the batch keep their Cholesky factor."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(2, 6, 6))
    good = A[0] @ A[0].T + np.eye(6)
    v = A[1][:, :5]
    singular = v @ v.T  # rank 5
    L = prop._cholesky(np.stack([good, singular]))
    assert np.allclose(L[0], np.linalg.cholesky(good))
    assert np.allclose(L[1] @ L[1].T, singular, atol=1e-12)


def _prediction(d_mm: float, overall: float, p10: float, p90: float) -> planner.CandidatePrediction:
    return planner.CandidatePrediction(
        position_mm=[d_mm, 0.0, 0.0], d_mm=d_mm, label=None, usable=True, visible_stops=8,
        visible_stop_ids=[f"{i:02d}" for i in range(1, 9)], delta_y_mean_mm=1000.0 - d_mm, delta_y_sum_mm=0.0,
        reasons=[], ex_mm=0.0, ey_mm=0.0, ez_mm=0.0, overall_mm=overall, overall_sd_mm=0.01,
        overall_p10_mm=p10, overall_p90_mm=p90)


@pytest.mark.parametrize(("other_mm", "inside"), [(0.055, True), (0.09, False), (0.045, False)])
def test_the_sentences_say_within_only_of_a_value_inside_the_band(other_mm: float, inside: bool) -> None:
    """The best's reason and the comparison sentence are computed from the best's band [p10, p90]: "within"
    only for a value inside it — above p90, or (a band that does not hold its own mean) below p10, not."""
    best = _prediction(0.0, 0.04, 0.05, 0.08)
    reason = planner._best_entry([best, _prediction(500.0, other_mm, 0.01, 0.2)])["reason"]
    assert ("within that spread" in reason) is inside, reason
    rail = [best] + [_prediction(d, 1.0, 0.5, 1.5) for d in (100.0, 200.0, 300.0, 400.0)]
    rail.append(_prediction(1000.0, other_mm, 0.01, 0.2))  # the candidate nearest the ΔY zero
    out = {"best": planner._best_entry(rail[:1]), "delta_y_zero_d_mm": 1000.0}
    sentence = planner._comparison(out, rail)
    assert sentence is not None and ("within the best one's 10–90 % band" in sentence) is inside, sentence
