"""The batched re-solves of the hand-eye refinement (`vantage.core.handeye_replicates`): its projection and
derivative against OpenCV's, its normal equations against the full Jacobian's, and its re-solves (exact
leave-one-out, split-half) against scipy's one subset at a time — partial views, small chunks and the
fallback included. The simulator's eye-to-hand pick-and-place robot, corners with 0.1 px noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vantage.core import handeye as he
from vantage.core import handeye_refine as hr
from vantage.core import handeye_replicates as rep
from vantage.core.simulate import build_scene, scenario_from_dict
from vantage.core.simulate.robot import robot_truth


def _problem(stops: int = 10, partial: bool = True) -> hr.RefinementProblem:
    scene = build_scene(scenario_from_dict({"path": {"kind": "pickplace", "stops": stops}, "rail": {"locations": 1},
                                            "robot": {"enabled": True}}), 4)
    truth = robot_truth(scene)
    K, dist, P = scene.model.K, scene.model.dist, scene.board.object_points()
    C = np.array([v.cam_from_board for v in scene.views[0]])
    corners = he.project_corners(C, P, K, dist) + 0.1 * np.random.default_rng(3).standard_normal((stops, len(P), 2))
    if partial:  # a view cut by the image border: half its corners unseen
        corners[1][corners[1][:, 0] > np.quantile(corners[1][:, 0], 0.5)] = np.nan
    F = truth.base_from_flange_reported
    start = he.closed_form(F, C, scene.board.centre_board(), ("tsai",))["tsai"]
    return hr.RefinementProblem(F, P, corners, K, dist, start.base_from_cam, start.flange_from_board)


@pytest.mark.parametrize("n_dist", [0, 4, 5, 8, 14])
def test_projection_and_its_derivative_are_opencvs(n_dist: int) -> None:
    rng = np.random.default_rng(n_dist)
    K = np.array([[1650.0, 0.0, 641.0], [0.0, 1648.0, 479.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.12, 0.09, 4e-4, -3e-4, 0.03, 0.01, -0.02, 0.005, 1e-3, -1e-3, 2e-3, -2e-3, 0.0, 0.0])[:n_dist]
    p = np.column_stack([rng.uniform(-300, 300, 200), rng.uniform(-200, 200, 200), rng.uniform(400, 1500, 200)])
    uv, duv = rep.project_with_jacobian(p, K, dist)
    uv_cv, jac = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist if n_dist else None)
    np.testing.assert_allclose(uv, uv_cv.reshape(-1, 2), rtol=0, atol=1e-9)
    np.testing.assert_allclose(duv, jac[:, 3:6].reshape(-1, 2, 3), rtol=1e-9, atol=1e-12)


def test_rotations_are_opencvs_rodrigues() -> None:
    w = np.vstack([np.random.default_rng(1).normal(size=(20, 3)), [[1e-9, -2e-9, 3e-9], [0.0, 0.0, 0.0],
                                                                  [np.pi - 1e-6, 0.0, 0.0], [5e-5, 0.0, -5e-5]]])
    for R, v in zip(rep.rotations(w), w, strict=True):
        np.testing.assert_allclose(R, cv2.Rodrigues(v)[0], atol=1e-14)


def test_normal_equations_are_the_full_jacobians() -> None:
    """H = Jᵀ·z^−³ᐟ²·J and g = Jᵀ·z^−½·r (z = 1 + (r/f)²) of each replicate, from its pose blocks, equal the same
    products of `RefinementProblem.jacobian` and `residuals` over the replicate's stops — a partial view too."""
    problem = _problem()
    rng = np.random.default_rng(5)
    xs = np.concatenate([rng.normal(scale=1e-3, size=(4, 3)), rng.normal(scale=0.5, size=(4, 3)),
                         rng.normal(scale=1e-3, size=(4, 3)), rng.normal(scale=0.5, size=(4, 3))], axis=1)
    keep = rng.random((4, 10)) > 0.3
    keep[:, 1] = True  # the partial view counts in every replicate
    H, g = rep.normal_equations(problem, xs, keep)
    for x, rows, H_i, g_i in zip(xs, keep, H, g, strict=True):
        r, J = problem.residuals(x, rows), problem.jacobian(x, rows)
        z = 1.0 + (r / hr.F_SCALE_PX) ** 2
        np.testing.assert_allclose(H_i, (J * z[:, None] ** -1.5).T @ J, rtol=1e-10, atol=1e-6)
        np.testing.assert_allclose(g_i, (J * z[:, None] ** -0.5).T @ r, rtol=1e-9, atol=1e-7)


