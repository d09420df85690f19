"""The board-centre (detection) error of a joint adjustment's hand-eye chain, with its σ and 95 % interval.

In the joint adjustment (`vantage.core.joint_adjustment`) every view's pose is the chain's, so the camera's
board centre and the robot's differ only by the robot's correction of its reported flange pose: per stop i,
with c the board centre (board frame, mm) and F̃_i = Rod(ω_i)·R_i, t_i + δt_i the corrected pose,

- eye-to-hand: e_i = F̃_i·X·c − F_i·X·c (X = flange_from_board; robot base frame, mm) — the paper's error
  base_from_cam·cam_from_board_i·c − base_from_flange_i·flange_from_board·c with cam_from_board_i the chain's;
- eye-in-hand: e_i = R(F_i)·(F̃_i⁻¹·Z·c − F_i⁻¹·Z·c) (Z = base_from_board; the flange-frame error turned into
  the base frame, as `vantage.core.handeye` reports it).

The overall error is mean ‖e_i‖ (mm). Its uncertainty comes from the adjustment's covariance (s²(JᵀJ)⁻¹ with the
residuals' own scale) of the corrections of the location's stops and of the board's transform: a mean of
norms is not linear where the corrections are no larger than their σ (its first-order σ would say nothing of
the bias of ‖·‖), so draws of those parameters from their joint Gaussian are pushed through the formula above:
σ is the draws' standard deviation and the interval their 2.5–97.5 % percentiles. The truth the interval is
checked against (bench/coverage_joint.py) is the same formula at the true flange poses and board transform:
the error a perfect camera would see, the robot's own error at the board centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.joint_adjustment import F64, JointResult, LocationData, Mat4, invert_rigid, perturbed
from vantage.errors import InvalidInputError

#: Draws of the Monte-Carlo interval; a fixed seed keeps a report reproducible.
DRAWS = 4000
SEED = 20261223


def chain_errors(mount: str, reported: F64, corrected: F64, board_pose: Mat4 | F64, centre_board_mm: F64) -> F64:
    """(…, n, 3) board-centre errors, robot base frame, mm (module docstring). `reported` (n, 4, 4) the reported
    base_from_flange, `corrected` (…, n, 4, 4) the corrected ones, `board_pose` (…, 4, 4) flange_from_board
    eye-to-hand or base_from_board eye-in-hand (a leading axis of draws broadcasts), `centre_board_mm` (3,)."""
    c = np.append(np.asarray(centre_board_mm, dtype=np.float64).reshape(3), 1.0)
    p = (np.asarray(board_pose, dtype=np.float64) @ c)[..., None, :, None]  # X·c or Z·c, (…, 1, 4, 1)
    if mount == "eye_in_hand":
        e_flange = (invert_rigid(corrected) @ p - invert_rigid(reported) @ p)[..., :3, :]
        e_base: F64 = (reported[:, :3, :3] @ e_flange)[..., 0]
        return e_base
    e: F64 = (corrected @ p - reported @ p)[..., :3, 0]
    return e


@dataclass
class OverallError:
    """A location's board-centre errors (n, 3) mm (base frame), the overall error (mean ‖e‖ at the estimate) mm
    with its σ, 95 % interval (lo, hi) and median mm over `draws` draws of the covariance (module docstring). The
    estimate's mean ‖e‖ may sit below the interval: where a correction is no larger than its σ its norm at the
    estimate is smaller than the norms around it, and the interval, not the point, is what is checked."""

    errors_mm: F64
    overall_mm: float
    sd_mm: float
    interval_mm: tuple[float, float]
    median_mm: float
    draws: int

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready σ and interval (the errors themselves are the handeye dict's per-stop rows)."""
        return {"overall_mm": self.overall_mm, "sd_mm": self.sd_mm, "interval_95_mm": list(self.interval_mm),
                "median_mm": self.median_mm, "draws": self.draws,
                "method": "draws of the robot's flange corrections and the board transform from the joint "
                          "covariance, pushed through mean ‖e‖: σ their spread, the interval their 2.5–97.5 %"}


