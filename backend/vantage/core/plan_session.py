"""Planning from a measured session: its camera model, board and stops, candidates along its locations' line.

Frames (mm): the session's world is the tracker frame when the reference location is registered,
else the reference camera's frame. A location's pose is `world_from_cam` (its registration's
tracker_from_cam, or the mean over shared stops of world_from_board · board_from_cam). The stops are the
reference location's board poses mapped into the world (other locations fill stops it lacks).
Candidates lie on the least-squares line through the locations' optical centres, from a quarter of
the span before the first to a quarter after the last, aimed at the point nearest to all the
locations' optical axes (or, if the axes do not meet within 5 % of the viewing distance, with the
locations' mean orientation).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core import planner
from vantage.core.board import Board
from vantage.core.camera_model import DIST_FREE, CameraModel
from vantage.core.corner_noise import NoiseShape, fit_shape, view_geometry
from vantage.core.plan_cell import assumptions
from vantage.errors import InvalidInputError

Mat4 = NDArray[np.float64]


@dataclass(frozen=True)
class MeasuredLocation:
    """One analysed location: `cam_from_board` per stop id (4, 4) mm, `tracker_from_cam` (4, 4) or None,
    the measured overall error (mm) and ΔY mean (mm) or None, and its residuals (Σ r², px²; corners; views);
    `view_sigma_px`: per stop id, (σ px per axis, seen corners) of that view's residuals
    (`corner_noise.view_rms_px`), for the corner-noise shape (empty: the pooled σ for every view)."""

    label: str
    d_mm: float
    is_reference: bool
    cam_from_board: dict[str, Mat4]
    tracker_from_cam: Mat4 | None
    overall_error_mm: float | None
    delta_y_mean_mm: float | None
    residual_sq_px2: float
    n_corners: int
    view_sigma_px: dict[str, tuple[float, int]] = field(default_factory=dict)


def nearest_rotation(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """The rotation nearest (Frobenius) to a 3×3 matrix, e.g. a mean of rotations."""
    U, _, Vt = np.linalg.svd(M)
    R: NDArray[np.float64] = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt
    return R


def corner_noise_from_residuals(locations: Sequence[MeasuredLocation], dist_model: str,
                                intrinsics: planner.IntrinsicsMode = "per_location") -> float:
    """σ per image axis, px: √(Σ r² / dof) pooled over the locations, dof = 2·corners − (intrinsics + 6·views),
    the intrinsics counted once per location ("per_location"), once in all ("shared") or not at all ("known")."""
    p = 4 + len(DIST_FREE[dist_model])
    ss = sum(loc.residual_sq_px2 for loc in locations)
    per_location = p if intrinsics == "per_location" else 0
    dof = sum(2 * loc.n_corners - per_location - 6 * len(loc.cam_from_board) for loc in locations)
    dof -= p if intrinsics == "shared" else 0
    if dof <= 0 or ss <= 0:
        raise InvalidInputError("the session's residuals leave no degrees of freedom to estimate the corner noise")
    return math.sqrt(ss / dof)


def session_noise_shape(model: CameraModel, board: Board, locations: Sequence[MeasuredLocation]) -> NoiseShape:
    """`corner_noise.fit_shape` over the views of `locations` with residuals (`view_sigma_px`), their geometry
    from each view's cam_from_board (mm) and the model's fx (px)."""
    square, oblique, sigma, corners = [], [], [], []
    for loc in locations:
        for stop, (s, n) in loc.view_sigma_px.items():
            T = loc.cam_from_board.get(stop)
            if T is None:
                continue
            sq, ob = view_geometry(T[:3, :3], T[:3, 3], model.fx, board.square_mm, board.centre_board())
            square.append(float(sq))
            oblique.append(float(ob))
            sigma.append(s)
            corners.append(n)
    return fit_shape(square, oblique, sigma, corners)


def _world_from_cams(locations: Sequence[MeasuredLocation], reference: MeasuredLocation) -> dict[str, Mat4]:
    registered = reference.tracker_from_cam is not None
    ref_stops = {s: T for s, T in reference.cam_from_board.items()}
    out: dict[str, Mat4] = {}
    for loc in locations:
        if registered and loc.tracker_from_cam is not None:
            out[loc.label] = np.asarray(loc.tracker_from_cam, dtype=np.float64)
            continue
        world_from_ref = np.asarray(reference.tracker_from_cam) if registered else np.eye(4)
        shared = sorted(set(ref_stops) & set(loc.cam_from_board))
        if not shared:
            continue
        est = [world_from_ref @ ref_stops[s] @ planner.invert(loc.cam_from_board[s]) for s in shared]
        T = np.eye(4)
        T[:3, :3] = nearest_rotation(np.sum([e[:3, :3] for e in est], axis=0))
        T[:3, 3] = np.mean([e[:3, 3] for e in est], axis=0)
        out[loc.label] = T
    return out


def _aim(poses: list[Mat4]) -> tuple[str, NDArray[np.float64] | None, NDArray[np.float64]]:
    """('point', aim point, up) or ('fixed', None, mean rotation flattened) of the located cameras."""
    centres = np.array([T[:3, 3] for T in poses])
    axes = np.array([T[:3, 2] for T in poses])
    xs = np.array([T[:3, 0] for T in poses])
    ys = np.array([T[:3, 1] for T in poses])
    if len(poses) >= 2:
        A = sum(np.eye(3) - np.outer(z, z) for z in axes)
        if np.linalg.cond(A) < 1e8:
            a = np.linalg.solve(A, sum((np.eye(3) - np.outer(z, z)) @ c for z, c in zip(axes, centres, strict=True)))
            miss = [np.linalg.norm((np.eye(3) - np.outer(z, z)) @ (a - c)) for z, c in zip(axes, centres, strict=True)]
            distance = np.mean([np.linalg.norm(a - c) for c in centres])
            if np.sqrt(np.mean(np.square(miss))) < 0.05 * distance:
                w, V = np.linalg.eigh(xs.T @ xs)  # up ⟂ every image x axis (image x horizontal)
                up = V[:, 0] if w[1] > 1e-6 * w[2] else -ys.mean(axis=0)
                if up @ ys.mean(axis=0) > 0:
                    up = -up
                return "point", a, up / np.linalg.norm(up)
    return "fixed", None, nearest_rotation(np.sum([T[:3, :3] for T in poses], axis=0)).ravel()


def _look_at(position: NDArray[np.float64], target: NDArray[np.float64], up: NDArray[np.float64]) -> Mat4:
    z = target - position
    if np.linalg.norm(z) < 1e-9:
        raise InvalidInputError("candidate at the aim point")
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise InvalidInputError("candidate looks along the up direction")
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = position
    return T


def plan_measured(model: CameraModel, board: Board, locations: Sequence[MeasuredLocation], *, dist_model: str,
                  tracker_noise_mm: float, corner_noise_px: float | None = None, averaging_n: int = 1,
                  limits: planner.VisibilityLimits | None = None, samples: int = 61,
                  source: str = "a measured session", budget: planner.PlanBudget | None = None,
                  intrinsics: planner.IntrinsicsMode = "shared", noise_shape: bool = True) -> dict[str, Any]:
    """The plan of a measured session (module docstring): `planner.plan` output plus `own_locations`
    (predicted vs measured error at the session's own poses, with Spearman's ρ and a sentence computed
    from where each measured value falls in its band, `band_sentence`) and `assumptions`. `intrinsics`:
    the mode the session's import solved them in ("shared": pooled over the session's own located
    locations). `noise_shape`: σ per view shaped by the session's own residuals (`session_noise_shape`; False:
    the pooled σ for every view)."""
    limits = limits or planner.VisibilityLimits()
    located = [loc for loc in locations if loc.cam_from_board]
    reference = next((loc for loc in located if loc.is_reference), located[0] if located else None)
    if reference is None:
        raise InvalidInputError("the session has no analysed location to plan from")
    sigma = (corner_noise_px if corner_noise_px is not None
             else corner_noise_from_residuals(located, dist_model, intrinsics))
    poses = _world_from_cams(located, reference)
    world_from_ref = poses[reference.label]
    stops: dict[str, Mat4] = {s: world_from_ref @ T for s, T in reference.cam_from_board.items()}
    for loc in located:
        for s, T in loc.cam_from_board.items():
            if s not in stops and loc.label in poses:
                stops[s] = poses[loc.label] @ T
    stop_ids = tuple(sorted(stops))
    cell = planner.Cell(model, board, np.array([stops[s] for s in stop_ids]), stop_ids)
    shape = session_noise_shape(model, board, located) if noise_shape and corner_noise_px is None else None
    noise = planner.NoiseModel(corner_noise_px=sigma, averaging_n=averaging_n, tracker_noise_mm=tracker_noise_mm,
                               intrinsics=intrinsics, dist_model=dist_model, shape=shape)

    ordered = [loc for loc in located if loc.label in poses]
    # the import's own views: each location's visible stops are those it posed (`plan_pool.posed_visibility`)
    pool = [planner.Candidate(poses[loc.label], loc.d_mm, loc.label, tuple(sorted(loc.cam_from_board)))
            for loc in ordered]
    kind, aim, up_or_R = _aim([poses[loc.label] for loc in ordered])
    candidates: list[planner.Candidate] = []
    unplaceable: list[tuple[int, str]] = []
    rail = None
    if len(ordered) >= 2:
        centres = np.array([poses[loc.label][:3, 3] for loc in ordered])
        u = np.linalg.svd(centres - centres.mean(axis=0))[2][0]
        t = (centres - poses[reference.label][:3, 3]) @ u
        d = np.array([loc.d_mm for loc in ordered])
        if np.ptp(d) > 0 and np.corrcoef(t, d)[0, 1] < 0:
            u, t = -u, -t
        span = max(float(np.ptp(t)), 1.0)
        origin = poses[reference.label][:3, 3]
        rail = (origin, u)
        for s in np.linspace(t.min() - span / 4, t.max() + span / 4, samples):
            pos = origin + s * u
            try:
                T = _look_at(pos, aim, up_or_R) if aim is not None else _fixed(pos, up_or_R)
            except InvalidInputError as exc:
                T = _fixed(pos, np.eye(3).ravel())
                unplaceable.append((len(candidates), str(exc)))
            candidates.append(planner.Candidate(T, reference.d_mm + float(s)))

    def delta_y_at(d_mm: float) -> float:
        assert rail is not None  # the planner is given delta_y_at only with a rail
        pos = rail[0] + (d_mm - reference.d_mm) * rail[1]
        T = _look_at(pos, aim, up_or_R) if aim is not None else _fixed(pos, up_or_R)
        return float(planner.delta_y_closed_form(board, planner.invert(T), cell.world_from_board).mean())

    out = planner.plan(cell, candidates, noise, limits, delta_y_at=delta_y_at if rail else None,
                       unplaceable=unplaceable, budget=budget, pool=pool)
    out["kind"] = "session"
    out["own_locations"] = _own_locations(cell, ordered, pool, noise, limits)
    out["assumptions"] = assumptions(
        cell, noise, limits, source=source,
        aim=(f"looks at {np.round(aim, 1).tolist()} mm, the point nearest to the locations' optical axes"
             if aim is not None else "the locations' mean orientation"),
        sigma_source=("given" if corner_noise_px is not None else
                      "estimated from the session's reprojection residuals (σ per image axis)"))
    out["assumptions"]["corner_noise_shape"] = None if shape is None else shape.to_dict()
    out["assumptions"]["frame"] = ("the tracker frame (the reference location's registration)"
                                   if reference.tracker_from_cam is not None else
                                   "the reference location's camera frame (no registration)")
    return out


def _own_locations(cell: planner.Cell, ordered: Sequence[MeasuredLocation], pool: list[planner.Candidate],
                   noise: planner.NoiseModel, limits: planner.VisibilityLimits) -> dict[str, Any]:
    """Predicted against measured error (mm) at the session's own located locations `ordered` (their candidates
    `pool`, world frame mm): one row each, Spearman's ρ over the rows with both (from 3), and `band_sentence`."""
    own = planner.predict_candidates(cell, pool, noise, limits, pool=pool)
    rows: list[dict[str, Any]] = [{"label": loc.label, "d_mm": loc.d_mm, "position_mm": p.position_mm,
             "predicted_overall_mm": p.overall_mm, "predicted_overall_p10_mm": p.overall_p10_mm,
             "predicted_overall_p90_mm": p.overall_p90_mm, "measured_overall_mm": loc.overall_error_mm,
             "predicted_delta_y_mean_mm": p.delta_y_mean_mm, "measured_delta_y_mean_mm": loc.delta_y_mean_mm,
             "usable": p.usable}
            for loc, p in zip(ordered, own, strict=True)]
    pairs: list[tuple[float, float]] = [(r["predicted_overall_mm"], r["measured_overall_mm"]) for r in rows
             if r["predicted_overall_mm"] is not None and r["measured_overall_mm"] is not None]
    rho = None
    if len(pairs) >= 3:
        from scipy.stats import spearmanr  # here: only this comparison needs scipy.stats

        value = spearmanr([p for p, _ in pairs], [m for _, m in pairs]).statistic
        rho = None if not np.isfinite(value) else float(value)
    return {"rows": rows, "spearman": rho, "n": len(pairs), "note": band_sentence(rows)}


