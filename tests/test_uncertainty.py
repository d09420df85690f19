"""Resampled uncertainty against the truth: jackknife σ against the spread over independent noise draws,
the shared intrinsics against per-location ones, the consistency check, and the σ-aware predictors."""

from __future__ import annotations

import copy
import dataclasses
import functools

import numpy as np
import pytest
from bench import corner_sim

from vantage.core import prediction_crossing as crossing
from vantage.core import resampling
from vantage.core.calibration import CalibrationOptions, calibrate
from vantage.core.calibration_replicates import ReplicateSolver
from vantage.core.quality import assess
from vantage.services import analysis
from vantage.services import intrinsics as intrinsics_svc

OPTIONS = CalibrationOptions()


def _outcomes(sc, noise_seed: int, resample: int = resampling.DEFAULT_GROUPS, fx_scale: dict | None = None):
    out = []
    for k, label in enumerate(sc.labels):
        views = corner_sim.draw_views(sc, k, noise_seed, fx_scale=(fx_scale or {}).get(label, 1.0))
        corners = {v.name: v.image_points_px for v in views}
        out.append(analysis.solve_location(label, sc.board, corners, sc.model.image_size, {}, OPTIONS,
                                           resample=resample))
    return out


@pytest.mark.slow
def test_resampled_sigma_of_fx_and_delta_y_within_a_factor_2_of_the_true_spread() -> None:
    """30 independent corner-noise draws of one location: the spread of fx (and of ΔY) over them is the true
    sampling σ; the jackknife σ of each draw must be within a factor 2 of it (median over the draws)."""
    sc = corner_sim.scene(4)
    k = 2
    fx, delta_y_means, sd_fx, sd_delta_y, sd_fx_analytic = [], [], [], [], []
    for draw in range(30):
        views = corner_sim.draw_views(sc, k, 1000 + draw)
        r = calibrate(views, sc.model.image_size, OPTIONS)
        reps = resampling.resample_calibration(r)
        u = resampling.delta_y_uncertainty(sc.board, views, np.array([v.rvec for v in r.views]),
                                      np.array([v.tvec_mm for v in r.views]), r.K, r.dist, reps)
        fx.append(r.fx)
        sd_fx.append(reps.std["fx"])
        sd_fx_analytic.append(r.std["fx"])
        from vantage.core.board import delta_y, labelled_corners_cam

        delta_y_means.append(float(np.mean(delta_y(labelled_corners_cam(sc.board, [v.rvec for v in r.views],
                                                             [v.tvec_mm for v in r.views])))))
        sd_delta_y.append(u.mean_mm)
    true_fx, true_delta_y = float(np.std(fx, ddof=1)), float(np.std(delta_y_means, ddof=1))
    ratio_fx = float(np.median(sd_fx)) / true_fx
    ratio_delta_y = float(np.median(sd_delta_y)) / true_delta_y
    assert 0.5 <= ratio_fx <= 2.0, (ratio_fx, true_fx, np.median(sd_fx), np.median(sd_fx_analytic))
    assert 0.5 <= ratio_delta_y <= 2.0, (ratio_delta_y, true_delta_y, np.median(sd_delta_y))
    # ΔY's error is the true ΔY's: no bias beyond the noise.
    assert abs(np.mean(delta_y_means) - corner_sim.true_delta_y_mean(sc, k)) < 3 * true_delta_y


def test_the_verdict_uses_the_larger_sigma_and_says_which() -> None:
    sc = corner_sim.scene(4)
    r = calibrate(corner_sim.draw_views(sc, 2, 7), sc.model.image_size, OPTIONS)
    big = {k: 10 * r.std[k] for k in ("fx", "fy", "cx", "cy")}
    v = assess(r, std_resampled=big)
    assert v.check("conf_fx").value == pytest.approx(3 * big["fx"] / r.fx)
    assert "resampled σ, larger than the analytic" in v.check("conf_fx").message
    small = {k: 0.1 * r.std[k] for k in ("fx", "fy", "cx", "cy")}
    v = assess(r, std_resampled=small)
    assert v.check("conf_fx").value == pytest.approx(3 * r.std["fx"] / r.fx)
    assert "analytic σ, larger than the resampled" in v.check("conf_fx").message