def _corrections(result: JointResult, location: LocationData) -> tuple[F64, NDArray[np.int64], F64, Mat4]:
    """(reported base_from_flange (n, 4, 4) mm, the stops' indices into the corrections, their corrections
    (n, 6), the board transform (4, 4) mm) of `location`; raises InvalidInputError without corrections."""
    if result.robot_correction is None or result.flange_from_board is None or location.base_from_flange is None:
        raise InvalidInputError(f"location {location.label}: the joint adjustment corrected no flange pose, so its "
                                "board-centre error is zero by construction (give the robot's repeatability)")
    F = np.asarray(location.base_from_flange, dtype=np.float64)
    missing = [s for s in location.stops if s not in result.robot_stops]
    if missing or len(F) != len(location.stops):
        raise InvalidInputError(f"location {location.label}: {len(location.stops)} stops with {len(F)} flange "
                                f"poses; stops without a correction: {missing[:5]}")
    index = np.array([result.robot_stops.index(s) for s in location.stops], dtype=np.int64)
    return F, index, result.robot_correction[index], np.asarray(result.flange_from_board, dtype=np.float64)


def location_errors(result: JointResult, location: LocationData, centre_board_mm: F64) -> F64:
    """(n, 3) board-centre errors (base frame, mm; module docstring) of `location` (its stops and reported
    base_from_flange (n, 4, 4) mm) at the board point `centre_board_mm` (3,) board frame. Raises
    InvalidInputError when the result has no flange corrections (no robot prior: the error is then zero by
    construction)."""
    F, _, p_hat, X = _corrections(result, location)
    return chain_errors(result.mount, F, perturbed(F, p_hat), X, centre_board_mm)


def overall_error(result: JointResult, location: LocationData, centre_board_mm: F64,
                  draws: int = DRAWS, seed: int = SEED) -> OverallError:
    """The overall error of `location` of `result` (its stops and flange poses, as `location_errors`) at the
    board point `centre_board_mm` (3,) board frame, with σ and interval (module docstring). Raises
    InvalidInputError as `location_errors` does, and when the result has no covariance (σ then unknown)."""
    F, index, p_hat, X = _corrections(result, location)
    if result.covariance is None or result.source != "joint":
        raise InvalidInputError(f"location {location.label}: the overall error's σ needs the joint adjustment's "
                                f"covariance; this result is {result.source!r} without one")
    e = chain_errors(result.mount, F, perturbed(F, p_hat), X, centre_board_mm)
    robot = result.slices["robot"]
    cols = [robot.start + 6 * int(i) + a for i in index for a in range(6)]
    board_cols = result.slices.get("flange_from_board")
    if board_cols is not None:
        cols += list(range(board_cols.start, board_cols.stop))
    cov = result.covariance[np.ix_(cols, cols)]
    w, V = np.linalg.eigh((cov + cov.T) / 2)
    z = np.random.default_rng(seed).standard_normal((draws, len(cols)))
    d = (z * np.sqrt(np.clip(w, 0.0, None))) @ V.T  # (draws, len(cols)) ~ N(0, cov)
    n = len(index)
    p = p_hat[None] + d[:, :6 * n].reshape(draws, n, 6)
    corrected = perturbed(np.broadcast_to(F, (draws, n, 4, 4)), p).reshape(draws, n, 4, 4)
    Xd = perturbed(np.broadcast_to(X, (draws, 4, 4)), d[:, 6 * n:]) if board_cols is not None \
        else np.broadcast_to(X, (draws, 4, 4))
    overall = np.linalg.norm(chain_errors(result.mount, F, corrected, Xd, centre_board_mm), axis=-1).mean(axis=-1)
    lo, med, hi = np.percentile(overall, [2.5, 50.0, 97.5])
    return OverallError(e, float(np.linalg.norm(e, axis=1).mean()), float(np.std(overall, ddof=1)),
                        (float(lo), float(hi)), float(med), draws)
