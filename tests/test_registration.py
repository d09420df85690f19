"""Camera → tracker registration: ground truth recovery, residual statistics, simplex = SVD, degeneracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vantage.core.registration import (
    COLLINEAR_RATIO,
    centred_singular_values,
    centred_singular_values_stack,
    kabsch,
    kabsch_stack,
    line_fit,
    match_stops,
    register,
    rotation_error_deg,
)
from vantage.core.rotation import matrix_from_zyx
from vantage.errors import DegenerateGeometryError, InvalidInputError

TRUE_R = matrix_from_zyx(math.radians(120.0), math.radians(-35.0), math.radians(160.0))
TRUE_T = np.array([2500.0, -1200.0, 800.0])


def _stops(n: int, seed: int) -> np.ndarray:
    """(n, 3) board centres in the camera frame, mm: a 1 m × 0.6 m × 0.4 m work volume 1.5 m away."""
    rng = np.random.default_rng(seed)
    return rng.uniform([-500.0, -300.0, 1300.0], [500.0, 300.0, 1700.0], (n, 3))


def _tracker(c: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed + 1000)
    return c @ TRUE_R.T + TRUE_T + rng.normal(0.0, sigma, c.shape)


def test_recovers_a_known_transform_within_the_noise_bound() -> None:
    """Tolerances from first-order theory: rotation sd about principal axis j is σ/√(s_k² + s_l²);
    translation error = centroid error (σ/√n per axis) plus rotation error × |c̄|. 4 σ bounds."""
    sigma, n = 0.3, 12
    c = _stops(n, 1)
    reg = register(c, _tracker(c, sigma, 1))
    s = reg.singular_values_mm
    rot_sd = sigma / math.hypot(s[1], s[2])  # the weakest axis, rad
    assert rotation_error_deg(reg.R, TRUE_R) < math.degrees(4 * rot_sd * math.sqrt(3))
    t_bound = 4 * (sigma * math.sqrt(3 / n) + rot_sd * math.sqrt(3) * np.linalg.norm(c.mean(axis=0)))
    assert np.linalg.norm(reg.t_mm - TRUE_T) < t_bound
    alpha, beta, gamma = reg.angles_rad
    assert np.allclose(matrix_from_zyx(alpha, beta, gamma), reg.R, atol=1e-12)
    assert np.allclose(reg.tracker_from_cam[:3, :3] @ c[0] + reg.tracker_from_cam[:3, 3], reg.apply(c[:1])[0])


def test_noise_free_data_give_zero_error_and_the_exact_transform() -> None:
    c = _stops(5, 2)
    reg = register(c, _tracker(c, 0.0, 2))
    assert rotation_error_deg(reg.R, TRUE_R) < 1e-9
    assert np.allclose(reg.t_mm, TRUE_T, atol=1e-9)
    assert reg.max_mm < 1e-9 and reg.loo_overall_mm < 1e-9


def test_residual_sum_of_squares_has_3n_minus_6_degrees_of_freedom() -> None:
    """E[Σ‖e‖²] = σ²(3n − 6): 3n coordinates minus 6 fitted parameters, so RMS ≈ σ·√(3(n − 2)/n).

    Over M seeded trials the mean of Σ‖e‖²/σ² is χ²(3n − 6)/M: sd √(2(3n − 6)/M). A 4-sd window
    excludes the wrong counts 3n − 3 (translation only) and 3n (no fit)."""
    n, sigma, m = 8, 0.5, 400
    dof = 3 * n - 6
    ssr, rms = [], []
    for trial in range(m):
        c = _stops(n, 100 + trial)
        reg = register(c, _tracker(c, sigma, 100 + trial))
        ssr.append(np.sum(reg.errors_mm**2) / sigma**2)
        rms.append(reg.rms_mm)
    mean = float(np.mean(ssr))
    window = 4 * math.sqrt(2 * dof / m)
    assert abs(mean - dof) < window
    assert abs(mean - (3 * n - 3)) > window
    assert float(np.sqrt(np.mean(np.square(rms)))) == pytest.approx(sigma * math.sqrt(3 * (n - 2) / n), rel=0.05)


def test_error_statistics_follow_their_definitions() -> None:
    c = _stops(9, 3)
    p = _tracker(c, 1.0, 3)
    reg = register(c, p, [f"{i:02d}" for i in range(9)])
    e = c @ reg.R.T + reg.t_mm - p
    assert np.allclose(reg.errors_mm, e)
    assert reg.ex_mm == pytest.approx(np.mean(np.abs(e[:, 0])))
    assert reg.ez_mm == pytest.approx(np.mean(np.abs(e[:, 2])))
    assert reg.overall_mm == pytest.approx(np.mean(np.linalg.norm(e, axis=1)))
    assert reg.rms_mm == pytest.approx(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    assert reg.max_mm == pytest.approx(np.max(np.linalg.norm(e, axis=1)))
    # Leave-one-out, stop 4, by hand.
    keep = np.arange(9) != 4
    R4, t4 = kabsch(c[keep], p[keep])
    assert reg.loo_errors_mm[4] == pytest.approx(np.linalg.norm(R4 @ c[4] + t4 - p[4]))
    assert reg.loo_overall_mm > reg.overall_mm


def test_the_stacked_fits_are_each_pairs_own_fit() -> None:
    """`kabsch_stack` of the leave-one-out subsets gives, subset by subset, `kabsch`'s fit of that subset alone (to
    rounding), and the same bits for that subset in a stack of another length: a fit does not depend on its
    neighbours."""
    c = _stops(9, 7)
    p = _tracker(c, 0.5, 7)
    subsets = [np.arange(9) != i for i in range(9)]
    cs, ps = np.array([c[k] for k in subsets]), np.array([p[k] for k in subsets])
    R, t = kabsch_stack(cs, ps)
    R3, t3 = kabsch_stack(cs[2:5], ps[2:5])
    for i, keep in enumerate(subsets):
        Ri, ti = kabsch(c[keep], p[keep])
        assert np.allclose(R[i], Ri, rtol=0.0, atol=1e-13) and np.allclose(t[i], ti, rtol=1e-13, atol=1e-9)
        assert np.allclose(Ri.T @ Ri, np.eye(3), atol=1e-12) and np.linalg.det(Ri) == pytest.approx(1.0)
        assert np.allclose(centred_singular_values_stack(cs)[i], centred_singular_values(c[keep]), rtol=1e-12)
    assert np.array_equal(R3, R[2:5]) and np.array_equal(t3, t[2:5])


def test_leave_one_out_fits_a_line_where_only_the_subset_is_collinear() -> None:
    """Eight stops on a line and one off it: the full set is not collinear, the subset without the odd stop is, and
    its leave-one-out fit is the line fit (named among `loo_degenerate_stops`), the others Kabsch's."""
    rng = np.random.default_rng(3)
    c = np.column_stack([np.linspace(-400.0, 400.0, 9), np.zeros(9), np.full(9, 1500.0)])
    c[4] += [0.0, 80.0, 0.0]
    c[[0, 1, 2, 3, 5, 6, 7, 8], 1:] += rng.normal(0.0, 1e-4, (8, 2))
    p = _tracker(c, 0.05, 3)
    names = [f"{i:02d}" for i in range(9)]
    reg = register(c, p, names)
    assert not reg.degenerate and reg.loo_degenerate_stops == ("04",)
    keep = np.arange(9) != 4
    R4, t4 = line_fit(c[keep], p[keep])
    assert reg.loo_errors_mm[4] == pytest.approx(np.linalg.norm(R4 @ c[4] + t4 - p[4]), rel=1e-12)
    keep = np.arange(9) != 0
    R0, t0 = kabsch(c[keep], p[keep])
    assert reg.loo_errors_mm[0] == pytest.approx(np.linalg.norm(R0 @ c[0] + t0 - p[0]), rel=1e-12)


