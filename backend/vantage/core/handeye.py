"""Hand-eye calibration, eye-to-hand or eye-in-hand: the camera's mount from the robot's own poses.

Mounts (`MOUNTS`): **eye_to_hand** — the camera stands still, the board rides on the flange; the unknowns
are ``base_from_cam`` and ``flange_from_board``. **eye_in_hand** — the camera rides on the flange, the board
stands still; the unknowns are ``flange_from_cam`` and ``base_from_board``, linked by
``base_from_flange_i · flange_from_cam · cam_from_board_i = base_from_board``. That is the eye-to-hand
equation below with flange_from_base_i = inv(base_from_flange_i) in place of base_from_flange_i (the dual
problem), so both mounts run the same solvers, refinement and leave-one-out; the eye-in-hand board-centre
errors are turned back into the robot base frame (e_base = R(base_from_flange_i) · e_flange), so both
report in the base frame. The eye-to-hand description follows.

Frames (mm): robot base, flange (tool0), board (OpenCV object points), camera (OpenCV). Per stop i the
robot reports ``base_from_flange_i`` and the camera sees ``cam_from_board_i``; the unknowns are the
fixed ``base_from_cam`` (where the camera is) and ``flange_from_board`` (where the board sits on the
flange), linked by

    base_from_cam · cam_from_board_i = base_from_flange_i · flange_from_board        (AX = ZB)

Solution, in order:

1. Every closed-form solver OpenCV has (`vantage.core.handeye_solvers`): ``calibrateRobotWorldHandEye``
   (Shah, Li) on the inverted chain board_from_cam_i · cam_from_base = board_from_flange · flange_from_base_i, and
   ``calibrateHandEye`` (Tsai, Park, Horaud, Andreff, Daniilidis) on the eye-to-hand inversion
   (gripper poses flange_from_base_i, target poses cam_from_board_i → base_from_cam; flange_from_board
   is then the rotation-averaged flange_from_base_i · base_from_cam · cam_from_board_i). A solver that
   raises or returns a non-finite or improper rotation is reported as failed, with the reason; one
   whose board-centre error exceeds `OUTLIER_FACTOR` × the best one's + 1 mm is an outlier.
2. One nonlinear refinement (`vantage.core.handeye_refine`) of both transforms (12 parameters: a
   rotation perturbation and a translation of each) over the reprojection error of every corner of every stop — the
   robust ``soft_l1`` loss with a scale of `F_SCALE_PX` px, intrinsics fixed, minimised by robust Gauss–Newton to
   its stationary point (`handeye_refine.refine_all`; scipy's ``least_squares`` where that does not converge) —
   started from the closed-form result with the smallest board-centre error. Without detected
   corners (an imported calibration, the CLI), the corners are the board's object points projected
   through the camera's own per-stop pose, so the cost is the pose misfit measured in pixels. A partial
   view (ChArUco, or a board cut by the image border) enters with the corners it saw, by id: the
   unseen ones are NaN rows and add no residual.

Detection error in the robot base frame, per stop: the board centre c (mean of p1…p4, board frame)
seen by the camera, base_from_cam · cam_from_board_i · c, minus where the robot puts it,
base_from_flange_i · flange_from_board · c. Ex, Ey, Ez = mean |e| per base axis, overall = mean ‖e‖,
RMS = √(mean ‖e‖²), max. Leave-one-stop-out: the refinement re-solved without the stop's residuals —
`loo="exact"` (the default) to convergence, by robust Gauss–Newton from the one-step estimate, every stop's
re-solve stepping together (`handeye_refine.loo_exact`, `vantage.core.handeye_replicates`; the tests compare
it with scipy's full re-solves), or `loo="one_step"` by
that one Gauss–Newton step from the full solution (exact to first order) — then the stop predicted;
`loo_overall_mm` is the mean of those ‖e‖. The spread of the leave-one-out solutions is the jackknife standard deviation
of base_from_cam (rotation deg, translation mm), which — unlike the pixel covariance — holds when the
robot's errors, correlated over all corners of a stop, dominate.

The refinement is the maximum-likelihood solution when the camera's corner noise dominates the
robot's; where the robot's repeatability dominates, the reprojection optimum is not the base-frame
optimum and the reported error exceeds what the noise alone implies (simulated, 30 stops: +20 % at
0.03 mm / 0.005° robot noise and 0.05 px corners, +48 % with noiseless corners; within 5 % at the
default 0.01 mm / 0.002° and 0.05 px).

Diagnostics: the solvers' spread (largest pairwise rotation angle, deg, and translation distance, mm,
of base_from_cam among healthy solvers), the order spread (the closed-form start solver re-run with
the stops shuffled, largest change of its base_from_cam, mm and deg — the refined result does not
depend on the order, its cost being a sum over the stops), the rotation diversity (largest angle of
the relative rotation between two stops' flange orientations, deg; below `MIN_DIVERSITY_DEG` the
problem is poorly observable — pure translations leave the rotation about their direction free —
and a warning says so) with the spread of the relative rotation axes, and the condition number of
the refinement's Jacobian (columns scaled to unit norm); they, and the split-half cross-validation, are
`vantage.core.handeye_diagnostics`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.handeye_diagnostics import MAX_CONDITION as MAX_CONDITION  # re-exported, as the names below
from vantage.core.handeye_diagnostics import MIN_AXIS_SPREAD_DEG as MIN_AXIS_SPREAD_DEG
from vantage.core.handeye_diagnostics import MIN_DIVERSITY_DEG as MIN_DIVERSITY_DEG
from vantage.core.handeye_diagnostics import MIN_SPLIT_STOPS as MIN_SPLIT_STOPS
from vantage.core.handeye_diagnostics import (
    diagnostic_warnings,
    jacobian_condition,
    order_spread,
    pairwise_spread,
    rotation_diversity,
)
from vantage.core.handeye_diagnostics import split_half as split_half
from vantage.core.handeye_refine import F_SCALE_PX as F_SCALE_PX  # re-exported: part of this module's API
from vantage.core.handeye_refine import Mat4, invert, project_corners
from vantage.core.handeye_refine import RefinementFailure as _Failed
from vantage.core.handeye_refine import RefinementProblem as _Problem
from vantage.core.handeye_refine import loo_exact as _loo_exact
from vantage.core.handeye_refine import loo_one_step as _loo_one_step
from vantage.core.handeye_refine import project_points as project_points
from vantage.core.handeye_refine import refine_all as _refine
from vantage.core.handeye_refine import rigid as rigid  # re-exported
from vantage.core.handeye_refine import robust_weights as _robust_weights
from vantage.core.handeye_solvers import OUTLIER_FACTOR as OUTLIER_FACTOR  # re-exported, as the names below
from vantage.core.handeye_solvers import SOLVERS as SOLVERS
from vantage.core.handeye_solvers import SolverResult as SolverResult
from vantage.core.handeye_solvers import _average_flange_from_board as _average_flange_from_board
from vantage.core.handeye_solvers import centre_errors as centre_errors
from vantage.core.handeye_solvers import closed_form as closed_form
from vantage.core.handeye_solvers import rotation_angle_deg as rotation_angle_deg
from vantage.core.observations import MIN_POSE_CORNERS
from vantage.core.registration import ErrorStats
from vantage.core.rotation import rotation_log
from vantage.errors import InvalidInputError

Mount = Literal["eye_to_hand", "eye_in_hand"]
MOUNTS: tuple[str, ...] = ("eye_to_hand", "eye_in_hand")
#: mount → (name of the camera's transform, name of the board's transform), target frame first.
FRAMES: dict[str, tuple[str, str]] = {"eye_to_hand": ("base_from_cam", "flange_from_board"),
                                      "eye_in_hand": ("flange_from_cam", "base_from_board")}


def check_mount(mount: str) -> str:
    """`mount` if it is one of `MOUNTS`; else `InvalidInputError` naming the choices."""
    if mount not in MOUNTS:
        raise InvalidInputError(f"robot.mount {mount!r} is not one of {', '.join(MOUNTS)} (eye_to_hand: the camera "
                                "stands still and the board rides on the flange; eye_in_hand: the camera rides on the "
                                "flange)")
    return mount


MIN_STOPS = 3
DEFAULT_SHUFFLES = 2


@dataclass(frozen=True)
class HandEyeResult(ErrorStats):
    """The refined hand-eye calibration of one camera location and its diagnostics (module docstring).

    `cam_pose`, `board_pose` (4, 4), mm: base_from_cam and flange_from_board (eye_to_hand), or
    flange_from_cam and base_from_board (eye_in_hand) — `FRAMES[mount]` names them. `errors_mm` (n, 3):
    per stop, camera-predicted minus robot-predicted board centre, base frame, mm. `loo_errors_mm` (n,):
    ‖e‖ of each stop under the solution without it (None for fewer than `MIN_STOPS` + 1 stops).
    `sd_rotation_deg`, `sd_translation_mm` (3,): jackknife standard deviation of the camera's transform
    (rotation deg, translation mm in its target frame; None without LOO). The solvers' entries and the
    diagnostics are those of the dual (eye-to-hand) form; their camera transform is `cam_pose`'s.
    """

    stops: tuple[str, ...]
    cam_pose: Mat4
    board_pose: Mat4
    method: str
    start: str
    solvers: dict[str, SolverResult]
    errors_mm: NDArray[np.float64]
    loo_errors_mm: NDArray[np.float64] | None
    reprojection_rms_px: float
    jacobian_condition: float
    sd_rotation_deg: float | None
    sd_translation_mm: NDArray[np.float64] | None
    solver_spread_deg: float | None
    solver_spread_mm: float | None
    order_spread_deg: float | None
    order_spread_mm: float | None
    rotation_diversity_deg: float
    rotation_axis_spread_deg: float | None
    corners_source: str
    warnings: tuple[str, ...] = field(default_factory=tuple)
    mount: str = "eye_to_hand"
    #: the camera's transform re-solved without each stop (n × (4, 4) mm), None without leave-one-out
    loo_cam_poses: tuple[Mat4, ...] | None = None
    #: split-half cross-validation (`split_half`), None below `MIN_SPLIT_STOPS` stops
    split_half: dict[str, Any] | None = None

    def _named(self, name: str) -> Mat4:
        cam, board = FRAMES[self.mount]
        if name not in (cam, board):
            raise AttributeError(f"a {self.mount} result has {cam} and {board}, not {name}")
        return self.cam_pose if name == cam else self.board_pose

    @property
    def base_from_cam(self) -> Mat4:
        """eye_to_hand: the camera in the robot base frame (4, 4), mm."""
        return self._named("base_from_cam")

    @property
    def flange_from_board(self) -> Mat4:
        """eye_to_hand: the board in the flange frame (4, 4), mm."""
        return self._named("flange_from_board")

    @property
    def flange_from_cam(self) -> Mat4:
        """eye_in_hand: the camera in the flange frame (4, 4), mm."""
        return self._named("flange_from_cam")

    @property
    def base_from_board(self) -> Mat4:
        """eye_in_hand: the board in the robot base frame (4, 4), mm."""
        return self._named("base_from_board")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: 4×4 matrices in mm under their frame names (`FRAMES[mount]`; `camera_transform` and
        `board_transform` say which), angles deg, per-stop errors, solvers with status."""
        cam_key, board_key = FRAMES[self.mount]
        solvers: dict[str, Any] = {}
        for name, s in self.solvers.items():
            # every key always present (None for a failed solver): readers never have to guess
            entry: dict[str, Any] = {"ok": s.ok, "reason": s.reason, "outlier": s.outlier, cam_key: None,
                                     board_key: None, "overall_mm": None, "rotation_to_refined_deg": None,
                                     "translation_to_refined_mm": None}
            if s.ok and s.base_from_cam is not None and s.flange_from_board is not None:
                entry.update({
                    cam_key: s.base_from_cam.tolist(), board_key: s.flange_from_board.tolist(),
                    "overall_mm": s.overall_mm,
                    "rotation_to_refined_deg": rotation_angle_deg(s.base_from_cam[:3, :3], self.cam_pose[:3, :3]),
                    "translation_to_refined_mm": float(np.linalg.norm(s.base_from_cam[:3, 3] - self.cam_pose[:3, 3])),
                })
            solvers[name] = entry
        per_stop = [
            {"stop": s, "ex_mm": float(e[0]), "ey_mm": float(e[1]), "ez_mm": float(e[2]),
             "norm_mm": float(np.linalg.norm(e)),
             "loo_mm": None if self.loo_errors_mm is None else float(self.loo_errors_mm[i])}
            for i, (s, e) in enumerate(zip(self.stops, self.errors_mm, strict=True))
        ]
        safe: dict[str, Any] = json_safe({
            "mount": self.mount, "camera_transform": cam_key, "board_transform": board_key,
            cam_key: self.cam_pose.tolist(), board_key: self.board_pose.tolist(),
            "method": self.method, "start": self.start, "solvers": solvers, "n_stops": len(self.stops),
            "ex_mm": self.ex_mm, "ey_mm": self.ey_mm, "ez_mm": self.ez_mm, "overall_mm": self.overall_mm,
            "rms_mm": self.rms_mm, "max_mm": self.max_mm, "loo_overall_mm": self.loo_overall_mm,
            f"{cam_key}_sd": None if self.sd_translation_mm is None else {
                "rotation_deg": self.sd_rotation_deg, "translation_mm": self.sd_translation_mm.tolist(),
                "method": "jackknife over the leave-one-stop-out solutions"},
            "reprojection_rms_px": self.reprojection_rms_px, "jacobian_condition": self.jacobian_condition,
            "solver_spread_deg": self.solver_spread_deg, "solver_spread_mm": self.solver_spread_mm,
            "order_spread_deg": self.order_spread_deg, "order_spread_mm": self.order_spread_mm,
            "rotation_diversity_deg": self.rotation_diversity_deg,
            "rotation_axis_spread_deg": self.rotation_axis_spread_deg,
            "corners": self.corners_source, "per_stop": per_stop, "warnings": list(self.warnings),
            "split_half": self.split_half,
        })
        return safe


