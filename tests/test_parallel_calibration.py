"""The import's serial tail on several threads: the joint model's jackknife replicates split over threads and
the locations put under the shared model on threads give every figure equal to the bit to one thread's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from bench import corner_sim

from vantage.core import resampling
from vantage.core.calibration import CalibrationOptions, calibrate
from vantage.core.calibration_replicates import ReplicateSolver
from vantage.services import analysis
from vantage.services import intrinsics as intrinsics_svc

OPTIONS = CalibrationOptions()


def _joint_views(partial: bool) -> list:
    """The demo's 6 locations × 8 stops of corners (px, board mm), named "k/stop"; `partial`: every other view
    of the third location without its first 20 corners (views of unequal corner counts)."""
    return corner_sim.joint_views(corner_sim.scene(4), 11, partial)


def _joint_replicates(partial: bool) -> tuple:
    """The joint model of `_joint_views(partial)` (calibrated with OPTIONS), the replicate solver of its used views
    started at its solution, and its default jackknife groups."""
    full = calibrate(_joint_views(partial), corner_sim.scene(4).model.image_size, OPTIONS)
    used = {v.name for v in full.views}
    views = [c for c in full.correspondences if c.name in used]
    solver = ReplicateSolver(views, full.options, full.K, full.dist, np.array([v.rvec for v in full.views]),
                             np.array([v.tvec_mm for v in full.views]))
    return full, solver, resampling.jackknife_groups(len(views), resampling.DEFAULT_GROUPS)


@pytest.mark.parametrize("partial", [False, True])
@pytest.mark.parametrize("workers", [2, 3])
def test_replicates_split_over_threads_equal_one_batch_to_the_bit(partial, workers) -> None:
    """`solve_all` of the joint model's 20 jackknife replicates on 2 or 3 threads returns every K (px) and
    distortion exactly as all of them in one batch, in the same order."""
    full, solver, groups = _joint_replicates(partial)
    one = solver.solve_all(groups)
    split = solver.solve_all(groups, workers=workers)
    assert len(one) == len(split) == len(groups)
    assert all(r is not None for r in one)
    for a, b in zip(one, split, strict=True):
        assert a is not None and b is not None
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    # and the jackknife σ built from them
    seq = resampling.resample_calibration(full)
    par = resampling.resample_calibration(full, workers=workers)
    assert seq is not None and par is not None
    assert seq.std == par.std and np.array_equal(seq.K, par.K) and np.array_equal(seq.dist, par.dist)


def _outcomes(sc) -> list:
    out = []
    for k, label in enumerate(sc.labels):
        views = corner_sim.draw_views(sc, k, 5)
        out.append(analysis.solve_location(label, sc.board, {v.name: v.image_points_px for v in views},
                                           sc.model.image_size, {}, OPTIONS, resample=resampling.DEFAULT_GROUPS))
    return out


@pytest.mark.parametrize("mode", ["shared", "per_location"])
def test_apply_mode_on_two_threads_equals_one_thread_to_the_bit(mode) -> None:
    """The demo's 6 locations under `mode` with 2 threads: every location's camera model, view poses (rad, mm)
    and uncertainty (σ(ΔY) mm, the shared model's jackknife, the consistency check) equal one thread's."""
    sc = corner_sim.scene(4)
    outcomes = _outcomes(sc)
    one = intrinsics_svc.apply_mode(mode, sc.board, outcomes, OPTIONS, resampling.DEFAULT_GROUPS)
    two = intrinsics_svc.apply_mode(mode, sc.board, outcomes, OPTIONS, resampling.DEFAULT_GROUPS, workers=2)
    assert [o.label for o in two] == [o.label for o in one]
    for a, b in zip(one, two, strict=True):
        assert a.uncertainty == b.uncertainty
        assert (a.model.fx, a.model.fy, a.model.cx, a.model.cy, a.model.rms_px) == \
               (b.model.fx, b.model.fy, b.model.cx, b.model.cy, b.model.rms_px)
        assert np.array_equal(a.model.dist, b.model.dist)
        for va, vb in zip(a.views, b.views, strict=True):
            assert np.array_equal(va.rvec, vb.rvec) and np.array_equal(va.tvec_mm, vb.tvec_mm)
    assert all(o.uncertainty["intrinsics_mode"] == mode for o in two)


@pytest.mark.parametrize("sparse", [False, True], ids=["opencv", "sparse"])
@pytest.mark.parametrize("drop", [False, True])
@pytest.mark.parametrize("location", [None, 2])
def test_the_k1k2_solve_started_ahead_gives_the_same_calibration(location, drop, sparse, monkeypatch) -> None:
    """`calibrate` with 2 workers (the k1k2p1p2 solve started beside the k1k2p1p2k3 one) returns the same K (px),
    distortion, σ, view poses (rad, mm) and k3 decision as with one: the joint demo views and one location's 8
    views, k3 kept or dropped (the decision `k3_undetermined` makes fixed here, so both branches run), by OpenCV's
    solve and by the sparse one (the joint model's: both k1k2p1p2 solves from the one Zhang start)."""
    from vantage.core import calibration

    monkeypatch.setattr(calibration, "k3_undetermined", lambda result: drop)
    sc = corner_sim.scene(4)
    views = _joint_views(False) if location is None else corner_sim.draw_views(sc, location, 11)
    options = CalibrationOptions(drop_undetermined_k3=True)  # the import's default
    one = calibrate(views, sc.model.image_size, options, sparse=sparse)
    two = calibrate(views, sc.model.image_size, options, workers=2, sparse=sparse)
    assert (one.k3_dropped is not None) == (two.k3_dropped is not None) == drop
    if drop:
        assert one.k3_dropped == two.k3_dropped and one.dist_model == two.dist_model == "k1k2p1p2"
    assert np.array_equal(one.K, two.K) and np.array_equal(one.dist, two.dist) and one.std == two.std
    assert one.rms_px == two.rms_px
    for a, b in zip(one.views, two.views, strict=True):
        assert np.array_equal(a.rvec, b.rvec) and np.array_equal(a.tvec_mm, b.tvec_mm)


@pytest.mark.parametrize("partial", [False, True])
def test_replicates_on_the_detection_workers_equal_one_batch_to_the_bit(partial) -> None:
    """`solve_posed` of the joint model's 20 jackknife replicates in 2 batches on the detection pool's 2 spawned
    processes returns every K (px), distortion and view pose (R, t mm) exactly as all of them in one batch in
    this process, in the same order; and so does the jackknife (`resample_calibration`) built from them."""
    from vantage.services import detection_pool

    full, solver, groups = _joint_replicates(partial)
    executor = detection_pool.pool(2)
    one = solver.solve_posed(groups)
    split = solver.solve_posed(groups, workers=2, executor=executor)
    assert len(one) == len(split) == len(groups)
    for a, b in zip(one, split, strict=True):
        assert a is not None and b is not None
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=True))
    seq = resampling.resample_calibration(full)
    par = resampling.resample_calibration(full, workers=2, executor=executor)
    assert seq is not None and par is not None
    assert seq.std == par.std and np.array_equal(seq.K, par.K) and np.array_equal(seq.dist, par.dist)
    assert seq.R is not None and par.R is not None and seq.t is not None and par.t is not None
    assert np.array_equal(seq.R, par.R) and np.array_equal(seq.t, par.t)
    assert detection_pool.running(2) is executor and detection_pool.running(7) is None