def test_shared_intrinsics_beat_per_location_ones_on_the_default_scene() -> None:
    """The joint solve over all locations' views recovers f better than each location's own (robot stops
    cover the image centre only); over 4 noise draws, mean |fx − truth| is smaller."""
    sc = corner_sim.scene(4)
    per, shared = [], []
    for draw in range(4):
        outcomes = _outcomes(sc, draw, resample=0)
        per += [abs(o.model.fx - sc.model.fx) for o in outcomes]
        outcomes = intrinsics_svc.apply_mode("shared", sc.board, outcomes, OPTIONS, 0)
        shared.append(abs(outcomes[0].model.fx - sc.model.fx))
        assert len({o.model.fx for o in outcomes}) == 1  # one camera model at every location
        assert all(o.uncertainty["intrinsics_mode"] == "shared" for o in outcomes)
    assert np.mean(shared) < np.mean(per) / 2, (np.mean(shared), np.mean(per))


def test_a_zoom_change_at_one_location_is_flagged() -> None:
    sc = corner_sim.scene(4)
    outcomes = _outcomes(sc, 3, fx_scale={"LOC4": 1.03})
    outcomes = intrinsics_svc.apply_mode("per_location", sc.board, outcomes, OPTIONS, resampling.DEFAULT_GROUPS)
    flagged = {o.label for o in outcomes if o.uncertainty["consistency"]["flagged"]}
    assert flagged == {"LOC4"}, [o.uncertainty["consistency"]["message"] for o in outcomes]
    msg = next(o for o in outcomes if o.label == "LOC4").uncertainty["consistency"]["message"]
    assert "focus or zoom changed here?" in msg


def test_weighted_line_recovers_an_exact_line_and_scales_for_misfit() -> None:
    d = np.array([0.0, 200.0, 400.0, 600.0])
    y = 30.0 - 0.05 * d
    w = crossing.fit_line_weighted(d, y, [0.1, 0.1, 0.2, 0.1])
    assert w.f_mm_per_mm == pytest.approx(-0.05) and w.d0_mm == pytest.approx(600.0)
    assert w.scale == 1.0  # no misfit: σ taken as known
    lo, hi = w.d0_interval_mm()
    assert lo < 600.0 < hi
    bent = y + np.array([0.0, 2.0, 2.0, 0.0])
    wb = crossing.fit_line_weighted(d, bent, [0.1, 0.1, 0.2, 0.1])
    assert wb.scale > 100  # the points scatter far more than their σ: the covariance grows


def test_crossing_interval_covers_the_truth_at_its_level() -> None:
    """A straight ΔY with Gaussian noise of known σ: the 95 % Fieller interval of the crossing between two
    locations covers the true zero in 93–97 % of 2000 draws."""
    rng = np.random.default_rng(1)
    d_a, d_b, f, d0 = 500.0, 800.0, -0.08, 690.0
    s_a, s_b = 0.6, 0.9
    hits = 0
    for _ in range(2000):
        ya = f * (d_a - d0) + rng.normal(0, s_a)
        yb = f * (d_b - d0) + rng.normal(0, s_b)
        _, iv = crossing.crossing((d_a, ya, s_a), (d_b, yb, s_b))
        hits += iv is not None and iv[0] <= d0 <= iv[1]
    assert 0.93 <= hits / 2000 <= 0.97, hits / 2000


def test_bracket_adds_a_curvature_term_from_both_sides() -> None:
    rows = [crossing.LocationSigma(f"L{i}", d, 50 * np.sin((700.0 - d) / 600.0), 0.01)
            for i, d in enumerate([0.0, 300.0, 600.0, 900.0, 1200.0])]
    c = crossing.bracket_crossing(rows)
    assert c is not None and c.labels == ("L2", "L3")
    assert c.model_mm > 0 and c.third in ("L1", "L4")
    lo, hi = c.interval_mm
    assert lo <= 700.0 <= hi  # the chord alone misses the sine's zero; the curvature term keeps it inside
    lo_n, hi_n = c.noise_interval_mm
    assert not (lo_n <= 700.0 <= hi_n)


