"""How well a set of stops determines a hand-eye solution (`vantage.core.handeye`'s module docstring, "Diagnostics").

Every function here reads a solution and the stops it came from; none changes the solution. Frames and units as
`vantage.core.handeye`: robot base, flange, board and OpenCV camera frames, mm; angles deg. The transforms are
those of the dual (eye-to-hand) form: ``F`` (n, 4, 4) base_from_flange_i, ``C`` (n, 4, 4) cam_from_board_i,
``B`` base_from_cam, ``X`` flange_from_board.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.handeye_refine import Mat4, resolve_subsets
from vantage.core.handeye_refine import RefinementProblem as _Problem
from vantage.core.handeye_solvers import SolverResult, centre_errors, closed_form, rotation_angle_deg

#: Relative flange rotations below this (deg) leave hand-eye poorly observable.
MIN_DIVERSITY_DEG = 30.0
#: Relative rotation axes all within this angle (deg) of each other: the rotations share one axis.
MIN_AXIS_SPREAD_DEG = 10.0
#: Column-scaled Jacobian condition numbers above this mean some combination of the 12 parameters is
#: barely constrained by the data.
MAX_CONDITION = 1e4
#: Split-half cross-validation needs this many stops (two halves of 4).
MIN_SPLIT_STOPS = 8


def rotation_diversity(R: NDArray[np.float64]) -> tuple[float, float | None]:
    """(largest relative rotation angle, deg; largest angle between relative-rotation axes of the pairs
    that turn more than 2°, deg, sign-free, or None) over the (n, 3, 3) flange rotations."""
    i, j = np.triu_indices(len(R), 1)
    if i.size == 0:
        return 0.0, None
    rel = np.swapaxes(R[i], 1, 2) @ R[j]
    angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], axis=1)
    turning = (np.degrees(angle) > 2.0) & (angle < np.pi - 1e-3)  # near 180° the skew part loses the axis
    spread = None
    if np.count_nonzero(turning) >= 2:
        A = axis[turning] / np.linalg.norm(axis[turning], axis=1, keepdims=True)
        # the smallest |cos| of every pair, then clipped: clipping is monotone, so this is the smallest clipped
        # |cos| without a clipped copy of the (pairs × pairs) matrix
        cos = np.einsum("ik,jk->ij", A, A)
        spread = math.degrees(math.acos(float(np.clip(np.abs(cos, out=cos).min(), 0.0, 1.0))))
    return float(np.degrees(angle.max())), spread


def pairwise_spread(transforms: list[Mat4]) -> tuple[float, float]:
    """(largest pairwise rotation angle, deg; largest pairwise translation distance, mm) of (4, 4) mm transforms."""
    deg = mm = 0.0
    for a, b in itertools.combinations(transforms, 2):
        deg = max(deg, rotation_angle_deg(a[:3, :3], b[:3, :3]))
        mm = max(mm, float(np.linalg.norm(a[:3, 3] - b[:3, 3])))
    return deg, mm


def jacobian_condition(J: NDArray[np.float64]) -> float:
    """Condition number of the (m, 12) refinement Jacobian with its columns scaled to unit norm (inf when singular)."""
    col = np.linalg.norm(J, axis=0)
    Jn = J / np.where(col > 0, col, 1.0)
    ev = np.linalg.eigvalsh(np.einsum("ij,ik->jk", Jn, Jn))  # squared singular values: 12×12, no SVD of (m, 12)
    return float(math.sqrt(ev[-1] / ev[0])) if ev[0] > 0 else math.inf


def order_spread(F: NDArray[np.float64], C: NDArray[np.float64], centre: NDArray[np.float64], start: str,
                 start_B: Mat4, shuffles: int, seed: int) -> tuple[float | None, float | None]:
    """(deg, mm) largest change of the `start` solver's base_from_cam (`start_B`, (4, 4) mm) when it is re-run on
    the stops in `shuffles` seeded random orders; (None, None) for no shuffles. `centre` (3,) board frame, mm."""
    if shuffles <= 0:
        return None, None
    rng = np.random.default_rng(seed)
    o_deg = o_mm = 0.0
    for _ in range(shuffles):
        order = rng.permutation(len(F))
        # The refinement's cost is a sum over stops (order-free); the closed-form start is what an order
        # changes, as users of OpenCV's solvers see it.
        redo = closed_form(F[order], C[order], centre, (start,))[start]
        if not redo.ok or redo.base_from_cam is None:
            continue
        o_deg = max(o_deg, rotation_angle_deg(redo.base_from_cam[:3, :3], start_B[:3, :3]))
        o_mm = max(o_mm, float(np.linalg.norm(redo.base_from_cam[:3, 3] - start_B[:3, 3])))
    return o_deg, o_mm


def diagnostic_warnings(found: dict[str, SolverResult], start: str, diversity_deg: float,
                        axis_spread_deg: float | None, condition: float, n_stops: int) -> list[str]:
    """The warnings the solvers' outcomes (`found`, refinement started from `start`), the rotation diversity
    and axis spread (deg), the Jacobian's `condition` and the number of stops call for, in that order."""
    warnings: list[str] = []
    failed = [s.name for s in found.values() if not s.ok]
    outliers = [s.name for s in found.values() if s.outlier]
    if failed:
        warnings.append(f"solver(s) {', '.join(failed)} failed; the refinement starts from {start}")
    if outliers:
        warnings.append(f"solver(s) {', '.join(outliers)} gave implausible results (left out of the spread)")
    if diversity_deg < MIN_DIVERSITY_DEG:
        warnings.append(f"rotation diversity {diversity_deg:.3g}° < {MIN_DIVERSITY_DEG:g}°: the flange barely turns "
                        "between stops, and hand-eye calibration is unobservable from pure translations; turn the "
                        "flange by 30° or more about at least two different axes")
    elif axis_spread_deg is not None and axis_spread_deg < MIN_AXIS_SPREAD_DEG:
        warnings.append(f"the relative rotations all turn about nearly one axis (spread {axis_spread_deg:.3g}°); the "
                        "translation along it is poorly determined: turn about a second axis too")
    if condition > MAX_CONDITION:
        warnings.append(f"the refinement's Jacobian is ill-conditioned ({condition:.3g} > {MAX_CONDITION:g}): some "
                        "combination of the camera and board placement is barely constrained by these stops")
    if n_stops < 6:
        warnings.append(f"only {n_stops} stops: the leave-one-out error and the spreads rest on few samples")
    return warnings