class _Recording:
    """An executor that delegates to `inner` and records the function of every task submitted."""

    def __init__(self, inner) -> None:
        self.inner, self.submitted = inner, []

    def submit(self, fn, *args, **kwargs):
        self.submitted.append(fn)
        return self.inner.submit(fn, *args, **kwargs)


@pytest.mark.parametrize(("mode", "poses", "sent"),
                         [("shared", True, 0), ("shared", False, 6), ("per_location", True, None)])
def test_apply_mode_with_sigma_on_the_detection_workers_equals_one_thread_to_the_bit(mode, poses, sent) -> None:
    """The demo's 6 locations under `mode` with the joint model's `tail_pool` the detection pool's 2 processes (the
    import's, `import_run._JointAhead`) give every location's uncertainty (σ(ΔY) mm, in its key order), camera
    model and view poses (rad, mm) equal to one thread's without the pool: a σ(ΔY) that only reads its replicates'
    poses computed in this process (`sent`: how many go to the pool; in `shared` mode none, and all 6 when the
    joint replicates lack their poses, `poses` False, so that σ(ΔY) poses the views again), the others there."""
    from vantage.services import detection_pool

    sc = corner_sim.scene(4)
    outcomes = _outcomes(sc)
    resample = resampling.DEFAULT_GROUPS if mode == "shared" else 0
    ahead = intrinsics_svc.joint_model(sc.board, outcomes, OPTIONS, resample)
    assert ahead is not None
    if not poses:
        assert ahead.replicates is not None
        ahead = dataclasses.replace(ahead, replicates=dataclasses.replace(ahead.replicates, R=None, t=None))
    one = intrinsics_svc.apply_mode(mode, sc.board, outcomes, OPTIONS, resampling.DEFAULT_GROUPS, ahead)
    pool = _Recording(detection_pool.pool(2))
    ahead.tail_pool = pool  # type: ignore[assignment]
    two = intrinsics_svc.apply_mode(mode, sc.board, outcomes, OPTIONS, resampling.DEFAULT_GROUPS, ahead, workers=2)
    if sent is not None:
        assert pool.submitted.count(resampling.delta_y_uncertainty) == sent
    assert [o.label for o in two] == [o.label for o in one]
    for a, b in zip(one, two, strict=True):
        assert a.uncertainty == b.uncertainty and list(a.uncertainty) == list(b.uncertainty)
        assert (a.model.fx, a.model.fy, a.model.cx, a.model.cy, a.model.rms_px) == \
               (b.model.fx, b.model.fy, b.model.cx, b.model.cy, b.model.rms_px)
        assert np.array_equal(a.model.dist, b.model.dist)
        for va, vb in zip(a.views, b.views, strict=True):
            assert np.array_equal(va.rvec, vb.rvec) and np.array_equal(va.tvec_mm, vb.tvec_mm)