@pytest.mark.slow
def test_d0_interval_contains_the_true_balanced_position_in_every_mode() -> None:
    """20 simulated sessions (scene and noise drawn per seed): for each intrinsics mode, the recommendation's
    95 % interval contains the true balanced position on at least 90 % of them, and the shared model's f
    is closer to the truth than the per-location ones on average."""
    from bench.intrinsics_modes import MODES, run_seed, summarise

    table = summarise([r for seed in range(20) for r in run_seed(seed)])
    for mode in MODES:
        assert table[mode]["seeds"] == 20
        assert table[mode]["coverage"] >= 0.9, (mode, table[mode])
    assert table["shared"]["fx_err_px"] < table["per_location"]["fx_err_px"], table


# --- the warm-started jackknife gives the σ of cold re-solves ---------------------------------------------------

def _real_views(folder: str, pattern: str, board):
    from tests.conftest import shared_path
    from vantage.core.calibration import correspondences_from_detections
    from vantage.core.detection import detect_file

    dets = [detect_file(p, board) for p in sorted(shared_path("datasets", folder).glob(pattern))]
    return correspondences_from_detections(dets, board), dets[0].image_size


def _cold_jackknife_std(views, size, options: CalibrationOptions) -> np.ndarray:
    """σ of fx, fy, cx, cy (px) from re-solves from scratch (OpenCV's own start, full criteria) per group."""
    values = []
    for group in resampling.jackknife_groups(len(views), resampling.DEFAULT_GROUPS):
        drop = set(group.tolist())
        r = calibrate([v for i, v in enumerate(views) if i not in drop], size, options)
        values.append([r.fx, r.fy, r.cx, r.cy])
    return resampling.jackknife_std(np.array(values))


@pytest.mark.parametrize("folder, pattern, board_spec, options", [
    ("opencv-left", "left*.jpg", (9, 6, 25.0), CalibrationOptions()),
    ("opencv-left", "right*.jpg", (9, 6, 25.0), CalibrationOptions(fix_aspect_ratio=True, dist_model="k1k2")),
    ("opencv-left", "left*.jpg", (9, 6, 25.0), CalibrationOptions(fix_principal_point=True, dist_model="rational")),
    pytest.param("rwhe-kuka-2", "im_*.png", (24, 17, 15.0), CalibrationOptions(), marks=pytest.mark.slow),
])
def test_warm_started_jackknife_equals_cold_re_solves_to_3_digits(folder, pattern, board_spec, options) -> None:
    from vantage.core.board import Board

    views, size = _real_views(folder, pattern, Board(*board_spec))
    full = calibrate(views, size, options)
    warm = resampling.resample_calibration(full)
    assert warm is not None
    solver = ReplicateSolver(views, options, full.K, full.dist, np.array([v.rvec for v in full.views]),
                             np.array([v.tvec_mm for v in full.views]))
    if options.dist_model != "rational":  # (the rational model goes to OpenCV's LM)
        assert solver.solve(list(range(1, len(views)))) is not None  # the warm start converges (no fallback)
    cold = _cold_jackknife_std(views, size, options)
    for i, key in enumerate(("fx", "fy", "cx", "cy")):
        if warm.std[key] is None:
            assert key in options.fixed()
            continue
        assert abs(warm.std[key] - cold[i]) <= 5e-4 * cold[i], (key, warm.std[key], cold[i])
    # without the poses (OpenCV's warm-started LM) the same σ too
    used = [c for c in full.correspondences if c.name in {v.name for v in full.views}]
    lm = resampling.resample_intrinsics(used, size, options, full.K, full.dist)
    assert lm is not None
    for i, key in enumerate(("fx", "fy", "cx", "cy")):
        if lm.std[key] is not None:
            assert abs(lm.std[key] - cold[i]) <= 5e-4 * cold[i], (key, lm.std[key], cold[i])


