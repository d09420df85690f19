"""The planner's stacked small linear algebra (`vantage.core.plan_linalg`) against numpy's per-matrix LAPACK."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vantage.core import plan_linalg, planner
from vantage.core import plan_propagation as prop
from vantage.core.plan_cell import candidate_poses, cell_from_dict, scenario_cell

_RAIL = {"start_mm": [-840.0, -1050.0, 385.0], "direction": [1.0, 0.0, 0.0], "length_mm": 1330.0, "step_mm": 1330.0 / 9}


def _planner_inputs(data: dict) -> tuple:
    """A cell's survey (normal equations, visibility) and the centre jacobian g of its usable candidates, built as
    `predict_candidates` and `propagate` build them."""
    cell_file = cell_from_dict({"candidates": {"rail": _RAIL}, **data})
    cell = scenario_cell(cell_file.scenario, 4)
    _, candidates, _, _ = candidate_poses(cell_file)
    world_from_cam = np.array([c.world_from_cam for c in candidates])
    T_cb = np.einsum("cij,mjk->cmik", planner.invert_many(world_from_cam), cell.world_from_board)
    R, t = T_cb[..., :3, :3], T_cb[..., :3, 3]
    board, limits, noise = cell.board, cell_file.limits, cell_file.noise
    cols, tie = prop.free_intrinsics(cell.model, noise.dist_model, noise.fix_aspect_ratio)
    known = noise.intrinsics == "known"
    code, _, normal, _ = prop.survey(cell.model, R, t, planner.board_outline_board(board, cell.board_margin_mm),
                                     board.object_points(), (board.rows, board.cols), board.centre_board(),
                                     (limits.margin_px, limits.max_obliquity_deg, limits.min_square_px,
                                      limits.min_stops), None if known else cols, tie)
    centre = R @ board.centre_board()
    C, M = code.shape
    g = np.concatenate([-prop.skew(centre), np.broadcast_to(np.eye(3), (C, M, 3, 3))], axis=-1)
    ref_from_cam = np.einsum("ij,cjk->cik", cell.ref_from_world, world_from_cam)
    ok = (code < 0).sum(axis=1) >= limits.min_stops                    # the candidates `propagate` is given
    return (normal[ok], code[ok] < 0, (ref_from_cam[:, None, :3, :3] @ g)[ok],
            (cell, candidates, R[ok], t[ok], ref_from_cam[ok], cell_file))


def _by_inverse(normal: np.ndarray, visible: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, ...]:
    """g·C⁻¹·gᵀ, g·C⁻¹·Bᵀ and Σ B·C⁻¹·Bᵀ through numpy's inverse of each pose block, one stop at a time."""
    C, M, K, _ = normal.shape
    D, G, E = np.zeros((C, M, 3, 3)), np.zeros((C, M, 3, K - 6)), np.zeros((C, K - 6, K - 6))
    for c in range(C):
        for m in np.flatnonzero(visible[c]):
            inv = np.linalg.inv(normal[c, m, :6, :6])
            B = normal[c, m, 6:, :6]
            D[c, m], G[c, m] = g[c, m] @ inv @ g[c, m].T, g[c, m] @ inv @ B.T
            E[c] += B @ inv @ B.T
    return D, G, E


@pytest.mark.parametrize("data", [{}, {"intrinsics": "known"}, {"candidates": {"rail": {**_RAIL, "start_mm": [
    -1840.0, -1050.0, 385.0], "length_mm": 3400.0, "step_mm": 3400.0 / 9}}}], ids=["shared", "known", "wide"])
def test_poses_eliminated_through_cholesky_equal_the_inverses(data: dict) -> None:
    """D, G and E through one Cholesky factor per stop and whole-stack triangular solves equal the products
    through each pose block's inverse to 1e-12 of their size; the stops not visible give exact zeros (the
    wide rail has stops out of view, the known intrinsics no B)."""
    normal, visible, g, _ = _planner_inputs(data)
    D, G, E = plan_linalg.eliminate_poses(normal, visible, g)
    D_ref, G_ref, E_ref = _by_inverse(normal, visible, g)
    for got, ref in ((D, D_ref), (G, G_ref), (E, E_ref)):
        assert got.shape == ref.shape
        if ref.size:
            assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()
    hidden = ~visible
    assert not np.any(D[hidden]) and not np.any(G[hidden])
    if "candidates" in data:
        assert hidden.any() and visible.any()
    # no g: the Schur complement's subtrahend alone, the same
    assert np.array_equal(plan_linalg.eliminate_poses(normal, visible, None)[2], E)