def test_batched_re_solves_land_where_scipy_does_one_by_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """Exact leave-one-out and the split halves, all at once, against scipy's full re-solve of each subset; and the
    same with one replicate per chunk, and with the Gauss–Newton cut short (the `refine` fallback finishes)."""
    problem = _problem()
    res = hr.refine(problem)
    r = problem.residuals(res.x)
    loo = np.array(hr.loo_exact(problem, res.x, res.jac, r * hr.robust_weights(r), 10, 2 * len(problem.P)))
    for i, x_i in enumerate(loo):
        np.testing.assert_allclose(x_i, hr.refine(problem, res.x, np.arange(10) != i).x, atol=2e-7)
    halves = np.array([np.arange(10) % 2 == 0, np.arange(10) % 2 == 1])
    split = hr.resolve_subsets(problem, np.array([res.x, res.x]), halves, res.x)
    for x_h, rows in zip(split, halves, strict=True):
        # five stops move the solution further: scipy stops on its cost's change (`ftol`) up to 3e-7 short of the
        # stationary point, which the Gauss–Newton steps reach (a gradient 100 × smaller than scipy's)
        full = hr.refine(problem, res.x, rows).x
        np.testing.assert_allclose(x_h, full, atol=1e-6)
        _, g = rep.normal_equations(problem, np.array([x_h, full]), np.array([rows, rows]))
        assert np.abs(g[0]).max() <= np.abs(g[1]).max()
    monkeypatch.setattr(rep, "CHUNK_POINTS", 1)
    one_by_one = hr.resolve_subsets(problem, np.array([res.x, res.x]), halves, res.x)
    np.testing.assert_allclose(np.array(one_by_one), np.array(split), rtol=0, atol=1e-12)
    starts = np.array([res.x, res.x])
    xs, converged = rep.gauss_newton(problem, starts, halves, 1, hr.LOO_STEP_TOL)
    assert not converged.any()  # one step from the full solution does not reach a half's solution
    monkeypatch.setattr(hr, "LOO_MAX_STEPS", 1)
    finished = hr.resolve_subsets(problem, starts, halves, res.x)
    np.testing.assert_allclose(np.array(finished), np.array(split), atol=1e-6)


def test_two_steps_reach_the_leave_one_out_solutions() -> None:
    """From the downdated start (one Newton step from the full solution on the other stops' blocks), the
    Gauss–Newton Hessian with the loss's curvature term converges (step below `LOO_STEP_TOL`) in two steps for
    every stop of a 30-stop set; and the start is the first-order estimate scipy's one-step one is, only closer."""
    problem = _problem(30, partial=False)
    res = hr.refine(problem)
    starts = rep.downdated_starts(problem, res.x)
    xs, converged = rep.gauss_newton(problem, starts, ~np.eye(30, dtype=bool), 2, hr.LOO_STEP_TOL)
    assert converged.all()
    r = problem.residuals(res.x)
    one_step = np.array(hr.loo_one_step(problem, res.x, res.jac, r * hr.robust_weights(r), 30, 2 * len(problem.P)))
    assert np.abs(starts - xs).max() < np.abs(one_step - xs).max()


def test_a_singular_replicate_is_not_converged_and_spares_the_others() -> None:
    """A subset whose normal equations are singular (here: no stop at all, H = 0) stops where it started and is
    flagged not converged (for `refine` to finish, as scipy did for each subset); the batch's other replicates
    still reach their solutions."""
    problem = _problem()
    res = hr.refine(problem)
    keep = np.array([np.arange(10) != 3, np.zeros(10, dtype=bool)])
    xs, converged = rep.gauss_newton(problem, np.array([res.x, res.x]), keep, hr.LOO_MAX_STEPS, hr.LOO_STEP_TOL)
    assert converged.tolist() == [True, False]
    np.testing.assert_array_equal(xs[1], res.x)
    np.testing.assert_allclose(xs[0], hr.refine(problem, res.x, keep[0]).x, atol=2e-7)