def test_refined_poses_of_a_replicate_equal_solve_pose() -> None:
    """σ(ΔY) with every view re-posed from its full-model pose (Gauss–Newton) equals the one with solvePnP +
    LM from scratch-ish (the pose given as a guess), to 3 significant digits, on real views."""
    from vantage.core.board import Board

    board = Board(9, 6, 25.0)
    views, size = _real_views("opencv-left", "left*.jpg", board)
    full = calibrate(views, size, OPTIONS)
    reps = resampling.resample_calibration(full)
    rv, tv = np.array([v.rvec for v in full.views]), np.array([v.tvec_mm for v in full.views])
    fast = resampling.delta_y_uncertainty(board, views, rv, tv, full.K, full.dist, reps)
    for v, r, t in zip(views, rv, tv, strict=True):
        a = resampling.refine_pose(v, reps.K[0], reps.dist[0], r, t)
        b = resampling.solve_pose(v, reps.K[0], reps.dist[0], r, t)
        assert np.abs(a[0] - b[0]).max() < 1e-7 and np.abs(a[1] - b[1]).max() < 1e-5  # rad, mm
    means = []
    for Kk, dk in zip(reps.K, reps.dist, strict=True):
        poses = [resampling.solve_pose(v, Kk, dk, r, t) for v, r, t in zip(views, rv, tv, strict=True)]
        from vantage.core.board import delta_y, labelled_corners_cam

        means.append(float(np.mean(delta_y(labelled_corners_cam(board, np.array([p[0] for p in poses]),
                                                                 np.array([p[1] for p in poses]))))))
    slow = float(resampling.jackknife_std(np.array(means)))
    assert abs(fast.intrinsics_mm - slow) <= 5e-4 * slow


def _delta_y_sigma_by_refine_pose(board, views, rv, tv, reps) -> float:
    """σ(ΔY) of the intrinsics as it was computed before the views were re-posed together: every view re-posed
    under every replicate by `refine_pose` on its own (mm)."""
    from vantage.core.board import delta_y, labelled_corners_cam

    means = []
    for Kk, dk in zip(reps.K, reps.dist, strict=True):
        poses = [resampling.refine_pose(v, Kk, dk, r, t) for v, r, t in zip(views, rv, tv, strict=True)]
        means.append(float(np.mean(delta_y(labelled_corners_cam(board, np.array([p[0] for p in poses]),
                                                                 np.array([p[1] for p in poses]))))))
    return float(resampling.jackknife_std(np.array(means)))


def _demo_joint(partial: bool):
    """The demo's scene (6 locations × 8 stops, corner noise) under its joint model: (board, the model's
    calibration, its replicates, LOC3's views under it); `partial`: every other view of LOC3 without its
    first 20 corners (views of unequal corner counts). Solved once per process for each `partial` (two tests
    use each); every caller gets its own copy."""
    return copy.deepcopy(_demo_joint_solved(partial))


@functools.cache
def _demo_joint_solved(partial: bool):
    sc = corner_sim.scene(4)
    views = corner_sim.joint_views(sc, 11, partial)
    full = calibrate(views, sc.model.image_size, OPTIONS)
    return sc.board, full, resampling.resample_calibration(full), [v for v in views if v.name.startswith("2/")]


@pytest.mark.parametrize("case", ["demo", "demo-partial", "opencv-left", "opencv-right-k1k2",
                                  pytest.param("rwhe-kuka-2", marks=pytest.mark.slow)])