def test_a_pose_block_that_is_not_positive_definite_goes_through_the_inverse() -> None:
    """One visible stop whose pose block is indefinite (but invertible): the whole stack is done by inverses,
    as before `plan_linalg`, and the figures are those of the inverse."""
    normal, visible, g, _ = _planner_inputs({})
    normal = normal.copy()
    c, m = np.argwhere(visible)[0]
    normal[c, m, 0, 0] = -normal[c, m, 0, 0]
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(normal[c, m, :6, :6])
    D, G, E = plan_linalg.eliminate_poses(normal, visible, g)
    D_ref, G_ref, E_ref = _by_inverse(normal, visible, g)
    for got, ref in ((D, D_ref), (G, G_ref), (E, E_ref)):
        assert np.abs(got - ref).max() <= 1e-12 * np.abs(ref).max()


def _residual_blocks() -> np.ndarray:
    """Every stop's 3×3 residual covariance (mm²) the planner takes eigenvalues of, for three cells."""
    out = []
    for data in ({}, {"intrinsics": "per_location", "averaging_n": 4}, {"intrinsics": "known"}):
        normal, visible, _, (cell, candidates, R, t, ref_from_cam, cell_file) = _planner_inputs(data)
        noise = cell_file.noise
        own = candidate_poses(dataclasses.replace(cell_file, candidates=None))
        pooled = planner.pooled_information(cell, own[1], noise, cell_file.limits)
        Sigma, P, mask, _ = prop.residual_model(normal, visible, R, t, cell.board.centre_board(), ref_from_cam,
                                                noise.sigma_px, noise.tracker_noise_mm, noise.intrinsics != "known",
                                                pooled)
        rows = prop.residual_root(Sigma, P, mask).reshape(len(mask), mask.shape[1], 3, -1)
        out.append((rows @ np.swapaxes(rows, -1, -2)).reshape(-1, 3, 3))
    return np.concatenate(out)


def _awkward_blocks() -> np.ndarray:
    """Symmetric 3×3 matrices with repeated, nearly repeated, zero and tiny eigenvalues, and diagonal ones."""
    rng = np.random.default_rng(5)
    Q = np.linalg.qr(rng.standard_normal((700, 3, 3)))[0]
    lam = np.sort(rng.uniform(0.1, 1.0, (700, 3)), axis=1)
    lam[:100, 1] = lam[:100, 2]                       # a double largest
    lam[100:200, 0] = lam[100:200, 1]                 # a double smallest
    lam[200:300] = lam[200:300, :1]                   # triple
    lam[300:400, 0] = 0.0                             # rank 2
    lam[400:500, :2] = 0.0                            # rank 1
    lam[500:600, 1] = lam[500:600, 2] * (1 + 1e-9)    # nearly double
    lam[600:700, 0] = lam[600:700, 2] * 1e-7          # nearly singular
    A = (Q * lam[:, None, :]) @ np.swapaxes(Q, -1, -2)
    return np.concatenate([A, np.zeros((2, 3, 3)), np.tile(np.eye(3), (2, 1, 1)), np.tile(np.diag([3.0, 1.0, 2.0]),
                                                                                        (2, 1, 1))])


def test_closed_form_eigenvalues_equal_eigvalsh_and_take_most_of_the_planners_blocks(monkeypatch) -> None:
    """Every eigenvalue within 1e-12 of numpy's `eigvalsh` relative to itself (to the matrix's largest for the
    ones numpy puts at zero), on every block the planner produces for three cells and on degenerate ones; the
    closed form (not the fallback) gives most of the planner's blocks."""
    blocks, awkward = _residual_blocks(), _awkward_blocks()
    ref_blocks, ref_awkward = np.linalg.eigvalsh(blocks), np.linalg.eigvalsh(awkward)
    sent: list[int] = []
    real = np.linalg.eigvalsh

    def recording(a: np.ndarray) -> np.ndarray:
        sent.append(len(a))
        return real(a)

    monkeypatch.setattr(np.linalg, "eigvalsh", recording)
    got = plan_linalg.symmetric_eigenvalues_3x3(blocks)
    fallback = sum(sent)
    got_awkward = plan_linalg.symmetric_eigenvalues_3x3(awkward)
    for lam, ref in ((got, ref_blocks), (got_awkward, ref_awkward)):
        scale = np.maximum(np.abs(ref), 1e-12 * np.abs(ref).max(axis=1, keepdims=True))
        scale[scale == 0.0] = 1.0
        assert np.all(np.abs(lam - ref) <= 1e-12 * scale)
        assert np.all(np.diff(lam, axis=1) >= 0.0)
    assert len(blocks) == 240 and fallback < 0.5 * len(blocks)
    assert plan_linalg.symmetric_eigenvalues_3x3(blocks.reshape(-1, 8, 3, 3)).shape == (len(blocks) // 8, 8, 3)
