"""Predicted ΔY and detection error of candidate camera poses, before any image is taken.

Frames and units (README "Conventions"): lengths mm; camera frame OpenCV's; board frame OpenCV object
points; a cell's `world` frame is any right-handed frame the stops and candidates are given in (the
simulator's world, or a session's tracker frame); `ref` is the frame the detection error is reported
in (the tracker's). Transforms are 4×4, target first: `cam_from_board = cam_from_world @ world_from_board`.

Per candidate (`predict_candidates`, batched over candidates in `plan_propagation`):

* **Visibility** of each stop (`VisibilityLimits`): the board in front of the camera, its printed side
  towards it, its whole outline (squares plus margin) at least `margin_px` inside the image, its normal
  at most `max_obliquity_deg` from the line of sight, and its smallest projected square side at least
  `min_square_px`. A candidate that sees fewer than `min_stops` stops is unusable, with the reasons. A
  session's own location (`Candidate.posed_stops`) sees the stops its import posed instead, whatever
  limit they fail (`plan_pool.posed_visibility`): the limits forecast detection, there it was measured.
* **ΔY** in closed form for any pose: Δy_i = (y_p1 + y_p2) − (y_p3 + y_p4) is linear in the corners, and
  the camera translation cancels (two corners minus two), so Δy_i = r_y · (R_wb,i · D) with r_y the
  camera's y axis in the world (row 1 of cam_from_world), R_wb,i the stop's world_from_board rotation
  and D = p1 + p2 − p3 − p4 in the board frame (D = (−2W, 0, 0) for `x_edges`, so Δy = −2W·R[1,0]).
  ΔY is taken over every stop (visible or not), as the simulator's ground truth does.
* **Detection error** by first-order propagation: corners with independent Gaussian noise σ px per
  image axis (σ = corner_noise_px / √averaging_n; times g of each view with `noise.shape`, `core.corner_noise`:
  each stop's JᵀJ divided by g², the intrinsics' covariance then the unweighted solve's,
  `corner_noise.sandwich_covariance`) → the Gauss–Newton covariance σ²(JᵀJ)⁻¹ of every
  visible stop's pose, jointly with the intrinsics as the import solves them: `intrinsics="shared"`
  (the import's default: one model estimated from every location's views, each location's poses its
  own, so the intrinsics' information is the candidate's own plus that of the session's other
  locations, and their σ shrinks about as 1/√L with L locations), `"per_location"` (each location
  calibrated from its own views) or `"known"` (exact intrinsics) → the joint
  covariance of the board centres in the camera frame → rotated into `ref`, plus the tracker noise
  → projected onto the residual space of the best-fit rigid transform (the registration fits 6
  parameters to the centres, which absorbs part of the error; collinear stops leave one fewer) →
  per stop a 3×3 covariance Σ_i of the residual e_i. Then Ex = mean_i √(2/π)·√Σ_i[x,x] (E|N(0, s²)| =
  s√(2/π)), likewise Ey, Ez, and overall = mean_i E‖e_i‖ (a quadrature on the sphere), with the
  standard deviation and 10th–90th percentiles a measured overall over these stops would show: the
  uncertainty of any comparison with a measurement. They come from a fixed 256-point sample of the
  residuals' joint Gaussian (the stops' errors are correlated through the intrinsics), r = P·L·z with L
  the Cholesky factor of the centres' covariance Σ (unique, so the band follows the inputs continuously),
  P the registration's projection and z a seeded unit-Gaussian sample (`plan_propagation.joint_sample`);
  against a brute Monte Carlo of the same model its percentiles sit within a 256-point sample's error
  (`tests/test_plan_band.py`). Deterministic: the same plan gives the same numbers.

Not modelled: the detector's bias (cornerSubPix on rendered or real images has a systematic floor of
≈ 0.02 px that does not average away), lens-model mismatch, tracker-to-board offsets.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core import plan_propagation as prop
from vantage.core.board import Board
from vantage.core.plan_pool import PoolInformation as PoolInformation
from vantage.core.plan_pool import Posed as Posed
from vantage.core.plan_pool import board_outline_board as board_outline_board
from vantage.core.plan_pool import invert as invert
from vantage.core.plan_pool import invert_many as invert_many
from vantage.core.plan_pool import limits_tuple as limits_tuple
from vantage.core.plan_pool import pool_information as pool_information
from vantage.core.plan_pool import pooled_information as pooled_information
from vantage.core.plan_pool import pooled_spread as pooled_spread
from vantage.core.plan_pool import posed_stops as posed_stops
from vantage.core.plan_pool import posed_visibility as posed_visibility
from vantage.core.plan_pool import survey_poses, unweighted_covariance, weighed
from vantage.core.planner_budget import PlanBudget as PlanBudget
from vantage.core.planner_budget import PlanStoppedError as PlanStoppedError
from vantage.core.planner_budget import PlanTooLargeError as PlanTooLargeError
from vantage.core.planner_budget import plan_cost as plan_cost
from vantage.core.planner_types import INTRINSICS_MODES as INTRINSICS_MODES
from vantage.core.planner_types import Candidate as Candidate
from vantage.core.planner_types import CandidatePrediction as CandidatePrediction
from vantage.core.planner_types import Cell as Cell
from vantage.core.planner_types import IntrinsicsMode as IntrinsicsMode
from vantage.core.planner_types import Mat4 as Mat4
from vantage.core.planner_types import NoiseModel as NoiseModel
from vantage.core.planner_types import VisibilityLimits as VisibilityLimits


def delta_y_direction_board(board: Board) -> NDArray[np.float64]:
    """D = p1 + p2 − p3 − p4 (3,), board frame, mm: Δy of a view is (camera y axis in board frame) · D."""
    p = board.labelled_corners_board()
    D: NDArray[np.float64] = p[0] + p[1] - p[2] - p[3]
    return D


def delta_y_closed_form(board: Board, cam_from_world: Mat4, world_from_board: NDArray[np.float64]
                        ) -> NDArray[np.float64]:
    """(M,) Δy per stop, mm (eq. 1) of a camera `cam_from_world` (4, 4) seeing boards (M, 4, 4); no rendering."""
    r_y = np.asarray(cam_from_world, dtype=np.float64)[1, :3]
    D = delta_y_direction_board(board)
    dy: NDArray[np.float64] = np.einsum("j,mjk,k->m", r_y, np.asarray(world_from_board)[:, :3, :3], D)
    return dy


#: Why a stop is not visible, per `plan_propagation.PROBLEMS` entry: (what it says, whether it carries a value).
_STOP_PROBLEMS = {
    "behind": ("the board is behind the camera or crosses its image plane", False),
    "back": ("the camera sees the back of the board (it is behind the board's plane)", False),
    "frame": ("the board leaves the image (clearance {lo}…{hi} px, needs ≥ {limit} px)", True),
    "oblique": ("the board is seen too obliquely ({lo}…{hi}°, limit {limit}°)", True),
    "small": ("the squares are too small ({lo}…{hi} px, needs ≥ {limit} px)", True),
    "unposed": ("the import did not pose the board here (not detected, or excluded)", False),
}


def problem_text(kind: str, values: Sequence[float], limit: float | None) -> str:
    """The sentence for stops failing one visibility check, with the range of their values."""
    text, valued = _STOP_PROBLEMS[kind]
    if not valued:
        return text
    lo, hi = f"{min(values):.0f}", f"{max(values):.0f}"
    text = text.replace("{lo}…{hi}", "{lo}") if lo == hi else text
    return text.format(lo=lo, hi=hi, limit=f"{limit:g}")


def predict_candidates(cell: Cell, candidates: Sequence[Candidate], noise: NoiseModel,
                       limits: VisibilityLimits | None = None, budget: PlanBudget | None = None,
                       pool: Sequence[Candidate] | None = None) -> list[CandidatePrediction]:
    """Visibility, ΔY and the predicted detection error of every candidate (module docstring), batched.

    `budget` (default `PlanBudget()`) is checked before any work (`PlanTooLargeError`) and between
    batches (`PlanStoppedError`). `pool`: in "shared" mode the locations whose views the shared
    calibration pools with each candidate's (`pooled_information`; default: the candidates)."""
    limits = limits or VisibilityLimits()
    budget = budget or PlanBudget()
    if not candidates:
        return []
    board = cell.board
    chunk = budget.admit(len(candidates), len(cell.stop_ids), board.cols * board.rows)
    world_from_cam = np.array([np.asarray(c.world_from_cam, dtype=np.float64) for c in candidates])
    cam_from_world = invert_many(world_from_cam)
    T_cb = np.matmul(cam_from_world[:, None], cell.world_from_board[None])  # (C, M, 4, 4)
    R, t = T_cb[..., :3, :3], T_cb[..., :3, 3]
    dy = np.einsum("cj,mjk,k->cm", cam_from_world[:, 1, :3], cell.world_from_board[:, :3, :3],
                   delta_y_direction_board(board))
    cols, tie = prop.free_intrinsics(cell.model, noise.dist_model, noise.fix_aspect_ratio)
    shared = pool_information(cell, candidates if pool is None else pool, noise, limits)
    pooled, spread = (None, None) if shared is None else (shared.information, shared.spread)
    code = np.empty(R.shape[:2], dtype=int)
    value = np.empty(R.shape[:2])
    stats: dict[str, NDArray[np.float64]] = {}
    known = noise.intrinsics == "known"
    group = budget.propagation_group(chunk, len(cell.stop_ids))  # candidates propagated together
    for start in range(0, len(candidates), group):
        end = min(len(candidates), start + group)
        normal, g2 = _survey_group(cell, candidates, R, t, noise, limits, None if known else cols, tie, code,
                                   value, budget, range(start, end, chunk), chunk)
        here = np.flatnonzero((code[start:end] < 0).sum(axis=1) >= limits.min_stops)
        if len(here) == 0:
            continue
        usable_here: slice | NDArray[np.int_] = here + start
        rows: slice | NDArray[np.int_] = here
        if here[-1] - here[0] + 1 == len(here):  # one run of candidates: views, no copies
            rows = slice(int(here[0]), int(here[-1]) + 1)
            usable_here = slice(start + rows.start, start + rows.stop)
        visible = code[usable_here] < 0
        ref_from_cam = np.matmul(cell.ref_from_world, world_from_cam[usable_here])
        normal_here = normal[rows]
        cov = None if known or g2 is None else unweighted_covariance(g2[rows], normal_here, visible, spread)
        got = prop.propagate(normal_here, visible, R[usable_here], t[usable_here], board.centre_board(),
                             ref_from_cam, noise.sigma_px, noise.tracker_noise_mm, not known, pooled, cov)
        for key, arr in got.items():
            stats.setdefault(key, np.full(len(candidates), np.nan))[usable_here] = arr
    return _predictions(cell, candidates, world_from_cam, dy, code, value, stats, limits)


