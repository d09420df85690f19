"""A session's own locations are predicted over the stops their import posed (`planner.posed_visibility`): a
posed stop the visibility limits refuse counts (the detector found squares the limit calls too small), a stop
not posed does not, with its reason. Lengths mm, the default scenario's cell, seed 4."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vantage.core import planner
from vantage.core.plan_session import MeasuredLocation, plan_measured
from vantage.core.simulate import Scenario, build_scene
from vantage.errors import InvalidInputError


@pytest.fixture(scope="module")
def cell_and_pool():
    scene = build_scene(Scenario(), 4)
    cell = planner.Cell(scene.model, scene.board, np.array(scene.world_from_board), tuple(scene.stop_ids))
    pool = [planner.Candidate(np.asarray(T), float(d), label)
            for T, d, label in zip(scene.world_from_cam, scene.d_mm, scene.labels, strict=True)]
    return cell, pool


def _posed(pool, stops):
    return [replace(c, posed_stops=tuple(stops)) for c in pool]


def _strict_limit(cell, pool, noise) -> float:
    """A `min_square_px` that refuses at least one stop of some location but leaves every location usable."""
    for limit in np.linspace(8.0, 40.0, 65):
        got = planner.predict_candidates(cell, pool, noise, planner.VisibilityLimits(min_square_px=float(limit)),
                                         pool=pool)
        if all(p.usable for p in got) and any(p.visible_stops < len(cell.stop_ids) for p in got):
            return float(limit)
    raise AssertionError("no square limit refuses a stop and keeps every location usable")


@pytest.mark.parametrize("mode", ["shared", "known"])
def test_a_posed_stop_the_limits_refuse_is_predicted_as_posed(cell_and_pool, mode) -> None:
    cell, pool = cell_and_pool
    noise = planner.NoiseModel(corner_noise_px=0.03, tracker_noise_mm=0.02, intrinsics=mode)
    strict = planner.VisibilityLimits(min_square_px=_strict_limit(cell, pool, noise))
    refused = planner.predict_candidates(cell, pool, noise, strict, pool=pool)
    posed_pool = _posed(pool, cell.stop_ids)
    posed = planner.predict_candidates(cell, posed_pool, noise, strict, pool=posed_pool)
    every = planner.predict_candidates(cell, pool, noise, replace(strict, min_square_px=0.0), pool=pool)
    for p, e in zip(posed, every, strict=True):
        assert p.visible_stops == e.visible_stops == len(cell.stop_ids)
        assert p.overall_mm == pytest.approx(e.overall_mm, rel=1e-12)
        assert p.overall_p90_mm == pytest.approx(e.overall_p90_mm, rel=1e-12)
    # the limit alone predicts fewer stops and other figures where it refuses one
    short = [k for k, r in enumerate(refused) if r.visible_stops < len(cell.stop_ids)]
    assert short and all(refused[k].overall_mm != pytest.approx(posed[k].overall_mm, rel=1e-6) for k in short)


def test_a_stop_not_posed_is_left_out_with_its_reason(cell_and_pool) -> None:
    cell, pool = cell_and_pool
    noise = planner.NoiseModel(corner_noise_px=0.03, tracker_noise_mm=0.02, intrinsics="known")
    dropped = cell.stop_ids[2]
    kept = tuple(s for s in cell.stop_ids if s != dropped)
    got = planner.predict_candidate(cell, replace(pool[1], posed_stops=kept), noise)
    assert got.visible_stops == len(kept) and got.visible_stop_ids == list(kept)
    assert any(r == f"stop {dropped}: the import did not pose the board here (not detected, or excluded)"
               for r in got.reasons)
    # the same as a cell without that stop
    index = [cell.stop_ids.index(s) for s in kept]
    fewer = planner.Cell(cell.model, cell.board, cell.world_from_board[index], kept)
    alone = planner.predict_candidate(fewer, pool[1], noise)
    assert got.overall_mm == pytest.approx(alone.overall_mm, rel=1e-12)
    assert got.ex_mm == pytest.approx(alone.ex_mm, rel=1e-12)


def test_a_session_plans_its_own_locations_over_their_posed_stops() -> None:
    """From measured locations (exact poses, default scene): a stop one location did not pose leaves its row
    and the shared pool; the strict square limit, which refuses stops the others posed, changes no own row."""
    scene = build_scene(Scenario(), 4)
    dropped = scene.stop_ids[3]

    def measured(k: int, label: str) -> MeasuredLocation:
        cam_from_world = planner.invert(scene.world_from_cam[k])
        return MeasuredLocation(
            label=label, d_mm=float(scene.d_mm[k]), is_reference=k == 0,
            cam_from_board={s: cam_from_world @ T for s, T in zip(scene.stop_ids, scene.world_from_board, strict=True)
                            if not (k == 2 and s == dropped)},
            tracker_from_cam=scene.tracker_from_world @ scene.world_from_cam[k], overall_error_mm=None,
            delta_y_mean_mm=None, residual_sq_px2=1.0, n_corners=88 * 8)

    locations = [measured(k, label) for k, label in enumerate(scene.labels)]
    kwargs = dict(dist_model="k1k2p1p2k3", tracker_noise_mm=0.02, corner_noise_px=0.021, samples=3)
    loose = plan_measured(scene.model, scene.board, locations, **kwargs,
                          limits=planner.VisibilityLimits(min_square_px=0.0))
    strict = plan_measured(scene.model, scene.board, locations, **kwargs,
                           limits=planner.VisibilityLimits(min_square_px=30.0))
    rows = {r["label"]: r for r in strict["own_locations"]["rows"]}
    assert all(r["usable"] for r in rows.values())
    for a in loose["own_locations"]["rows"]:
        assert rows[a["label"]]["predicted_overall_mm"] == pytest.approx(a["predicted_overall_mm"], rel=1e-12)
    # the limit refuses own stops here: a location predicted with it alone differs
    pool = [planner.Candidate(np.asarray(T), float(d), label)
            for T, d, label in zip(scene.world_from_cam, scene.d_mm, scene.labels, strict=True)]
    cell = planner.Cell(scene.model, scene.board, np.array(scene.world_from_board), tuple(scene.stop_ids))
    by_limit = planner.predict_candidates(cell, pool, planner.NoiseModel(corner_noise_px=0.021),
                                          planner.VisibilityLimits(min_square_px=30.0), pool=pool)
    assert any(p.visible_stops < len(scene.stop_ids) for p in by_limit)


@pytest.mark.parametrize("mode", ["shared", "known"])
@pytest.mark.parametrize("limits", [planner.VisibilityLimits(max_obliquity_deg=20.0),
                                    planner.VisibilityLimits(margin_px=400.0),
                                    planner.VisibilityLimits(min_square_px=1e9)],
                         ids=["oblique", "frame", "small"])
def test_every_posed_stop_counts_whatever_limit_refuses_it(cell_and_pool, mode, limits) -> None:
    """Every location posed every stop: a frame or obliquity limit that refuses all but 0–2 of them (before, the
    survey formed no normal equations for fewer than `min_stops` stops passing those limits, and the location
    was unusable, "seen too obliquely") predicts the same figures as limits that refuse none."""
    cell, pool = cell_and_pool
    noise = planner.NoiseModel(corner_noise_px=0.03, tracker_noise_mm=0.02, intrinsics=mode)
    posed_pool = _posed(pool, cell.stop_ids)
    got = planner.predict_candidates(cell, posed_pool, noise, limits, pool=posed_pool)
    loose = planner.VisibilityLimits(margin_px=0.0, max_obliquity_deg=85.0, min_square_px=0.0)
    every = planner.predict_candidates(cell, pool, noise, loose, pool=pool)
    assert all(e.usable and e.visible_stops == len(cell.stop_ids) for e in every)
    by_limit = planner.predict_candidates(cell, pool, noise, limits, pool=pool)
    assert limits.min_square_px > 1e6 or not any(p.usable for p in by_limit)  # the limit alone refuses them
    for p, e in zip(got, every, strict=True):
        assert p.usable and p.visible_stops == len(cell.stop_ids), p.reasons
        assert p.reasons == []
        assert p.overall_mm == pytest.approx(e.overall_mm, rel=1e-12)
        assert p.overall_p90_mm == pytest.approx(e.overall_p90_mm, rel=1e-12)


def test_a_posed_stop_the_cell_does_not_have_is_refused_by_name(cell_and_pool) -> None:
    cell, pool = cell_and_pool
    noise = planner.NoiseModel(corner_noise_px=0.03, intrinsics="known")
    stray = replace(pool[2], posed_stops=(*cell.stop_ids[:5], "99", "zz"))
    with pytest.raises(InvalidInputError, match=r"candidate '?.*'?: posed_stops names 2 stops the cell does not "
                                                 r"have: '99', 'zz'"):
        planner.predict_candidates(cell, [pool[0], stray], noise)
    with pytest.raises(InvalidInputError, match="'99', 'zz'"):  # in the shared solve's pool too
        planner.predict_candidates(cell, pool[:2], replace(noise, intrinsics="shared"), pool=[pool[0], stray])