def json_safe(value: object) -> Any:
    """`value` with every non-finite float (an infinite condition number, say) replaced by None: JSON has none."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def _as_stack(name: str, T: ArrayLike, n: int | None = None) -> NDArray[np.float64]:
    a = np.asarray(T, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (4, 4) or (n is not None and len(a) != n):
        raise InvalidInputError(f"{name} must be ({n or 'n'}, 4, 4) transforms, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(a), axis=(1, 2)))[0])
        raise InvalidInputError(f"{name}: transform {bad} contains NaN or inf")
    R = a[:, :3, :3]
    off = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
    bad_rows = np.flatnonzero((off > 1e-5) | (np.abs(np.linalg.det(R) - 1.0) > 1e-5))
    if bad_rows.size:
        raise InvalidInputError(f"{name}: transform {int(bad_rows[0])} has no proper rotation (RRᵀ ≠ I or det ≠ 1)")
    return a


def _base_frame(errors: NDArray[np.float64], base_from_flange: NDArray[np.float64], mount: str) -> NDArray[
        np.float64]:
    """(n, 3) board-centre errors in the robot base frame: eye-in-hand's dual form measures them in the
    flange frame of each stop, turned here by R(base_from_flange_i); eye-to-hand's already are."""
    if mount == "eye_to_hand":
        return errors
    out: NDArray[np.float64] = np.einsum("nij,nj->ni", base_from_flange[:, :3, :3], errors)
    return out


