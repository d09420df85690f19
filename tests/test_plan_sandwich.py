"""Under σ per view the planner predicts the intrinsics' covariance of the import's UNWEIGHTED solve
(`corner_noise.sandwich_covariance`): equal to the dense (JᵀJ)⁻¹·JᵀΣJ·(JᵀJ)⁻¹ of one least-squares problem
over every view's pose and shared intrinsics, and larger than the weighted solve's (JᵀΣ⁻¹J)⁻¹ the planner
used before. Random jacobians (px per unit), σ per view in px; no geometry needed."""

from __future__ import annotations

import numpy as np
import pytest

from vantage.core import plan_propagation as prop
from vantage.core.corner_noise import sandwich_covariance, unweighted_information

P, VIEWS, ROWS = 5, 7, 40  # intrinsics, views, residual rows per view


def _problem(seed: int):
    rng = np.random.default_rng(seed)
    J = [rng.standard_normal((ROWS, 6 + P)) * np.r_[np.full(6, 3.0), np.linspace(0.5, 20.0, P)] for _ in range(VIEWS)]
    g2 = rng.uniform(0.3, 3.0, VIEWS)  # σ_v² / σ_pooled²
    return J, g2


def _dense(J, g2):
    """The intrinsics block of the unweighted and of the weighted solve's covariance, by one dense matrix."""
    n = 6 * VIEWS + P
    A = np.zeros((ROWS * VIEWS, n))
    for v, Jv in enumerate(J):
        A[ROWS * v:ROWS * (v + 1), 6 * v:6 * v + 6] = Jv[:, :6]
        A[ROWS * v:ROWS * (v + 1), 6 * VIEWS:] = Jv[:, 6:]
    s2 = np.repeat(g2, ROWS)
    N = np.linalg.inv(A.T @ A)
    unweighted = N @ (A.T * s2) @ A @ N
    weighted = np.linalg.inv((A.T / s2) @ A)
    return unweighted[6 * VIEWS:, 6 * VIEWS:], weighted[6 * VIEWS:, 6 * VIEWS:]


@pytest.mark.parametrize("seed", [0, 1])
def test_the_sandwich_is_the_unweighted_solves_covariance(seed) -> None:
    J, g2 = _problem(seed)
    normal = np.array([Jv.T @ Jv for Jv in J])[None]                       # (1, M, 6 + p, 6 + p)
    weighed = normal / g2[None, :, None, None]                             # as `weigh_normal` divides them
    visible = np.ones((1, VIEWS), dtype=bool)
    S_u, W = unweighted_information(weighed, g2[None], visible)
    got = sandwich_covariance(S_u, W)[0]
    unweighted, weighted = _dense(J, g2)
    np.testing.assert_allclose(got, unweighted, rtol=1e-9, atol=1e-12 * np.abs(unweighted).max())
    # the weighted solve's (the inverse of the divided normal equations' Schur complement) is another one,
    # smaller in every direction (Gauss–Markov): what the planner predicted before
    old = np.linalg.inv(prop.intrinsics_information(weighed, visible)[0])
    np.testing.assert_allclose(old, weighted, rtol=1e-9, atol=1e-12 * np.abs(weighted).max())
    assert np.linalg.eigvalsh(got - old).min() > 0


def test_equal_sigma_gives_the_inverse() -> None:
    J, _ = _problem(2)
    normal = np.array([Jv.T @ Jv for Jv in J])[None]
    visible = np.ones((1, VIEWS), dtype=bool)
    S_u, W = unweighted_information(normal, np.ones((1, VIEWS)), visible)
    np.testing.assert_allclose(sandwich_covariance(S_u, W)[0], np.linalg.inv(S_u[0]), rtol=1e-9)


def _dense_views(views):
    """The intrinsics block (p, p) of the unweighted solve's covariance per unit pooled σ², (JᵀJ)⁻¹·JᵀΣJ·(JᵀJ)⁻¹,
    and of the weighted one's, (JᵀΣ⁻¹J)⁻¹, of one least-squares problem over `views` [(JᵀJ (6 + p, 6 + p) of
    a view at unit σ, px⁻², g² of its σ)], each view's pose its own and the intrinsics shared: the whole matrix
    assembled and inverted (after scaling it to a unit diagonal), no Schur complement."""
    V, K = len(views), views[0][0].shape[0]
    n, p = 6 * V + K - 6, K - 6
    N, M, Nw = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for v, (normal, g2) in enumerate(views):
        at = np.r_[6 * v:6 * v + 6, 6 * V:n]
        N[np.ix_(at, at)] += normal
        M[np.ix_(at, at)] += g2 * normal
        Nw[np.ix_(at, at)] += normal / g2

    def inverse(A):
        d = 1.0 / np.sqrt(np.diag(A))
        return np.linalg.inv(A * d[:, None] * d[None, :]) * d[:, None] * d[None, :]

    Ninv = inverse(N)
    return (Ninv @ M @ Ninv)[-p:, -p:], inverse(Nw)[-p:, -p:]