def test_simplex_reaches_the_svd_optimum() -> None:
    c = _stops(10, 4)
    p = _tracker(c, 0.8, 4)
    svd = register(c, p, method="svd")
    nm = register(c, p, method="simplex")
    assert np.max(np.abs(nm.errors_mm - svd.errors_mm)) < 1e-6
    assert rotation_error_deg(nm.R, svd.R) < 1e-5
    assert np.linalg.norm(nm.t_mm - svd.t_mm) < 1e-4
    assert np.allclose(np.degrees(nm.angles_rad), np.degrees(svd.angles_rad), atol=1e-5)


def test_simplex_near_gimbal_lock_and_with_three_stops() -> None:
    """β ≈ 90°, where α and γ trade off, and the minimum of 3 stops."""
    rng = np.random.default_rng(5)
    c = _stops(3, 5)
    R = matrix_from_zyx(0.4, math.radians(89.99), -0.3)
    p = c @ R.T + TRUE_T + rng.normal(0.0, 0.5, c.shape)
    svd = register(c, p)
    nm = register(c, p, method="simplex")
    assert np.max(np.abs(nm.errors_mm - svd.errors_mm)) < 1e-6
    assert svd.loo_errors_mm is None


def test_two_stops_raise() -> None:
    c = _stops(2, 6)
    with pytest.raises(InvalidInputError, match="at least 3 stops, got 2"):
        register(c, _tracker(c, 0.1, 6))


