"""The planner's batched shortcuts compute the plain formulas to round-off, and a plan is the same bytes run to run.

Each shortcut is checked against the definition it replaces: the survey's normal equations (each image row's
products written in place, assembled by one gather) against JᵀJ of the plain jacobian; the registration's
projection (the reciprocal of its diagonal AᵀA) against I − A·pinv(AᵀA)·Aᵀ; the intrinsics' verdict (a
Frobenius bound first, the eigenvalues only where it is not sure) against the eigenvalues' own. Round-off
only: `tests/test_plan_figures.py` holds every printed figure of its fixed plans to 1e-9 relative.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

from vantage.core import plan_propagation as prop
from vantage.core import planner
from vantage.core.plan_cell import cell_from_dict, plan_cell, scenario_cell
from vantage.core.plan_jacobian import residual_jacobian
from vantage.core.plan_linalg import project_rows, registration_factors
from vantage.core.registration import COLLINEAR_RATIO
from vantage.core.simulate import Scenario

_RAIL = {"start_mm": [-840.0, -1050.0, 385.0], "direction": [1.0, 0.0, 0.0], "length_mm": 1330.0}


@pytest.mark.parametrize(("dist_model", "tie_fy", "known"), [("k1k2p1p2k3", False, False), ("k1k2", True, False),
                                                             ("k1k2p1p2k3", False, True)])
def test_the_surveys_normal_equations_are_the_plain_jacobians_product(dist_model: str, tie_fy: bool,
                                                                     known: bool) -> None:
    cell = scenario_cell(Scenario(), 4)
    board = cell.board
    positions = np.array([[-600.0 + 150.0 * k, -1050.0, 385.0] for k in range(5)])
    world_from_cam = np.array([planner.invert(planner.invert(T)) for T in _aimed(positions)])
    T_cb = np.einsum("cij,mjk->cmik", planner.invert_many(world_from_cam), cell.world_from_board)
    R, t = T_cb[..., :3, :3], T_cb[..., :3, 3]
    cols, tie = prop.free_intrinsics(cell.model, dist_model, tie_fy)
    free = None if known else cols
    code, _, normal, has_normal = prop.survey(
        cell.model, R, t, planner.board_outline_board(board, cell.board_margin_mm), board.object_points(),
        (board.rows, board.cols), board.centre_board(), planner.limits_tuple(planner.VisibilityLimits()), free,
        tie)
    assert has_normal.all() and normal.flags.c_contiguous
    v = np.einsum("cmij,nj->cmni", R, board.object_points())
    _, J = residual_jacobian(cell.model, v + t[:, :, None, :], v, [] if known else cols, tie)  # (C, M, K, 2, N)
    J = J.reshape(J.shape[:3] + (-1,))
    plain = J @ np.swapaxes(J, -1, -2)
    scale = np.abs(plain).max(axis=(-1, -2), keepdims=True)
    assert np.abs(normal - plain).max() < 1e-12 * scale.max()
    assert (np.abs(normal - plain) <= 1e-12 * scale).all()            # every stop, every entry (zeros included)


def _aimed(positions: np.ndarray) -> np.ndarray:
    from vantage.core.simulate import geometry
    return np.array([geometry.look_at(p, Scenario().rail.aim_point_mm) for p in positions])


def _projection_by_pinv(centres: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The definition: I − A·pinv(AᵀA)·Aᵀ over the rigid motions of the visible centres (`registration_projection`)."""
    C, M = mask.shape
    n_vis = mask.sum(axis=1, keepdims=True)
    q = centres - (centres * mask[..., None]).sum(axis=1, keepdims=True) / np.maximum(n_vis, 1)[..., None]
    q = q * mask[..., None]
    w, V = np.linalg.eigh(np.swapaxes(q, -1, -2) @ q)
    sv = np.sqrt(np.clip(w, 0.0, None))
    roll = np.where(sv[:, 1] < COLLINEAR_RATIO * sv[:, 2], 0.0, 1.0)
    axes = V * np.stack([np.ones(C), np.ones(C), roll], axis=-1)[:, None, :]
    A = np.concatenate([-prop.skew(q) @ axes[:, None], np.broadcast_to(np.eye(3), (C, M, 3, 3))], axis=-1)
    A = (A * mask[..., None, None]).reshape(C, 3 * M, 6)
    At = np.swapaxes(A, -1, -2)
    out: np.ndarray = np.eye(3 * M) - A @ np.linalg.pinv(At @ A, rcond=1e-10) @ At
    return out