def test_sigma_delta_y_with_the_views_reposed_together_equals_refine_pose_to_3_digits(case) -> None:
    """σ(ΔY) (its intrinsics part, and the total) from every view re-posed under all replicates at once equals
    the one from `refine_pose` per view and replicate to 3 significant digits (5e-4 relative), on the demo's
    scene under its joint model (full and partial views) and on the real sets."""
    from vantage.core.board import Board

    if case.startswith("demo"):
        board, full, reps, views = _demo_joint(case == "demo-partial")
    else:
        folder, pattern, spec, options = {
            "opencv-left": ("opencv-left", "left*.jpg", (9, 6, 25.0), OPTIONS),
            "opencv-right-k1k2": ("opencv-left", "right*.jpg", (9, 6, 25.0),
                                  CalibrationOptions(fix_aspect_ratio=True, dist_model="k1k2")),
            "rwhe-kuka-2": ("rwhe-kuka-2", "im_*.png", (24, 17, 15.0), OPTIONS)}[case]
        board = Board(*spec)
        views, size = _real_views(folder, pattern, board)
        full = calibrate(views, size, options)
        reps = resampling.resample_calibration(full)
    assert reps is not None
    by = {v.name: v for v in full.views}
    rv = np.array([by[v.name].rvec for v in views])
    tv = np.array([by[v.name].tvec_mm for v in views])
    fast = resampling.delta_y_uncertainty(board, views, rv, tv, full.K, full.dist, reps)
    slow = _delta_y_sigma_by_refine_pose(board, views, rv, tv, reps)
    assert slow > 0
    assert abs(fast.intrinsics_mm - slow) <= 5e-4 * slow, (fast.intrinsics_mm, slow)
    # the jackknife's poses taken as they are (no re-posing): the σ of re-posing from them, the method before
    assert reps.R is not None and reps.t is not None
    index = {name: i for i, name in enumerate(reps.view_names)}
    rows = [index[v.name] for v in views]
    from vantage.core.reposing import Reposer

    reposed = Reposer(views, rv, tv).repose(reps.K, reps.dist, full.K, full.dist,
                                            start=(reps.R[:, rows].copy(), reps.t[:, rows].copy()))
    lever = (lambda p: p[0] + p[1] - p[2] - p[3])(board.labelled_corners_board())
    before = float(resampling.jackknife_std(np.mean(reposed[:, :, 1, :] @ lever, axis=1)))
    assert abs(fast.intrinsics_mm - before) <= 1e-6 * before, (fast.intrinsics_mm, before)
    total = float(np.hypot(slow, fast.views_mm))
    assert abs(fast.mean_mm - total) <= 5e-4 * total


@pytest.mark.parametrize("m", [4, 5, 8])
def test_the_batched_projection_and_its_jacobian_equal_opencvs(m) -> None:
    """`project_with_jacobian` of 3 models × 60 camera-frame points (mm) equals `cv2.projectPoints` (px) and its
    ∂(u, v)/∂tvec (= ∂(u, v)/∂p at a zero pose) to rounding."""
    import cv2

    from vantage.core import reposing

    rng = np.random.default_rng(m)
    p = rng.normal(size=(3, 60, 3)) * [200.0, 150.0, 50.0] + [0.0, 0.0, 900.0]
    K = np.array([[[1000.0 + 3 * i, 0.0, 640.0 + i], [0.0, 1010.0 - i, 480.0 - i], [0.0, 0.0, 1.0]] for i in range(3)])
    dist = rng.normal(size=(3, m)) * 0.05
    uv, jac = reposing.project_with_jacobian(p, K, dist)
    for g in range(3):
        ref_uv, ref_jac = cv2.projectPoints(p[g].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K[g], dist[g])
        assert np.abs(uv[g] - ref_uv.reshape(-1, 2)).max() < 1e-9  # px
        ref = ref_jac[:, 3:6].reshape(-1, 2, 3)
        assert np.abs(jac[g] - ref).max() < 1e-12 * np.abs(ref).max()
    # ∂(u, v)/∂(fx, fy, cx, cy, dist…): OpenCV's columns after rvec and tvec
    jt = reposing.intrinsics_jacobian(p, K, dist)
    for g in range(3):
        _, ref_jac = cv2.projectPoints(p[g].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K[g], dist[g])
        ref = ref_jac[:, 6:10 + m].reshape(-1, 2, 4 + m)
        assert jt.shape == (3, 60, 2, 4 + m)
        assert np.abs(jt[g] - ref).max() < 1e-12 * np.abs(ref).max()


