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

With tracker readings in the adjustment (`vantage.core.joint_tracker`), `registration_error` is the paper's
detection error against the tracker in the same chain — the predicted SMR reading minus the one read, tracker
frame mm — with its σ and interval drawn the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.joint_adjustment import F64, JointResult, LocationData, Mat4, invert_rigid, perturbed
from vantage.core.joint_tracker import TrackerData, perturbed_transform, smr_points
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


def registration_error(result: JointResult, data: TrackerData, draws: int = DRAWS, seed: int = SEED) -> OverallError:
    """The tracker registration error of a joint adjustment with tracker readings `data` (its stops, reported
    base_from_flange and readings, `vantage.core.joint_tracker`): per reading e = tracker_from_base · F̃ ·
    flange_from_board · s − p (tracker frame, mm), the overall error mean ‖e‖ with its σ, 95 % interval and median
    from draws of tracker_from_base, the SMR point, flange_from_board and the readings' flange corrections from the
    joint covariance (as `overall_error`). Raises InvalidInputError when the tracker block is not the joint's or the
    adjustment has no covariance."""
    tr = result.tracker
    if tr is None or tr.source != "joint" or tr.tracker_from_base is None or tr.smr_board_mm is None \
            or result.covariance is None or result.flange_from_board is None:
        raise InvalidInputError("the registration error's σ needs the joint adjustment's tracker block and "
                                f"covariance; the tracker's numbers are {'absent' if tr is None else tr.source!r}")
    F = np.asarray(data.base_from_flange, dtype=np.float64)
    n = len(F)
    index = np.array([result.robot_stops.index(s) if s in result.robot_stops else -1 for s in data.stops])
    has = np.flatnonzero(index >= 0) if result.robot_correction is not None else np.zeros(0, dtype=np.int64)
    p_hat = np.zeros((n, 6))
    if result.robot_correction is not None:
        p_hat[has] = result.robot_correction[index[has]]
    sl = result.slices
    cols = list(range(sl["tracker_from_base"].start, sl["tracker_from_base"].stop)) \
        + list(range(sl["smr"].start, sl["smr"].stop))
    board = sl.get("flange_from_board")
    if board is not None:
        cols += list(range(board.start, board.stop))
    robot = sl.get("robot")
    if robot is not None:
        cols += [robot.start + 6 * int(index[i]) + a for i in has for a in range(6)]
    cov = result.covariance[np.ix_(cols, cols)]
    w, V = np.linalg.eigh((cov + cov.T) / 2)
    d = (np.random.default_rng(seed).standard_normal((draws, len(cols))) * np.sqrt(np.clip(w, 0.0, None))) @ V.T
    T = perturbed_transform(tr.tracker_from_base, d[:, :6])
    s = tr.smr_board_mm + d[:, 6:9]
    at = 9
    X = np.broadcast_to(np.asarray(result.flange_from_board, dtype=np.float64), (draws, 4, 4))
    if board is not None:
        X, at = perturbed_transform(result.flange_from_board, d[:, at:at + 6]), at + 6
    p = np.broadcast_to(p_hat, (draws, n, 6)).copy()
    if robot is not None and len(has):
        p[:, has] += d[:, at:].reshape(draws, len(has), 6)
    Fd = perturbed(np.broadcast_to(F, (draws, n, 4, 4)), p).reshape(draws, n, 4, 4)
    overall = np.linalg.norm(smr_points(T, Fd, X, s) - data.points_mm, axis=-1).mean(axis=-1)
    e = smr_points(tr.tracker_from_base, perturbed(F, p_hat), result.flange_from_board, tr.smr_board_mm) \
        - data.points_mm
    lo, med, hi = np.percentile(overall, [2.5, 50.0, 97.5])
    return OverallError(e, float(np.linalg.norm(e, axis=1).mean()), float(np.std(overall, ddof=1)),
                        (float(lo), float(hi)), float(med), draws)
