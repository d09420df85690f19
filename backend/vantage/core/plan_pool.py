"""The survey of a plan's poses with the stops a session's import posed, and the pool of a shared solve.

Frames and units as `vantage.core.planner` (README "Conventions"): lengths mm; camera frame OpenCV's; board frame
OpenCV object points; a cell's `world` frame any right-handed frame its stops and candidates are given in;
transforms 4×4, target first. Normal equations JᵀJ in px⁻² per unit corner variance (`plan_propagation.survey`).

A session's own location (`Candidate.posed_stops`) is predicted over the stops its import posed: the visibility
limits forecast detection, there it was measured. Such a stop counts toward the `min_stops` whose normal equations
`survey` forms whatever frame, obliquity or square-size limit it fails (only a board behind the camera or with its
back to it stays out), so a location the import posed is predicted over every stop it posed.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vantage.core import plan_propagation as prop
from vantage.core.board import Board
from vantage.core.corner_noise import sandwich_covariance, unweighted_information, variance_factors
from vantage.core.planner_budget import CHUNK
from vantage.core.planner_types import Candidate, Cell, Mat4, NoiseModel, VisibilityLimits
from vantage.errors import InvalidInputError, quoted

F64 = NDArray[np.float64]


def invert(T: Mat4) -> Mat4:
    """Inverse of a rigid 4×4 transform (any frames, mm)."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R.T, -R.T @ t
    return out


def invert_many(T: F64) -> F64:
    """Inverses (K, 4, 4) of rigid 4×4 transforms T (K, 4, 4) (any frames, mm)."""
    R_t = np.swapaxes(T[:, :3, :3], -1, -2)
    out = np.tile(np.eye(4), (len(T), 1, 1))
    out[:, :3, :3], out[:, :3, 3] = R_t, -(R_t @ T[:, :3, 3:])[..., 0]
    return out


def board_outline_board(board: Board, margin_mm: float, per_edge: int = 8) -> F64:
    """(4·per_edge, 3) points round the physical board edge (inner grid + one square + margin), board frame, mm."""
    s, m = board.square_mm, margin_mm
    x0, y0, x1, y1 = -s - m, -s - m, board.cols * s + m, board.rows * s + m
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    xs = np.concatenate([x0 + t * (x1 - x0), np.full_like(t, x1), x1 - t * (x1 - x0), np.full_like(t, x0)])
    ys = np.concatenate([np.full_like(t, y0), y0 + t * (y1 - y0), np.full_like(t, y1), y1 - t * (y1 - y0)])
    return np.column_stack([xs, ys, np.zeros_like(xs)])


@functools.lru_cache(maxsize=8)
def _board_points(board: Board, margin_mm: float) -> tuple[F64, F64]:
    """(`board_outline_board`, `Board.object_points`) of a board, mm, read-only: the same for every survey of a plan
    (built once, not per batch)."""
    outline, corners = board_outline_board(board, margin_mm), board.object_points()
    outline.flags.writeable = corners.flags.writeable = False
    return outline, corners


def limits_tuple(limits: VisibilityLimits) -> tuple[float, float, float, int]:
    """(margin px, max obliquity deg, min square px, min stops): `plan_propagation.survey`'s `limits`."""
    return limits.margin_px, limits.max_obliquity_deg, limits.min_square_px, limits.min_stops


@dataclass(frozen=True)
class Posed:
    """Which candidates of a batch were measured and the stops their import posed: `measured` (C,) True for a
    candidate with `posed_stops`; `stops` (C, M) its posed stops (all False for one not measured)."""

    measured: NDArray[np.bool_]
    stops: NDArray[np.bool_]