def test_the_registrations_projection_is_the_pseudo_inverses() -> None:
    rng = np.random.default_rng(11)
    M = 7
    line = np.outer(np.linspace(-200.0, 200.0, M), [0.6, 0.8, 0.0]) + [100.0, -50.0, 1200.0]
    centres = np.stack([line + rng.normal(0.0, 80.0, line.shape),        # spread
                        line + rng.normal(0.0, 0.1, line.shape),         # collinear: the roll left free
                        line + rng.normal(0.0, 30.0, line.shape),        # two stops not visible
                        line + rng.normal(0.0, 30.0, line.shape),        # two visible: a line
                        line + rng.normal(0.0, 30.0, line.shape)])       # one visible: translation only
    mask = np.ones((5, M))
    mask[2, [1, 4]] = 0.0
    mask[3, 2:] = 0.0
    mask[4, 1:] = 0.0
    got = prop.registration_projection(centres, mask)
    want = _projection_by_pinv(centres, mask)
    assert np.abs(got - want).max() < 1e-12
    assert np.allclose(np.trace(got, axis1=1, axis2=2), [3 * M - 6, 3 * M - 5, 3 * M - 6, 3 * M - 5, 3 * M - 3])
    # the plan applies P by its factors (`project_rows`) without forming it: the same product to rounding
    X = rng.normal(0.0, 1.0, (5, 3 * M, 3 * M))
    applied = project_rows(*registration_factors(centres, mask), mask, X)
    assert np.abs(applied - want @ X).max() < 1e-12 * np.abs(X).max()


def test_the_intrinsics_verdict_is_the_eigenvalues() -> None:
    rng = np.random.default_rng(5)
    p = 9
    Q, _ = np.linalg.qr(rng.normal(size=(p, p)))
    matrices = []
    for cond in (1e2, 1e8, 1e13, 0.7e14, 1.5e14, 1e16):
        lam = np.geomspace(1.0, 1.0 / cond, p)
        matrices.append((Q * lam) @ Q.T)
    matrices.append(np.zeros((p, p)))                                  # exactly singular
    Sn = np.array(matrices)
    inv, cond = prop.inverse_and_condition(Sn)
    lam = np.abs(np.linalg.eigvalsh(Sn))
    with np.errstate(divide="ignore", invalid="ignore"):
        exact = lam.max(axis=-1) / lam.min(axis=-1)
    want = np.isfinite(exact) & (exact < 1e14)
    assert np.array_equal(np.isfinite(cond), want)
    assert (cond[want] >= exact[want] * (1 - 1e-6)).all() and (cond[want] < 1e14).all()   # a bound, or exact
    for k in np.flatnonzero(want):
        assert np.array_equal(inv[k], np.linalg.inv(Sn[k]))
    for k in np.flatnonzero(~want):
        assert np.array_equal(inv[k], np.eye(p))


def test_a_plan_is_the_same_bytes_run_to_run_and_at_any_blas_thread_count() -> None:
    cell_file = cell_from_dict({"candidates": {"rail": {**_RAIL, "step_mm": 1330.0 / 69}},
                                "intrinsics": "per_location"})
    first = json.dumps(plan_cell(cell_file, 4))
    assert json.dumps(plan_cell(cell_file, 4)) == first
    with threadpool_limits(limits=2, user_api="blas"):
        assert json.dumps(plan_cell(cell_file, 4)) == first


@pytest.mark.parametrize("overrides", [{}, {"path": {"max_obliquity_deg": 40}}, {"path": {"stops": 20,
                                                                                  "max_obliquity_deg": 45}}])
def test_the_cells_stops_are_the_simulators_to_the_bit(overrides: dict) -> None:
    """The cell's obliquity check of every location at once (`scenario_cell`) keeps the tilts the simulator keeps
    (its redraws included: these limits refuse some first draws), so the stops are the simulated session's."""
    from vantage.core.simulate import build_scene, scenario_from_dict

    scenario = scenario_from_dict(overrides)
    for seed in (4, 5, 6, 7):
        assert np.array_equal(scenario_cell(scenario, seed).world_from_board,
                              np.array(build_scene(scenario, seed).world_from_board))


def test_the_cells_look_at_is_the_simulators_to_the_bit() -> None:
    """`plan_cell.look_at` (the ΔY zero's and the cell's rail poses) equals `geometry.look_at` in every bit, raises
    where it raises, and the cell's rail poses equal `geometry.world_from_cam_at`'s."""
    from vantage.core import plan_cell
    from vantage.core.simulate import geometry
    from vantage.errors import DegenerateGeometryError

    rng = np.random.default_rng(11)
    for _ in range(3000):
        position = rng.normal(size=3) * rng.choice([1.0, 100.0, 3000.0])
        target = rng.normal(size=3) * rng.choice([0.0, 1.0, 500.0])
        got, want = plan_cell.look_at(position, target), geometry.look_at(position, target)
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64))
    for position, target in (([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]), ([0.0, 0.0, 5.0], [0.0, 0.0, -5.0])):
        with pytest.raises(DegenerateGeometryError) as want_error:
            geometry.look_at(np.array(position), target)
        with pytest.raises(DegenerateGeometryError) as got_error:
            plan_cell.look_at(np.array(position), target)
        assert str(got_error.value) == str(want_error.value)
    scenario = Scenario()
    for d in np.linspace(0.0, scenario.rail.length_mm, 41):
        assert np.array_equal(plan_cell._world_from_cam_at(scenario, float(d)),
                              geometry.world_from_cam_at(scenario.rail, float(d)))