def _solve_once(F: NDArray[np.float64], C: NDArray[np.float64], observed: NDArray[np.float64], P: NDArray[np.float64],
                K: NDArray[np.float64], dist: NDArray[np.float64], centre: NDArray[np.float64],
                solvers: tuple[str, ...]) -> tuple[dict[str, SolverResult], str, _Problem, Any]:
    found = closed_form(F, C, centre, solvers)
    healthy = [s for s in found.values() if s.ok and not s.outlier]
    if not healthy:
        reasons = "; ".join(f"{s.name}: {s.reason}" for s in found.values())
        raise InvalidInputError(f"every hand-eye solver failed ({reasons})")
    best = min(healthy, key=lambda s: math.inf if s.overall_mm is None else s.overall_mm)
    assert best.base_from_cam is not None and best.flange_from_board is not None  # an ok solver's result
    problem = _Problem(F, P, observed, K, dist, best.base_from_cam, best.flange_from_board)
    try:
        res = _refine(problem)
    except (ValueError, np.linalg.LinAlgError) as exc:  # e.g. a corner behind the camera at the start
        res = _Failed(f"{type(exc).__name__}: {exc}")
    return found, best.name, problem, res


def solve_hand_eye(
    stops: list[str] | tuple[str, ...],
    base_from_flange: ArrayLike,
    cam_from_board: ArrayLike,
    object_points_mm: ArrayLike,
    K: ArrayLike,
    dist: ArrayLike,
    centre_board_mm: ArrayLike,
    image_points_px: ArrayLike | None = None,
    *,
    solvers: tuple[str, ...] = tuple(SOLVERS),
    shuffles: int = DEFAULT_SHUFFLES,
    loo: Literal["one_step", "exact"] = "exact",
    seed: int = 0,
    mount: str = "eye_to_hand",
) -> HandEyeResult:
    """Hand-eye calibration of one camera, eye-to-hand or eye-in-hand (`mount`, module docstring).

    `stops` (n,) ids; `base_from_flange` (n, 4, 4) the robot's flange poses, base frame, mm (as the
    controller reports them, for either mount);
    `cam_from_board` (n, 4, 4) the camera's board poses (OpenCV camera frame, mm); `object_points_mm`
    (N, 3) board frame; `K` (3, 3) px and `dist` (OpenCV order) the camera's intrinsics, held fixed;
    `centre_board_mm` (3,) the board point whose error is reported (the board centre);
    `image_points_px` (n, N, 2) detected corners in the object points' order (a corner a partial view does
    not see: a NaN row; at least `MIN_POSE_CORNERS` per view), or None to use the poses' own projections.
    `shuffles` re-runs with the stops in seeded random orders (0: none).
    Raises `InvalidInputError` for fewer than `MIN_STOPS` stops, mismatched shapes, NaN or improper
    rotations, or when every solver fails.
    """
    names = _stop_names(stops)
    n = len(names)
    check_mount(mount)
    F_robot = _as_stack("base_from_flange", base_from_flange, n)
    # the dual problem: eye-in-hand's flange_from_base_i plays eye-to-hand's base_from_flange_i
    F = F_robot if mount == "eye_to_hand" else invert(F_robot)
    C = _as_stack("cam_from_board", cam_from_board, n)
    P = np.asarray(object_points_mm, dtype=np.float64).reshape(-1, 3)
    Km = np.asarray(K, dtype=np.float64).reshape(3, 3)
    d = np.asarray(dist, dtype=np.float64).ravel()
    centre = np.asarray(centre_board_mm, dtype=np.float64).reshape(3)
    unknown = [s for s in solvers if s not in SOLVERS]
    if unknown:
        raise InvalidInputError(f"unknown hand-eye solver(s) {unknown}; known: {', '.join(SOLVERS)}")
    observed, source = _observed_corners(names, C, P, Km, d, image_points_px)

    found, start, problem, res = _solve_once(F, C, observed, P, Km, d, centre, solvers)
    warnings: list[str] = []
    refined = bool(np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.jac)))
    x = res.x if refined else np.zeros(12)
    if not refined:
        warnings.append(f"the refinement failed ({res.message}); the {start} solution is reported")
    elif not res.success:
        warnings.append(f"the refinement stopped before converging ({res.message})")
    B, X = problem.transforms(x)
    r = problem.residuals(x)
    if not np.all(np.isfinite(r)):  # the start itself projects a corner behind the camera
        r = np.where(np.isfinite(r), r, 0.0)
    J = res.jac if refined else np.zeros((r.size, 12))
    condition = jacobian_condition(J)
    errors = _base_frame(centre_errors(B, X, F, C, centre), F_robot, mount)
    held_out = _leave_one_out(problem, x, J, r, B, F, C, centre, loo) if n > MIN_STOPS and refined else None
    loo_err, Bs, sd_rot, sd_t = held_out if held_out is not None else (None, [], None, None)

    healthy = [s.base_from_cam for s in found.values() if s.ok and not s.outlier and s.base_from_cam is not None]
    s_deg, s_mm = pairwise_spread(healthy) if len(healthy) >= 2 else (None, None)
    start_B = found[start].base_from_cam
    assert start_B is not None  # the start is a healthy solver
    o_deg, o_mm = order_spread(F, C, centre, start, start_B, shuffles, seed)
    diversity, axis_spread = rotation_diversity(F[:, :3, :3])
    warnings += diagnostic_warnings(found, start, diversity, axis_spread, condition, n)
    rms_px = float(np.sqrt(np.sum(r**2) / (2 * max(int(problem.seen.sum()), 1))))  # over the seen corners
    return HandEyeResult(
        stops=names, cam_pose=B, board_pose=X, mount=mount, method="refined" if refined else start, start=start,
        solvers=found, errors_mm=errors, loo_errors_mm=loo_err, reprojection_rms_px=rms_px,
        jacobian_condition=condition, sd_rotation_deg=sd_rot, sd_translation_mm=sd_t, solver_spread_deg=s_deg,
        solver_spread_mm=s_mm, order_spread_deg=o_deg, order_spread_mm=o_mm, rotation_diversity_deg=diversity,
        rotation_axis_spread_deg=axis_spread, corners_source=source, warnings=tuple(warnings),
        loo_cam_poses=None if loo_err is None else tuple(Bs),
        split_half=split_half(problem, x, F_robot, C, centre, mount, sd_t, sd_rot) if refined else None)