def _robust_cost(problem: hr.RefinementProblem, x: np.ndarray, rows: np.ndarray) -> float:
    r = problem.residuals(x, rows)
    return float((2.0 * (np.sqrt(1.0 + (r / hr.F_SCALE_PX) ** 2) - 1.0)).sum())


def test_a_degenerate_half_is_finished_by_refine_and_its_steps_never_raise_the_cost() -> None:
    """Four stops whose flange rotations share one axis leave the hand-eye undetermined about it (H nearly
    singular, condition > 1e15): its Gauss–Newton from the full solution is flagged not converged — its steps
    are kept only while the robust cost does not rise — and `resolve_subsets` hands it to `refine`; the
    well-posed other half converges as before."""
    base = _problem(10, partial=False)
    F = base.F.copy()
    for j in range(4):
        F[j, :3, :3] = F[0, :3, :3] @ cv2.Rodrigues(np.array([0.0, 0.0, 0.08 * (j - 1.5)]))[0]
    C = np.linalg.inv(base.B0)[None] @ F @ base.X0[None]
    noise = 0.1 * np.random.default_rng(3).standard_normal((10, len(base.P), 2))
    problem = hr.RefinementProblem(F, base.P, he.project_corners(C, base.P, base.K, base.dist) + noise, base.K,
                                   base.dist, base.B0, base.X0)
    res = hr.refine(problem)
    halves = np.array([np.arange(10) < 4, np.arange(10) >= 4])
    H, _ = rep.normal_equations(problem, res.x[None], halves[:1])
    assert np.linalg.cond(H[0]) > 1e15
    xs, converged = rep.gauss_newton(problem, np.array([res.x, res.x]), halves, hr.LOO_MAX_STEPS, hr.LOO_STEP_TOL)
    assert converged.tolist() == [False, True]
    assert _robust_cost(problem, xs[0], halves[0]) <= _robust_cost(problem, res.x, halves[0])
    out = hr.resolve_subsets(problem, np.array([res.x, res.x]), halves, res.x)
    np.testing.assert_array_equal(out[0], hr.refine(problem, xs[0], halves[0]).x)
    np.testing.assert_array_equal(out[1], xs[1])