def split_half(problem: _Problem, x: NDArray[np.float64], base_from_flange: NDArray[np.float64],
               cam_from_board: NDArray[np.float64], centre: NDArray[np.float64], mount: str,
               sd_translation_mm: NDArray[np.float64] | None, sd_rotation_deg: float | None) -> dict[str, Any] | None:
    """Fit the even and the odd stops (capture order) separately (warm-started from the full solution `x`, by
    robust Gauss–Newton to the stationary point the refinement finds: `handeye_refine.resolve_subsets`),
    predict each half's board centres with the other half's fit, and compare the two fits' camera transforms
    with what the jackknife σ predicts for their difference (each half-fit has about √2 × the full set's σ,
    their difference 2 ×: the norm of 2·σ_t, mm, and 2·σ_rot, deg). Frames and units as `solve_hand_eye`."""
    n = len(base_from_flange)
    if n < MIN_SPLIT_STOPS:
        return None
    halves = [np.arange(n) % 2 == 0, np.arange(n) % 2 == 1]
    fits = []
    for x_half in resolve_subsets(problem, np.array([x, x]), np.array(halves), x):
        if not np.all(np.isfinite(x_half)):
            return None
        fits.append(problem.transforms(x_half))
    predicted = []
    for (B, X), other in zip(fits, halves[::-1], strict=True):
        e = centre_errors(B, X, problem.F[other], cam_from_board[other], centre)
        predicted.append(float(np.mean(np.linalg.norm(e, axis=1))))
    (Ba, _), (Bb, _) = fits
    return {"difference_mm": float(np.linalg.norm(Ba[:3, 3] - Bb[:3, 3])),
            "difference_deg": rotation_angle_deg(Ba[:3, :3], Bb[:3, :3]),
            "predicted_difference_mm": None if sd_translation_mm is None else float(
                2 * np.linalg.norm(sd_translation_mm)),
            "predicted_difference_deg": None if sd_rotation_deg is None else 2 * sd_rotation_deg,
            "cross_prediction_mm": float(np.mean(predicted)),
            "method": "fit the even stops and the odd stops apart; each half predicts the other's board centres"}