def _stop_names(stops: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """The stop ids as strings; `InvalidInputError` for fewer than `MIN_STOPS` or a repeated id."""
    names = tuple(str(s) for s in stops)
    if len(names) < MIN_STOPS:
        raise InvalidInputError(f"hand-eye calibration needs at least {MIN_STOPS} stops with a robot pose and a "
                                f"board pose, got {len(names)}")
    if len(set(names)) != len(names):
        raise InvalidInputError(f"stop ids must be unique, got {list(names)}")
    return names


def _observed_corners(names: tuple[str, ...], C: NDArray[np.float64], P: NDArray[np.float64],
                      K: NDArray[np.float64], dist: NDArray[np.float64],
                      image_points_px: ArrayLike | None) -> tuple[NDArray[np.float64], str]:
    """((n, N, 2) px corners the refinement fits, where they came from): `image_points_px` checked against the
    (N, 3) board-frame object points `P` (a NaN row per unseen corner), or, when None, `P` projected through
    each stop's cam_from_board `C` (n, 4, 4) mm with `K` (3, 3) px and `dist`. Raises `InvalidInputError` for a
    wrong shape, an inf, or a view with fewer than `MIN_POSE_CORNERS` corners."""
    n = len(names)
    if image_points_px is None:
        return project_corners(C, P, K, dist), "projected from the camera's board poses"
    observed = np.asarray(image_points_px, dtype=np.float64)
    if observed.shape != (n, len(P), 2):
        raise InvalidInputError(f"image points must be ({n}, {len(P)}, 2) px, got {observed.shape}")
    if np.isinf(observed).any():
        raise InvalidInputError("image points contain inf (an unseen corner is a NaN row)")
    seen = np.isfinite(observed).all(axis=-1).sum(axis=1)
    few = np.flatnonzero(seen < MIN_POSE_CORNERS)
    if few.size:
        raise InvalidInputError(f"stop {names[int(few[0])]}: {int(seen[few[0]])} corners seen, the hand-eye needs "
                                f"at least {MIN_POSE_CORNERS} per view")
    partial = int(np.count_nonzero(seen < len(P)))
    source = "detected" if not partial else (f"detected (observed corners by id: {partial} partial view"
                                             f"{'s' if partial > 1 else ''}, {int(seen.min())}–{len(P)} corners)")
    return observed, source


def _leave_one_out(problem: _Problem, x: NDArray[np.float64], J: NDArray[np.float64], r: NDArray[np.float64],
                   B: Mat4, F: NDArray[np.float64], C: NDArray[np.float64], centre: NDArray[np.float64],
                   loo: Literal["one_step", "exact"]) -> tuple[NDArray[np.float64], list[Mat4], float, NDArray[
                       np.float64]]:
    """Leave-one-stop-out from the refined parameters `x` (Jacobian `J`, residuals `r` px) of the dual problem:
    (per stop ‖e‖ mm of its board centre under the solution without it, those solutions' base_from_cam (4, 4) mm,
    jackknife σ of base_from_cam's rotation deg and (3,) translation mm). `B` (4, 4) mm the full solution's
    base_from_cam; `F`, `C` (n, 4, 4) mm, `centre` (3,) board frame mm as `solve_hand_eye`."""
    n = len(F)
    per_stop = len(problem.P) * 2
    weighted = problem.residuals(x) * _robust_weights(r)
    if loo == "exact":
        params = _loo_exact(problem, x, J, weighted, n, per_stop)
    else:
        params = _loo_one_step(problem, x, J, weighted, n, per_stop)
    loo_err = np.empty(n)
    Bs: list[Mat4] = []
    for i, p in enumerate(params):
        Bi, Xi = problem.transforms(p)
        Bs.append(Bi)
        loo_err[i] = float(np.linalg.norm(centre_errors(Bi, Xi, F[i:i + 1], C[i:i + 1], centre)[0]))
    # the log map, not cv2.Rodrigues: OpenCV's returns exactly zero for turns under 1e-5 rad, which most
    # leave-one-out turns are (23 of 30 on benchmark 15's data: the σ read 14 % low)
    rots = [rotation_log(Bi[:3, :3] @ B[:3, :3].T) for Bi in Bs]
    rv = np.array(rots)
    tv = np.array([Bi[:3, 3] for Bi in Bs])
    jack = (n - 1) / n
    sd_rot = math.degrees(math.sqrt(jack * float(np.sum((rv - rv.mean(axis=0)) ** 2))))
    sd_t = np.sqrt(jack * np.sum((tv - tv.mean(axis=0)) ** 2, axis=0))
    return loo_err, Bs, sd_rot, sd_t