@pytest.mark.parametrize("mode", ["per_location", "shared"])
def test_the_planner_predicts_with_the_unweighted_covariance_under_sigma_per_view(mode) -> None:
    """Default scene, seed 4, σ per view steeply shaped: every location's prediction is `propagate` with the
    intrinsics' covariance of the dense unweighted solve (`_dense_views`) over its own stops and, in `shared`
    mode, those of the other L − 1 locations (given to the planner as a pool that holds each of them twice, so
    the pool's (L − 1)/n scaling must halve its sums), not the weighted inverse, which predicts less."""
    from vantage.core import planner
    from vantage.core.corner_noise import NoiseShape, variance_factors
    from vantage.core.simulate import Scenario, build_scene

    scene = build_scene(Scenario(), 4)
    cell = planner.Cell(scene.model, scene.board, np.array(scene.world_from_board), tuple(scene.stop_ids))
    pool = [planner.Candidate(np.asarray(T), float(d), label)
            for T, d, label in zip(scene.world_from_cam, scene.d_mm, scene.labels, strict=True)]
    L = len(pool)
    shape = NoiseShape(a_square=1.5, b_oblique=1.0, square_ref_px=15.0, scale=0.9, views=30, r2=0.4)
    noise = planner.NoiseModel(corner_noise_px=0.03, tracker_noise_mm=0.02, intrinsics=mode, shape=shape,
                               shared_locations=L)
    limits = planner.VisibilityLimits()
    board = cell.board
    T_cb = np.einsum("cij,mjk->cmik", planner.invert_many(np.array([c.world_from_cam for c in pool])),
                     cell.world_from_board)
    R, t = T_cb[..., :3, :3], T_cb[..., :3, 3]
    cols, tie = prop.free_intrinsics(cell.model, noise.dist_model, False)
    code, _, normal, _ = prop.survey(cell.model, R, t, planner.board_outline_board(board, cell.board_margin_mm),
                                     board.object_points(), (board.rows, board.cols), board.centre_board(),
                                     planner.limits_tuple(limits), cols, tie)
    visible = code < 0
    assert visible.all()
    g2 = variance_factors(shape, R, t, cell.model.fx, board.square_mm, board.centre_board())
    weighed = normal / g2[..., None, None]
    ref_from_cam = np.einsum("ij,cjk->cik", cell.ref_from_world, np.array([c.world_from_cam for c in pool]))
    for k in range(L):
        others = [c for c in range(L) if c != k] if mode == "shared" else []
        got = planner.predict_candidates(cell, [pool[k]], noise, limits, pool=[pool[c] for c in others * 2])[0]
        assert got.usable
        views = [(normal[c, m], g2[c, m]) for c in [k, *others] for m in range(len(cell.stop_ids))]
        unweighted, weighted = _dense_views(views)
        pooled = None
        if others:  # the others' information on the intrinsics, of their dense weighted solve
            pooled = np.linalg.inv(_dense_views([(normal[c, m], g2[c, m]) for c in others
                                                 for m in range(len(cell.stop_ids))])[1])
        args = (weighed[k:k + 1], visible[k:k + 1], R[k:k + 1], t[k:k + 1], board.centre_board(),
                ref_from_cam[k:k + 1], noise.sigma_px, noise.tracker_noise_mm, True, pooled)
        sandwich = prop.propagate(*args, unweighted[None])["overall_mm"][0]
        # the dense matrix's condition (≤ 4e8 after scaling, one location's views) times ε bounds the agreement
        assert got.overall_mm == pytest.approx(sandwich, rel=1e-7)
        assert prop.propagate(*args, weighted[None])["overall_mm"][0] < sandwich / 1.0001


def test_the_shared_pool_is_surveyed_once_under_sigma_per_view(monkeypatch) -> None:
    """A plan in `shared` mode with a noise shape surveys the pool once for its information and its (S_u, W)
    (before, `pooled_information` and `pooled_spread` surveyed it each), and the candidates once."""
    from vantage.core import planner
    from vantage.core.corner_noise import NoiseShape
    from vantage.core.simulate import Scenario, build_scene

    scene = build_scene(Scenario(), 4)
    cell = planner.Cell(scene.model, scene.board, np.array(scene.world_from_board), tuple(scene.stop_ids))
    pool = [planner.Candidate(np.asarray(T), float(d), label)
            for T, d, label in zip(scene.world_from_cam, scene.d_mm, scene.labels, strict=True)]
    shape = NoiseShape(a_square=1.5, b_oblique=1.0, square_ref_px=15.0, scale=0.9, views=30, r2=0.4)
    noise = planner.NoiseModel(corner_noise_px=0.03, intrinsics="shared", shape=shape)
    surveyed: list[int] = []
    survey = prop.survey

    def counted(model, R, *args, **kwargs):
        surveyed.append(len(R))
        return survey(model, R, *args, **kwargs)

    monkeypatch.setattr(prop, "survey", counted)
    got = planner.predict_candidates(cell, pool[:2], noise, pool=pool)
    assert all(p.usable for p in got)
    assert surveyed == [len(pool), 2]