def band_sentence(rows: Sequence[dict[str, Any]]) -> str:
    """The sentence under the own-locations band, computed from it: how many measured overall errors (mm)
    fall below, inside and above their own predicted 10–90 % band (80 % of repeats would fall inside)."""
    rated = [r for r in rows if r.get("measured_overall_mm") is not None
             and r.get("predicted_overall_p10_mm") is not None and r.get("predicted_overall_p90_mm") is not None]
    if not rated:
        return "predicted at each location's measured pose; no location has both a measured and a predicted error"
    below = [r["label"] for r in rated if r["measured_overall_mm"] < r["predicted_overall_p10_mm"]]
    above = [r["label"] for r in rated if r["measured_overall_mm"] > r["predicted_overall_p90_mm"]]
    inside = len(rated) - len(below) - len(above)
    n = len(rated)
    parts = [f"{inside} of {n} measured overall error{'s' if n > 1 else ''} within {'its' if n == 1 else 'their'} "
             "predicted 10–90 % band (8 of 10 would be, if the prediction holds)"]
    if below:
        parts.append(f"{len(below)} below it ({', '.join(below)}: the prediction is pessimistic there)")
    if above:
        parts.append(f"{len(above)} above it ({', '.join(above)}: the prediction is optimistic there)")
    return "predicted at each location's measured pose; " + "; ".join(parts)


def _fixed(position: NDArray[np.float64], R_flat: NDArray[np.float64]) -> Mat4:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R_flat).reshape(3, 3)
    T[:3, 3] = position
    return T