def posed_stops(candidates: Sequence[Candidate], stop_ids: Sequence[str]) -> Posed | None:
    """The `Posed` of `candidates` over the cell's `stop_ids`; None when none has `posed_stops`. A posed stop id
    that is not one of `stop_ids` raises `InvalidInputError` naming the candidate and the unknown ids (the
    caller built the candidate from another cell's stops)."""
    rows = [c for c, cand in enumerate(candidates) if cand.posed_stops is not None]
    if not rows:
        return None
    index = {s: m for m, s in enumerate(stop_ids)}
    measured = np.zeros(len(candidates), dtype=bool)
    stops = np.zeros((len(candidates), len(stop_ids)), dtype=bool)
    for c in rows:
        ids = candidates[c].posed_stops or ()
        unknown = sorted({s for s in ids if s not in index})
        if unknown:
            name = quoted(candidates[c].label) if candidates[c].label is not None else f"#{c}"
            raise InvalidInputError(
                f"candidate {name}: posed_stops names {len(unknown)} stop{'s' if len(unknown) > 1 else ''} the "
                f"cell does not have: {', '.join(quoted(s) for s in unknown[:10])}"
                f"{' …' if len(unknown) > 10 else ''} (the cell's stops: {len(stop_ids)})")
        measured[c] = True
        stops[c, [index[s] for s in ids]] = True
    return Posed(measured, stops)


def posed_visibility(code: NDArray[np.int_], posed: Posed | None) -> NDArray[np.int_]:
    """`survey`'s `code` (C, M) with the stops each measured candidate's import posed as its visible ones: a posed
    stop that failed a limit (frame, oblique, small) is visible (−1; `survey` formed its normal equations, given
    the same `posed`), a stop not posed gets "unposed", behind and back stay. Candidates not measured keep
    their code. The import posed views the limits refuse (squares of 6–8 px against `min_square_px` 8 on
    renders): left out, their location's predicted error averaged fewer, better-posed views than it measured."""
    if posed is None:
        return code
    unposed = prop.PROBLEMS.index("unposed")
    limited = code >= prop.PROBLEMS.index("frame")
    measured = np.where(posed.stops & limited, -1, np.where(~posed.stops & (code < 0), unposed, code))
    out: NDArray[np.int_] = np.where(posed.measured[:, None], measured, code)
    return out


def survey_poses(cell: Cell, R: F64, t: F64, limits: VisibilityLimits, cols: list[int] | None, tie_fy: bool,
                 posed: Posed | None, out: F64 | None = None) -> tuple[NDArray[np.int_], F64, F64]:
    """`plan_propagation.survey` of cam_from_board `R` (C, M, 3, 3), `t` (C, M, 3) mm of the cell's board with the
    posed stops of measured candidates (`posed`) counted as visible: (code (C, M) after `posed_visibility`,
    value (C, M), normal (C, M, 6 + p, 6 + p) at unit σ, written into `out` when given)."""
    board = cell.board
    outline, corners = _board_points(board, cell.board_margin_mm)
    code, value, normal, _ = prop.survey(cell.model, R, t, outline, corners, (board.rows, board.cols),
                                         board.centre_board(),
                                         limits_tuple(limits), cols, tie_fy,
                                         None if posed is None else posed.stops, out)
    return posed_visibility(code, posed), value, normal


def weighed(noise: NoiseModel, cell: Cell, normal: F64, R: F64, t: F64, in_place: bool = False
            ) -> tuple[F64, F64 | None]:
    """(`normal` (C, M, K, K) divided by each stop's g² — the information of corners of σ = σ_pooled·g —, g² (C, M)
    or None when `noise.shape` is None or flat, then `normal` itself), R, t cam_from_board mm as `survey_poses`;
    `in_place`: divided in `normal` itself."""
    board = cell.board
    g2 = variance_factors(noise.shape, R, t, cell.model.fx, board.square_mm, board.centre_board())
    if g2 is None:
        return normal, None
    if in_place:
        np.divide(normal, g2[..., None, None], out=normal)
        return normal, g2
    return normal / g2[..., None, None], g2