def test_collinear_stops_raise_with_the_singular_values() -> None:
    x = np.linspace(-500.0, 500.0, 8)
    c = np.column_stack([x, 0.2 * x, np.full_like(x, 1500.0)])
    with pytest.raises(DegenerateGeometryError, match="collinear") as info:
        register(c, _tracker(c, 0.1, 7))
    s = info.value.singular_values
    assert len(s) == 3 and s[0] > 500.0 and s[1] < 1e-9 * s[0]
    assert f"{s[0]:.4g}" in str(info.value)


def _near_line(ratio: float, n: int, seed: int) -> np.ndarray:
    """n stops over 1 m along x with an off-line spread making s2/s1 = ratio (s3 = 0)."""
    x = np.linspace(-500.0, 500.0, n)
    y = np.random.default_rng(seed).normal(0.0, 1.0, n)
    y -= y.mean()
    y -= (y @ x) / (x @ x) * x  # orthogonal to the line, so s1 = ‖x‖ and s2 = ‖y‖
    y *= ratio * np.linalg.norm(x) / np.linalg.norm(y)
    return np.column_stack([x, y, np.full(n, 1500.0)])


def test_threshold_separates_a_line_from_a_usable_spread() -> None:
    below = _near_line(0.5 * COLLINEAR_RATIO, 10, 8)
    above = _near_line(2.0 * COLLINEAR_RATIO, 10, 8)
    with pytest.raises(DegenerateGeometryError):
        register(below, _tracker(below, 0.0, 8))
    reg = register(above, _tracker(above, 0.0, 8))
    assert reg.singular_values_mm[1] / reg.singular_values_mm[0] == pytest.approx(2.0 * COLLINEAR_RATIO)