def _survey_group(cell: Cell, candidates: Sequence[Candidate], R: NDArray[np.float64], t: NDArray[np.float64],
                  noise: NoiseModel, limits: VisibilityLimits, cols: list[int] | None, tie: bool,
                  code: NDArray[np.int_], value: NDArray[np.float64], budget: PlanBudget, starts: range, chunk: int
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """`survey_poses` and `weighed` of the batches of candidates starting at `starts` (`chunk` each, cam_from_board
    `R`, `t` mm of all candidates), the budget checked before each: writes `code` and `value` (C, M) of their rows
    and returns their weighed normal equations and g² (rows from `starts[0]`; g² None when flat)."""
    first, end = starts.start, starts.stop
    K = 6 + (0 if cols is None else len(cols))
    normal = np.empty((end - first, len(cell.stop_ids), K, K))  # each batch's survey writes its rows in place
    g2_all: NDArray[np.float64] | None = None
    for lo in starts:
        budget.checkpoint(lo, len(candidates))
        sl = slice(lo, min(end, lo + chunk))
        rows = normal[sl.start - first:sl.stop - first]
        code[sl], value[sl], _ = survey_poses(cell, R[sl], t[sl], limits, cols, tie,
                                              posed_stops(candidates[sl], cell.stop_ids), rows)
        _, g2 = weighed(noise, cell, rows, R[sl], t[sl], in_place=True)
        if g2 is not None:
            if g2_all is None:
                g2_all = np.empty((end - first,) + g2.shape[1:])
            g2_all[sl.start - first:sl.stop - first] = g2
    return normal, g2_all


def _predictions(cell: Cell, candidates: Sequence[Candidate], world_from_cam: NDArray[np.float64],
                 dy: NDArray[np.float64], code: NDArray[np.int_], value: NDArray[np.float64],
                 stats: dict[str, NDArray[np.float64]], limits: VisibilityLimits) -> list[CandidatePrediction]:
    """One `CandidatePrediction` per candidate from the batched results: `dy` (C, M) Δy per stop mm, `code`
    and `value` (C, M) of `plan_propagation.survey`, `stats` the (C,) arrays of `propagate` (NaN where
    not predicted)."""
    visible = code < 0
    n_visible_array = visible.sum(axis=1)
    n_visible = n_visible_array.tolist()                                 # Python ints and bools: no numpy scalars
    usable = (n_visible_array >= limits.min_stops).tolist()              # per candidate in the loop below
    limit_of = {"frame": limits.margin_px, "oblique": limits.max_obliquity_deg, "small": limits.min_square_px}
    ids = list(cell.stop_ids)
    positions = world_from_cam[:, :3, 3].tolist()
    delta_y_mean, delta_y_sum = dy.mean(axis=1).tolist(), dy.sum(axis=1).tolist()
    figures = {k: v.tolist() for k, v in stats.items() if k != "cond"}
    determined = np.isfinite(stats["cond"]).tolist() if "cond" in stats else [False] * len(candidates)
    out = []
    for c, cand in enumerate(candidates):
        reasons = []
        partial = n_visible[c] < len(ids)
        for k, kind in enumerate(prop.PROBLEMS if partial else ()):
            failing = np.flatnonzero(code[c] == k)
            if len(failing):
                stops = [ids[i] for i in failing]
                reasons.append(f"stop{'s' if len(stops) > 1 else ''} {', '.join(stops)}: "
                               + problem_text(kind, value[c, failing].tolist(), limit_of.get(kind)))
        base = dict(position_mm=positions[c], d_mm=cand.d_mm, label=cand.label, visible_stops=n_visible[c],
                    visible_stop_ids=[ids[i] for i in np.flatnonzero(visible[c])] if partial else list(ids),
                    delta_y_mean_mm=delta_y_mean[c], delta_y_sum_mm=delta_y_sum[c])
        if not usable[c]:
            reasons.insert(0, f"unusable: {n_visible[c]} of {len(ids)} stops visible, needs {limits.min_stops}")
            out.append(CandidatePrediction(**base, usable=False, reasons=reasons))
        elif not determined[c]:
            reasons.insert(0, "unusable: the visible stops do not determine the intrinsics (their normal "
                              "equations are singular)")
            out.append(CandidatePrediction(**base, usable=False, reasons=reasons))
        else:
            errors: dict[str, Any] = {k: v[c] for k, v in figures.items()}
            out.append(CandidatePrediction(**base, usable=True, reasons=reasons, **errors))
    return out


def predict_candidate(cell: Cell, candidate: Candidate, noise: NoiseModel,
                      limits: VisibilityLimits | None = None, budget: PlanBudget | None = None,
                      pool: Sequence[Candidate] | None = None) -> CandidatePrediction:
    """`predict_candidates` of one candidate (in "shared" mode give the `pool` of the shared solve)."""
    return predict_candidates(cell, [candidate], noise, limits, budget, pool)[0]


def zero_crossings(d_mm: Sequence[float], delta_y_mm: Sequence[float]) -> list[float]:
    """Every d (mm) where ΔY (mm) changes sign between neighbouring rail samples, by linear interpolation."""
    d, y = np.asarray(d_mm, dtype=np.float64), np.asarray(delta_y_mm, dtype=np.float64)
    out = []
    for a in range(len(d) - 1):
        if y[a] == 0.0:
            out.append(float(d[a]))
        elif y[a] * y[a + 1] < 0:
            out.append(float(d[a] + (d[a + 1] - d[a]) * y[a] / (y[a] - y[a + 1])))
    if len(y) and y[-1] == 0.0:
        out.append(float(d[-1]))
    return out


def refine_zero(delta_y_at: Callable[[float], float], lo_mm: float, hi_mm: float) -> float:
    """d (mm) in [lo_mm, hi_mm] where the closed-form ΔY(d) is zero (Brent, to 1e-3 mm); ends must bracket it."""
    from scipy.optimize import brentq  # here: only the rail refinement needs it

    return float(brentq(delta_y_at, lo_mm, hi_mm, xtol=1e-3))


def plan(cell: Cell, candidates: Sequence[Candidate], noise: NoiseModel, limits: VisibilityLimits | None = None,
         *, delta_y_at: Callable[[float], float] | None = None,
         unplaceable: Sequence[tuple[int, str]] = (), budget: PlanBudget | None = None,
         pool: Sequence[Candidate] | None = None) -> dict[str, Any]:
    """Predict every candidate and name the best; the JSON contract of `vantage plan --json` (README "Plan").

    `candidates` in order (along the rail when they have `d_mm`); `delta_y_at(d_mm)` gives the closed-form
    ΔY (mean, mm) at any d of the rail, used to refine the zero crossing between two candidates;
    `unplaceable` lists (index, reason) of candidates whose pose could not be formed (their entry in
    `candidates` is then ignored and reported unusable). Returns a dict: `candidates` (list of
    `CandidatePrediction.to_dict()`), `best` (the usable candidate of least predicted overall error, with
    `reason`; None if no candidate is usable), `delta_y_zero_d_mm` (rail only: the zero crossing of the
    predicted ΔY nearest the rail's middle, or None) with `delta_y_zero_all_d_mm`, `message` (why there is
    no best, or None), `comparison` (best vs ΔY zero, a sentence). `budget` and `pool` as
    `predict_candidates` (default pool: the placeable candidates).
    """
    limits = limits or VisibilityLimits()
    bad = dict(unplaceable)
    placed = [k for k in range(len(candidates)) if k not in bad]
    placed_candidates = [candidates[k] for k in placed]
    predicted = dict(zip(placed, predict_candidates(cell, placed_candidates, noise, limits, budget,
                                                    placed_candidates if pool is None else pool), strict=True))
    predictions: list[CandidatePrediction] = []
    for k, cand in enumerate(candidates):
        if k in bad:
            T = np.asarray(cand.world_from_cam, dtype=np.float64)
            predictions.append(CandidatePrediction(
                position_mm=T[:3, 3].tolist(), d_mm=cand.d_mm, label=cand.label, usable=False, visible_stops=0,
                visible_stop_ids=[], delta_y_mean_mm=None, delta_y_sum_mm=None,
                reasons=[f"unusable: {bad[k]}"]))
        else:
            predictions.append(predicted[k])
    usable = [p for p in predictions if p.usable and p.overall_mm is not None]
    out: dict[str, Any] = {"candidates": [p.to_dict() for p in predictions], "best": None, "message": None,
                 "delta_y_zero_d_mm": None, "delta_y_zero_all_d_mm": [], "comparison": None}
    if not predictions:
        out["message"] = "no candidates to plan"
        return out
    if usable:
        out["best"] = _best_entry(usable)
    else:
        out["message"] = _no_best_message(predictions, limits)
    out["delta_y_zero_all_d_mm"], out["delta_y_zero_d_mm"] = _rail_zero(predictions, delta_y_at)
    out["comparison"] = _comparison(out, predictions)
    return out


def _best_entry(usable: list[CandidatePrediction]) -> dict[str, Any]:
    """The usable candidate of least predicted overall error, as `to_dict()` with its `reason`."""
    ranked = sorted(usable, key=lambda p: math.inf if p.overall_mm is None else p.overall_mm)
    best = ranked[0]
    entry = best.to_dict()
    reason = (f"least predicted overall error of {len(usable)} usable candidate"
              f"{'s' if len(usable) > 1 else ''}: {best.overall_mm:.3f} mm (a measurement over its "
              f"{best.visible_stops} stops would fall in {best.overall_p10_mm:.3f}–{best.overall_p90_mm:.3f} mm "
              f"in 8 of 10 repeats)")
    if len(ranked) > 1:
        second = ranked[1]
        reason += (f"; the next best predicts {second.overall_mm:.3f} mm"
                   + (" — within that spread, so the two are not told apart by one measurement"
                      if _in_band(second.overall_mm, best.overall_p10_mm, best.overall_p90_mm) else ""))
    entry["reason"] = reason
    return entry


def _in_band(value_mm: float | None, p10_mm: float | None, p90_mm: float | None) -> bool:
    """Whether `value_mm` lies inside the 10–90 % band [p10, p90] (mm); False when any is missing."""
    return value_mm is not None and p10_mm is not None and p90_mm is not None and p10_mm <= value_mm <= p90_mm


def _no_best_message(predictions: list[CandidatePrediction], limits: VisibilityLimits) -> str:
    """Why no candidate is usable: the three most common reasons, with how many candidates each stops."""
    counts: dict[str, int] = {}
    for p in predictions:
        for r in p.reasons[1:] or p.reasons:
            key = r.split(": ", 1)[-1].split(" (")[0]  # the check, without the stops and values
            counts[key] = counts.get(key, 0) + 1
    common = sorted(counts.items(), key=lambda kv: -kv[1])[:3]
    return (f"none of the {len(predictions)} candidates is usable (each needs {limits.min_stops} "
            f"visible stops); most common reasons: "
            + "; ".join(f"{r} ({n} candidate{'s' if n > 1 else ''})" for r, n in common))


def _rail_zero(predictions: list[CandidatePrediction], delta_y_at: Callable[[float], float] | None
               ) -> tuple[list[float], float | None]:
    """(every d, mm, where the predicted ΔY crosses zero along the rail — refined by `delta_y_at` when given —
    and the one nearest the rail's middle, or None)."""
    railed = [(p.d_mm, p.delta_y_mean_mm) for p in predictions if p.d_mm is not None and p.delta_y_mean_mm is not None]
    if len(railed) < 2:
        return [], None
    railed.sort()
    d, y = [r[0] for r in railed], [r[1] for r in railed]
    roots = zero_crossings(d, y)
    if delta_y_at is not None:
        refined: list[float] = []
        for root in roots:
            j = int(np.searchsorted(d, root))
            lo, hi = d[max(j - 1, 0)], d[min(j, len(d) - 1)]
            refined.append(refine_zero(delta_y_at, lo, hi) if lo < hi and delta_y_at(lo) * delta_y_at(hi) < 0 else root)
        roots = refined
    middle = (d[0] + d[-1]) / 2
    return roots, min(roots, key=lambda r: abs(r - middle)) if roots else None


def _comparison(out: dict[str, Any], predictions: list[CandidatePrediction]) -> str | None:
    """One sentence: does the least predicted error sit where ΔY crosses zero?"""
    best, zero = out["best"], out["delta_y_zero_d_mm"]
    if best is None:
        return None
    if best["d_mm"] is None:
        return (f"least predicted error at {_fmt_pos(best['position_mm'])} "
                f"(predicted ΔY there {best['predicted_delta_y_mean_mm']:+.1f} mm, mean over stops)")
    if zero is None:
        return (f"least predicted error at d = {best['d_mm']:.0f} mm; ΔY does not cross zero on this rail "
                f"(predicted ΔY {best['predicted_delta_y_mean_mm']:+.1f} mm there)")
    near = min((p for p in predictions if p.usable and p.d_mm is not None), key=lambda p: abs(p.d_mm - zero))
    gap = abs(best["d_mm"] - zero)
    head = (f"least predicted error at d = {best['d_mm']:.0f} mm ({best['predicted_overall_mm']:.3f} mm); "
            f"ΔY crosses zero at d = {zero:.0f} mm, {gap:.0f} mm from it, where the nearest usable candidate "
            f"predicts {near.overall_mm:.3f} mm")
    if gap <= 1.5 * _rail_step(predictions):
        return head + " — they coincide (within 1.5 rail steps)"
    if _in_band(near.overall_mm, best["predicted_overall_p10_mm"], best["predicted_overall_p90_mm"]):
        return head + (" — apart, but within the best one's 10–90 % band: one measurement at each would not "
                       "tell them apart")
    factor = near.overall_mm / best["predicted_overall_mm"]
    return head + f" — they do not coincide: at the ΔY zero the predicted error is {factor:.1f}× the least"


def _rail_step(predictions: list[CandidatePrediction]) -> float:
    d = sorted(p.d_mm for p in predictions if p.d_mm is not None)
    return float(np.median(np.diff(d))) if len(d) > 1 else 0.0


def _fmt_pos(p: list[float]) -> str:
    return "(" + ", ".join(f"{v:.0f}" for v in p) + ") mm"