@dataclass(frozen=True)
class PoolInformation:
    """What the other L − 1 locations of a shared solve add to each candidate's, per unit pooled σ²:
    `information` (p, p) on the intrinsics (`plan_propagation.intrinsics_information` units) and `spread`
    ((S_u, W), each (p, p), of `corner_noise.unweighted_information`; None when σ is the same for every view)."""

    information: F64
    spread: tuple[F64, F64] | None


def pool_information(cell: Cell, pool: Sequence[Candidate], noise: NoiseModel, limits: VisibilityLimits
                     ) -> PoolInformation | None:
    """(L − 1) × the means over the usable poses of `pool` (the session's or the scenario's locations, world
    frame, mm) of their information and (S_u, W) on the intrinsics, from one survey of the pool; L =
    `noise.shared_locations` or len(pool). None outside "shared" mode, for L ≤ 1 or when no pose of the pool
    is usable (then each candidate's own views count alone)."""
    if noise.intrinsics != "shared" or not pool:
        return None
    L = noise.shared_locations if noise.shared_locations is not None else len(pool)
    if L <= 1:
        return None
    cols, tie = prop.free_intrinsics(cell.model, noise.dist_model, noise.fix_aspect_ratio)
    total: F64 | None = None
    sums: tuple[F64, F64] | None = None
    n = 0
    for lo in range(0, len(pool), CHUNK):
        chunk = pool[lo:lo + CHUNK]
        T = np.array([invert(np.asarray(c.world_from_cam, dtype=np.float64)) for c in chunk])
        T_cb = np.matmul(T[:, None], cell.world_from_board[None])
        R, t = T_cb[..., :3, :3], T_cb[..., :3, 3]
        code, _, normal = survey_poses(cell, R, t, limits, cols, tie, posed_stops(chunk, cell.stop_ids))
        normal, g2 = weighed(noise, cell, normal, R, t)
        ok = np.flatnonzero((code < 0).sum(axis=1) >= limits.min_stops)
        if not len(ok):
            continue
        S = prop.intrinsics_information(normal[ok], code[ok] < 0).sum(axis=0)
        total = S if total is None else total + S
        if g2 is not None:
            S_u, W = unweighted_information(normal[ok], g2[ok], code[ok] < 0)
            got = (S_u.sum(axis=0), W.sum(axis=0))
            sums = got if sums is None else (sums[0] + got[0], sums[1] + got[1])
        n += len(ok)
    if total is None:
        return None
    k = (L - 1) / n
    return PoolInformation(total * k, None if sums is None else (sums[0] * k, sums[1] * k))


def pooled_information(cell: Cell, pool: Sequence[Candidate], noise: NoiseModel, limits: VisibilityLimits
                       ) -> F64 | None:
    """`pool_information`'s information on the intrinsics (p, p), or None."""
    got = pool_information(cell, pool, noise, limits)
    return None if got is None else got.information


def pooled_spread(cell: Cell, pool: Sequence[Candidate], noise: NoiseModel, limits: VisibilityLimits
                  ) -> tuple[F64, F64] | None:
    """`pool_information`'s (S_u, W), each (p, p), which replace its weighted information when σ differs between
    views; None where that is None or the shape is flat."""
    got = pool_information(cell, pool, noise, limits)
    return None if got is None else got.spread


def unweighted_covariance(g2: F64 | None, weighed_normal: F64, visible: NDArray[np.bool_],
                          spread: tuple[F64, F64] | None) -> F64 | None:
    """(C, p, p) the intrinsics' covariance per unit pooled σ² of the import's unweighted solve of candidates
    whose stops (`visible` (C, M)) have σ = σ_pooled·g, g² = `g2` (C, M), and normal equations `weighed_normal`
    (divided by g², `weighed`), with `spread` what the other locations add (`pool_information`; None in
    "per_location" mode); None when `g2` is None (the shape is flat: then the inverse of the information is
    that covariance)."""
    if g2 is None:
        return None
    S_u, W = unweighted_information(weighed_normal, g2, visible)
    if spread is not None:
        S_u, W = S_u + spread[0], W + spread[1]
    return sandwich_covariance(S_u, W)