@pytest.mark.parametrize("partial", [False, True])
def test_the_jackknife_of_the_demos_joint_model_equals_cold_re_solves_to_3_digits(partial) -> None:
    """The jackknife σ of fx, fy, cx, cy of the demo's joint model (48 views; every other view of one location
    without 20 corners: views of unequal corner counts), all replicates solved together by Gauss–Newton from
    the full solution, equals the one from re-solves from scratch to 3 significant digits, with no replicate
    left to OpenCV's LM."""
    _board, full, reps, _views = _demo_joint(partial)
    assert reps is not None
    used = {v.name for v in full.views}
    views = [c for c in full.correspondences if c.name in used]
    solver = ReplicateSolver(views, full.options, full.K, full.dist, np.array([v.rvec for v in full.views]),
                             np.array([v.tvec_mm for v in full.views]))
    groups = resampling.jackknife_groups(len(views), resampling.DEFAULT_GROUPS)
    assert all(s is not None for s in solver.solve_all(groups))  # no fallback
    cold = _cold_jackknife_std(views, full.image_size, full.options)
    for i, key in enumerate(("fx", "fy", "cx", "cy")):
        assert abs(reps.std[key] - cold[i]) <= 5e-4 * cold[i], (key, reps.std[key], cold[i])


@pytest.mark.parametrize("partial", [False, True])
def test_the_jackknifes_poses_are_sigma_delta_ys_poses_with_no_projection(partial, monkeypatch) -> None:
    """The replicates of the demo's joint model carry every view's pose (a dropped view's moved too): σ(ΔY) of a
    location takes them as they are, with no projection of the corners, and equals both methods before it to
    1e-8 relative — re-posing from them (`Reposer` with `start`, one projection) and from the first-order start
    (the views' names not in the replicates' solve, three projections); each pose, kept or dropped, is within
    1e-7 rad of `refine_pose`'s under the replicate's model."""
    from vantage.core import reposing

    board, full, reps, views = _demo_joint(partial)
    assert reps is not None and reps.R is not None and reps.t is not None
    assert np.all(np.isfinite(reps.R)) and np.all(np.isfinite(reps.t))
    by = {v.name: v for v in full.views}
    rv = np.array([by[v.name].rvec for v in views])
    tv = np.array([by[v.name].tvec_mm for v in views])
    calls = []
    project = reposing.Reposer._project
    monkeypatch.setattr(reposing.Reposer, "_project", lambda self, *a: calls.append(1) or project(self, *a))
    posed = resampling.delta_y_uncertainty(board, views, rv, tv, full.K, full.dist, reps)
    assert calls == []
    renamed = [dataclasses.replace(v, name=f"other/{v.name}") for v in views]  # not in the replicates' solve
    first_order = resampling.delta_y_uncertainty(board, renamed, rv, tv, full.K, full.dist, reps)
    assert len(calls) == 3
    index = {name: i for i, name in enumerate(reps.view_names)}
    rows = [index[v.name] for v in views]
    lever = (lambda p: p[0] + p[1] - p[2] - p[3])(board.labelled_corners_board())
    reposed = reposing.Reposer(views, rv, tv).repose(reps.K, reps.dist, full.K, full.dist,
                                                     start=(reps.R[:, rows].copy(), reps.t[:, rows].copy()))
    assert len(calls) == 4
    sigma_reposed = float(resampling.jackknife_std(np.mean(reposed[:, :, 1, :] @ lever, axis=1)))
    for before in (first_order.intrinsics_mm, sigma_reposed):
        assert abs(posed.intrinsics_mm - before) <= 1e-8 * before, (posed.intrinsics_mm, before)
    groups = resampling.jackknife_groups(len(reps.view_names), resampling.DEFAULT_GROUPS)
    for k in (0, len(groups) - 1):
        for v, r, t in zip(views, rv, tv, strict=True):
            refined = resampling.refine_pose(v, reps.K[k], reps.dist[k], r, t)[0]
            R_ref = reposing.rotations(refined[None])[0]
            cos = (np.trace(reps.R[k, index[v.name]].T @ R_ref) - 1) / 2
            assert np.arccos(min(1.0, cos)) < 1e-7, (k, v.name, index[v.name] in groups[k])
    # the dropped views of every replicate are among those checked
    assert any(index[v.name] in groups[k] for v in views for k in (0, len(groups) - 1))