@pytest.mark.parametrize("partial", [False, True])
def test_the_full_refinement_lands_where_scipy_stops_and_closer_to_the_stationary_point(
        partial: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """`refine_all` (robust Gauss–Newton over every stop from the closed-form start) against scipy's `refine`:
    the same parameters to 1e-7 rad or mm (scipy stops once its trust region has shrunk below xtol), a robust
    gradient Jᵀ·ρ′·r no larger than at scipy's answer (or at the rounding floor: 1e-9 of the start's), and scipy's
    scaled Jacobian to 1e-6; one that does not converge is scipy's answer itself."""
    problem = _problem(16, partial)
    scipy_res, gn = hr.refine(problem), hr.refine_all(problem)
    assert isinstance(gn, hr.Refined) and gn.success
    np.testing.assert_allclose(gn.x, scipy_res.x, rtol=0, atol=1e-7)
    every = np.ones((1, 16), dtype=bool)
    g_gn = rep.normal_equations(problem, gn.x[None], every)[1]
    g_scipy = rep.normal_equations(problem, scipy_res.x[None], every)[1]
    g_start = rep.normal_equations(problem, np.zeros((1, 12)), every)[1]
    print(np.abs(gn.x - scipy_res.x).max(), np.abs(g_gn).max(), np.abs(g_scipy).max(), np.abs(g_start).max())
    assert np.abs(g_gn).max() <= max(np.abs(g_scipy).max(), 1e-9 * np.abs(g_start).max())
    np.testing.assert_allclose(gn.jac, scipy_res.jac, rtol=0, atol=1e-6 * np.abs(scipy_res.jac).max())
    monkeypatch.setattr(hr, "REFINE_MAX_STEPS", 1)
    fallback = hr.refine_all(problem)
    assert not isinstance(fallback, hr.Refined) and np.array_equal(fallback.x, scipy_res.x)


def test_skew_matrices_are_the_cross_product_entry_by_entry() -> None:
    v = np.random.default_rng(4).normal(size=(2, 5, 3))
    S = rep.skew(v)
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    expected = np.stack([np.stack([zero, -w, y], -1), np.stack([w, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    assert S.shape == (2, 5, 3, 3) and S.tobytes() == expected.tobytes()
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", S, v[::-1]), np.cross(v, v[::-1]), atol=1e-15)


def _general_project(X, Y, Z, K, dist):  # the projection as written before its fast path: the rational terms always
    k = np.zeros(8)
    k[:len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    iz = 1.0 / Z
    x, y = X * iz, Y * iz
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    radial = num / den
    d_radial = ((k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)) * den - num * (k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2))) / den**2
    xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
    yd = y * radial + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
    cross = 2.0 * xy * d_radial + 2.0 * p1 * x + 2.0 * p2 * y
    dxx = radial + 2.0 * x2 * d_radial + 2.0 * p1 * y + 6.0 * p2 * x
    dyy = radial + 2.0 * y2 * d_radial + 6.0 * p1 * y + 2.0 * p2 * x
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    du_dx, du_dy = (fx * dxx + s * cross) * iz, (fx * cross + s * dyy) * iz
    dv_dx, dv_dy = fy * cross * iz, fy * dyy * iz
    return (fx * xd + s * yd + cx, fy * yd + cy, (du_dx, du_dy, -(du_dx * x + du_dy * y)),
            (dv_dx, dv_dy, -(dv_dx * x + dv_dy * y)))


@pytest.mark.parametrize("n_dist", [0, 4, 5, 8])
def test_projection_fast_path_is_the_general_formula_to_the_bit(n_dist: int) -> None:
    """Without rational terms the projection skips its denominator (exactly 1): the same bits as the general
    formula, value and derivative, behind the camera and on the optical axis too."""
    rng = np.random.default_rng(11)
    K = np.array([[1650.0, 0.7, 641.0], [0.0, 1648.0, 479.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.12, 0.09, 4e-4, -3e-4, 0.03, 0.01, -0.02, 0.005])[:n_dist]
    X, Y = rng.uniform(-600, 600, (2, 7, 300))
    Z = rng.uniform(-200, 1500, (7, 300))
    X[0, :3], Y[0, :3] = 0.0, 0.0
    got, ref = rep._project(X, Y, Z, K, dist), _general_project(X, Y, Z, K, dist)
    flat = lambda t: np.stack([t[0], t[1], *t[2], *t[3]])  # noqa: E731
    assert np.array_equal(flat(got), flat(ref))


def test_camera_coordinates_of_a_planar_board_are_the_full_sum_to_the_bit() -> None:
    rng = np.random.default_rng(12)
    Rc, tc = rep.rotations(rng.normal(size=(12, 3))).reshape(3, 4, 3, 3), rng.normal(scale=500, size=(3, 4, 3))
    for P in (np.column_stack([rng.uniform(0, 300, (88, 2)), np.zeros(88)]), rng.uniform(0, 300, (88, 3))):
        ref = [Rc[:, :, i, 0, None] * P[:, 0] + Rc[:, :, i, 1, None] * P[:, 1] + Rc[:, :, i, 2, None] * P[:, 2]
               + tc[:, :, i, None] for i in range(3)]
        assert all(np.array_equal(a, b) for a, b in zip(rep.camera_coordinates(Rc, tc, P), ref, strict=True))


def test_stops_left_out_are_not_evaluated_and_change_no_bit() -> None:
    """Replicates that each keep the same number of stops (leave-one-out, even halves) evaluate only their kept
    stops: H and g are the full evaluation's to the bit (a replicate keeping another number of stops in the same
    batch makes the batch evaluate every stop)."""
    problem = _problem()
    rng = np.random.default_rng(13)
    xs = rng.normal(scale=1e-3, size=(4, 12))
    keep = ~np.eye(10, dtype=bool)[[0, 3, 6, 9]]
    halves = np.array([np.arange(10) % 2 == 0, np.arange(10) % 2 == 1])
    for rows, x in ((keep, xs), (halves, xs[:2])):
        H, g, _ = rep._normal_equations(problem, x, rows)  # the kept stops only
        mixed = np.vstack([rows, np.ones((1, 10), dtype=bool)])  # kept counts differ: every stop evaluated
        H_full, g_full, _ = rep._normal_equations(problem, np.vstack([x, x[:1]]), mixed)
        assert np.array_equal(H, H_full[:-1]) and np.array_equal(g, g_full[:-1])