def test_why_the_threshold_is_0_01() -> None:
    """At the paper's error level (σ = 1 mm, 10 stops over 1 m) the rotation about the line scatters by
    ≈ 6° at s2/s1 = 0.01 and ≈ 0.6° at 0.1: below the threshold it is not a measurement. The
    first-order sd σ/√(s2² + s3²) (`weak_rotation_sd_deg`) predicts the Monte Carlo spread."""
    sigma, m = 1.0, 200
    spreads = {}
    for ratio in (COLLINEAR_RATIO, 10 * COLLINEAR_RATIO):
        c = _near_line(ratio, 10, 9)
        errs, predicted = [], []
        for trial in range(m):
            reg = register(c, _tracker(c, sigma, 200 + trial), collinear_ratio=0.5 * COLLINEAR_RATIO)
            errs.append(rotation_error_deg(reg.R, TRUE_R))
            predicted.append(reg.weak_rotation_sd_deg)
        spreads[ratio] = float(np.sqrt(np.mean(np.square(errs))))
        # The angle error is dominated by the weak axis; the other two add ≈ √2·σ/s1 rad.
        assert spreads[ratio] == pytest.approx(float(np.mean(predicted)), rel=0.25)
    assert spreads[COLLINEAR_RATIO] > 4.0
    assert spreads[10 * COLLINEAR_RATIO] < 1.0


def test_allow_degenerate_returns_a_flagged_line_fit() -> None:
    x = np.linspace(-500.0, 500.0, 7)
    c = np.column_stack([x, 0.3 * x, 1500.0 + 0.1 * x])
    p = _tracker(c, 0.2, 10)
    reg = register(c, p, allow_degenerate=True)
    assert reg.degenerate and "collinear" in reg.reason and "arbitrary" in reg.reason
    # Along the line the fit is as good as the noise; the line direction maps onto the tracker's.
    direction = (c[-1] - c[0]) / np.linalg.norm(c[-1] - c[0])
    assert np.degrees(np.arccos(abs(np.dot(reg.R @ direction, TRUE_R @ direction)))) < 0.1
    assert reg.max_mm < 5 * 0.2 * math.sqrt(3)
    assert reg.weak_rotation_sd_deg is None


def test_match_stops_pairs_by_id_and_reports_problems() -> None:
    c = _stops(4, 11)
    p = _tracker(c, 0.0, 11)
    ids, cc, pp = match_stops(["a", "b", "c", "d"], c, ["d", "c", "b", "a"], p[::-1])
    assert ids == ("a", "b", "c", "d") and np.allclose(pp, p) and np.allclose(cc, c)
    with pytest.raises(InvalidInputError, match="'b' appears twice"):
        match_stops(["a", "b", "b", "d"], c, ["a", "b", "c", "d"], p)
    with pytest.raises(InvalidInputError, match=r"camera only \['07'\], tracker only \['7'\].*'07' and '7'"):
        match_stops(["a", "b", "c", "07"], c, ["a", "b", "c", "7"], p)
    bad = c.copy()
    bad[2, 1] = np.nan
    with pytest.raises(InvalidInputError, match="stop 'c' has a non-finite"):
        match_stops(["a", "b", "c", "d"], bad, ["a", "b", "c", "d"], p)
    with pytest.raises(InvalidInputError, match="NaN"):
        register(bad, p)


@pytest.mark.parametrize("collinear", [False, True])
def test_the_error_jackknife_is_its_definition(collinear: bool) -> None:
    """`resampling.error_jackknife`: the jackknife σ of the mean ‖e‖ over the stops kept, each replicate refitted
    without one stop (Kabsch, or the line fit for collinear stops), against that definition written out."""
    from vantage.core.resampling import error_jackknife

    c = _stops(8, 11)
    if collinear:
        c = np.column_stack([np.linspace(-400.0, 400.0, 8), np.zeros(8), np.full(8, 1500.0)])
    p = _tracker(c, 0.4, 11)
    fit = line_fit if collinear else kabsch
    reps = []
    for i in range(8):
        keep = np.arange(8) != i
        R, t = fit(c[keep], p[keep])
        reps.append(np.mean(np.linalg.norm(c[keep] @ R.T + t - p[keep], axis=1)))
    reps = np.array(reps)
    expected = math.sqrt(7 / 8 * np.sum((reps - reps.mean()) ** 2))
    assert error_jackknife(c, p, collinear) == pytest.approx(expected, rel=1e-10)
    assert error_jackknife(c[:3], p[:3], collinear) is None
