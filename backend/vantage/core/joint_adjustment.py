"""One joint adjustment over every observed corner of every location: intrinsics, poses and the hand-eye chain.

The sequential path solves intrinsics, then board poses, then the hand-eye on top, each step treating the one
before as exact. Here every unknown is adjusted at once over the reprojection of every corner:

- the intrinsics (`vantage.core.projection` vector: fx fy cx cy γ and OpenCV distortion, px and
  dimensionless), shared by every location or one set per location;
- per location with robot poses, eye-to-hand (`mount`, `vantage.core.handeye.MOUNTS`): base_from_cam_k, with
  flange_from_board shared by every location; the board pose of stop i is then cam_from_board_ki =
  base_from_cam_k⁻¹ · base_from_flange_ki · flange_from_board (base_from_flange the robot's reported poses, held
  fixed, or with `RobotSigma` each corrected by a small rigid motion that pays a prior of the robot's
  repeatability; one correction per stop id, as a session has one robot pose per stop);
- eye-in-hand, the dual chain: the camera rides on the flange, the board stands still; the unknowns are
  flange_from_cam_k and base_from_board (shared), cam_from_board_ki = flange_from_cam_k⁻¹ ·
  base_from_flange_ki⁻¹ · base_from_board. The robot's correction perturbs base_from_flange before its
  inversion, so its prior is the same repeatability (base frame) as eye-to-hand. The result's
  `base_from_cam` and `flange_from_board` slots then hold flange_from_cam and base_from_board
  (`vantage.core.handeye.FRAMES[mount]` names them, as `HandEyeResult` does);
- per location without robot poses: every view's cam_from_board.
- with tracker readings (eye-to-hand): tracker_from_base and the SMR point on the board
  (`vantage.core.joint_tracker`), each reading a residual weighed by the tracker's σ; left out, with a warning,
  when the readings cannot determine them (collinear stops, a board that never turns).

Residual of corner j of view (k, i): w_kij · (projected − detected), px, with the detected corners given with
their board ids (`corner_ids`, indices into the board's object points), so partial views count; weights
default to 1; with `RobotSigma`, each flange correction's prior follows. Minimised by `vantage.core.sparse_lm`
(Levenberg–Marquardt, soft-L1 loss of scale `f_scale_px`; why not scipy's `least_squares`: see there) with the
Jacobian's sparsity pattern (a corner depends on its intrinsics, its location's base_from_cam or its
own view's pose, and flange_from_board): finite differences then cost one residual evaluation per colour
group, about 20 whatever the number of views. Parameter blocks are switched on and off as mrcal's problem
selections (`Blocks`): a block off is held at its start.

Rotations are perturbations: R = Rod(ω)·R₀ (ω rad, in the transform's target frame), so σ(ω) is the angle σ
about each axis. Covariance: s²·(JᵀJ)⁻¹ at the solution with s² = Σ r² / (m − n), the residuals' own scale;
σ of every reported quantity is read from it. Frames and units: image px (OpenCV pixel centres), board and
base frames mm, camera frame OpenCV's.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix

from vantage.core import joint_tracker as jt
from vantage.core.camera_model import DIST_FREE, DIST_LENGTH, DistortionModel
from vantage.core.handeye import FRAMES, Mount, check_mount
from vantage.core.joint_types import (
    F64,
    F_SCALE_PX,
    MIN_CORNER_SIGMA_PX,
    Blocks,
    JointResult,
    LocationAdjusted,
    LocationData,
    Mat4,
    RobotSigma,
    invert_rigid,
    perturbed,
)
from vantage.core.projection import DIST_OFFSET, INTRINSIC_NAMES, project_cam
from vantage.core.sparse_lm import colour_groups, grouped_differences, levenberg_marquardt
from vantage.errors import CalibrationError, InvalidInputError

__all__ = ["F64", "F_SCALE_PX", "MIN_CORNER_SIGMA_PX", "Blocks", "JointResult", "LocationAdjusted", "LocationData",
           "Mat4", "RobotSigma", "adjust", "invert_rigid", "perturbed"]


class _Problem:
    """Parameter layout, residuals and sparsity of one adjustment (module docstring)."""

    def __init__(self, locations: Sequence[LocationData], object_points_mm: F64, intrinsics0: Sequence[F64],
                 shared: bool, dist_model: DistortionModel, blocks: Blocks, flange_from_board0: Mat4 | None,
                 robot_sigma: RobotSigma | None = None, mount: Mount = "eye_to_hand",
                 tracker: jt.TrackerData | None = None):
        self.locs = list(locations)
        self.mount = mount
        cam_name, board_name = FRAMES[mount]
        self.P = object_points_mm
        self.shared = shared
        self.intr0 = [np.asarray(v, dtype=np.float64).copy() for v in intrinsics0]
        self.X0 = flange_from_board0
        free: list[int] = []
        if blocks.intrinsics:
            free += [0, 1, 2, 3] + ([4] if blocks.skew else [])
        if blocks.distortion:
            free += [DIST_OFFSET + j for j in DIST_FREE[dist_model]]
        self.free_intr = sorted(free)
        self.names: list[str] = []
        self.slices: dict[str, slice] = {}
        n_sets = 1 if shared else len(self.locs)
        for s in range(n_sets):
            self._add(f"intrinsics/{s}", len(self.free_intr),
                      [f"{'' if shared else self.locs[s].label + '.'}{INTRINSIC_NAMES[j]}" for j in self.free_intr])
        self.chained = [loc.base_from_flange is not None for loc in self.locs]
        if any(self.chained) and blocks.hand_eye:
            if flange_from_board0 is None:
                raise InvalidInputError(f"the hand-eye chain needs a start {board_name}")
            self._add("flange_from_board", 6, [f"{board_name}.{a}" for a in ("ωx", "ωy", "ωz", "x", "y", "z")])
        for k, loc in enumerate(self.locs):
            if self.chained[k]:
                if loc.base_from_cam is None:
                    raise InvalidInputError(f"location {loc.label}: robot poses given without a start {cam_name}")
                if blocks.hand_eye:
                    self._add(f"base_from_cam/{k}", 6,
                              [f"{loc.label}.{cam_name}.{a}" for a in ("ωx", "ωy", "ωz", "x", "y", "z")])
            elif blocks.poses:
                self._add(f"poses/{k}", 6 * len(loc.stops),
                          [f"{loc.label}.{s}.{a}" for s in loc.stops for a in ("ωx", "ωy", "ωz", "x", "y", "z")])
        # One robot pose per stop id (robot.csv has one): stops of the same id share one correction.
        self.robot_stops = sorted({s for k, loc in enumerate(self.locs) if self.chained[k] for s in loc.stops})
        self.robot_index = [np.array([self.robot_stops.index(s) for s in loc.stops], dtype=np.int64)
                            if self.chained[k] else np.zeros(0, dtype=np.int64) for k, loc in enumerate(self.locs)]
        if robot_sigma is not None and self.robot_stops:  # each reported flange pose corrected, at its prior's cost
            self._add("robot", 6 * len(self.robot_stops),
                      [f"{s}.flange.{a}" for s in self.robot_stops for a in ("ωx", "ωy", "ωz", "x", "y", "z")])
        self.tracker = tracker
        if tracker is not None:  # the readings' stops index the robot corrections (-1: a stop without one)
            self._add("tracker_from_base", 6, [f"tracker_from_base.{a}" for a in jt.AXES])
            self._add("smr", 3, [f"smr.{a}" for a in ("x", "y", "z")])
            self.tracker_index = np.array([self.robot_stops.index(s) if s in self.robot_stops else -1
                                           for s in tracker.stops], dtype=np.int64)
        self._flatten()
        self.n = sum(s.stop - s.start for s in self.slices.values())
        self.robot_sigma = robot_sigma
        self.m_reprojection = 2 * len(self.img)
        self.m_prior = 6 * len(self.robot_stops) if "robot" in self.slices else 0
        self.m = self.m_reprojection + self.m_prior + (3 * len(tracker.stops) if tracker is not None else 0)

    def _flatten(self) -> None:
        """Flat observations: view index per corner, location per view, board ids, image points px, weights."""
        view_loc, view_stop, ids, img, w, first = [], [], [], [], [], [0]
        for k, loc in enumerate(self.locs):
            if len(loc.image_points_px) != len(loc.stops) or len(loc.corner_ids) != len(loc.stops):
                raise InvalidInputError(f"location {loc.label}: {len(loc.stops)} stops but "
                                        f"{len(loc.image_points_px)} image point sets, {len(loc.corner_ids)} id sets")
            for i in range(len(loc.stops)):
                pts = np.asarray(loc.image_points_px[i], dtype=np.float64).reshape(-1, 2)
                cid = np.asarray(loc.corner_ids[i], dtype=np.int64).ravel()
                if len(cid) != len(pts) or (len(cid) and (cid.min() < 0 or cid.max() >= len(self.P))):
                    raise InvalidInputError(f"location {loc.label} stop {loc.stops[i]!r}: {len(pts)} corners with "
                                            f"{len(cid)} ids in 0..{len(self.P) - 1}")
                view_loc.append(k)
                view_stop.append(i)
                ids.append(cid)
                img.append(pts)
                w.append(np.ones(len(pts)) if loc.weights is None else np.asarray(loc.weights[i], float).ravel())
                first.append(first[-1] + len(pts))
        self.view_loc = np.array(view_loc)
        self.view_stop = np.array(view_stop)
        counts = np.diff(first)
        self.corner_view = np.repeat(np.arange(len(view_loc)), counts)
        self.ids = np.concatenate(ids)
        self.img = np.concatenate(img)
        self.w = np.repeat(np.concatenate(w), 2)

    def _add(self, key: str, size: int, names: list[str]) -> None:
        start = self.slices[next(reversed(self.slices))].stop if self.slices else 0
        self.slices[key] = slice(start, start + size)
        self.names += names

    def start(self) -> F64:
        """The start: intrinsics at their start values, every transform perturbation zero."""
        x = np.zeros(self.n)
        for s, v0 in enumerate(self.intr0):
            if f"intrinsics/{s}" in self.slices:
                x[self.slices[f"intrinsics/{s}"]] = v0[self.free_intr]
        return x

    def intrinsics(self, x: F64) -> list[F64]:
        out = []
        for s, v0 in enumerate(self.intr0):
            v = v0.copy()
            if f"intrinsics/{s}" in self.slices:
                v[self.free_intr] = x[self.slices[f"intrinsics/{s}"]]
            out.append(v)
        return out

    def transforms(self, x: F64) -> tuple[Mat4 | None, list[Mat4 | None], list[F64]]:
        """The board's transform, the camera's per location (None without a chain), cam_from_board per location
        (`FRAMES[mount]` names the first two)."""
        X = self.X0
        if X is not None and "flange_from_board" in self.slices:
            X = perturbed(X, x[self.slices["flange_from_board"]])[0]
        B: list[Mat4 | None] = []
        C: list[F64] = []
        for k, loc in enumerate(self.locs):
            if self.chained[k]:
                assert loc.base_from_cam is not None and loc.base_from_flange is not None and X is not None
                key = f"base_from_cam/{k}"
                Bk = perturbed(loc.base_from_cam, x[self.slices[key]])[0] if key in self.slices else loc.base_from_cam
                B.append(Bk)
                F = loc.base_from_flange
                if "robot" in self.slices:
                    F = perturbed(F, x[self.slices["robot"]].reshape(-1, 6)[self.robot_index[k]])
                if self.mount == "eye_in_hand":  # the dual chain: flange_from_base in base_from_flange's place
                    F = invert_rigid(F)
                C.append(np.einsum("ij,njk,kl->nil", invert_rigid(Bk), F, X))
            else:
                B.append(None)
                key = f"poses/{k}"
                C.append(perturbed(loc.cam_from_board, x[self.slices[key]]) if key in self.slices
                         else np.asarray(loc.cam_from_board, dtype=np.float64))
        return X, B, C

    def projected(self, x: F64) -> F64:
        _, _, C = self.transforms(x)
        views = np.concatenate([c for c in C])[self._view_flat()]
        T = views[self.corner_view]
        p_cam = np.einsum("nij,nj->ni", T[:, :3, :3], self.P[self.ids]) + T[:, :3, 3]
        intr = self.intrinsics(x)
        if self.shared:
            return project_cam(p_cam, intr[0])
        out = np.empty((len(p_cam), 2))
        loc_of = self.view_loc[self.corner_view]
        for s, v in enumerate(intr):
            sel = loc_of == s
            out[sel] = project_cam(p_cam[sel], v)
        return out

    def _view_flat(self) -> NDArray[np.int64]:
        offsets = np.concatenate([[0], np.cumsum([len(loc.stops) for loc in self.locs])])
        return np.asarray(offsets[self.view_loc] + self.view_stop, dtype=np.int64)

    def tracker_chain(self, x: F64) -> tuple[F64, F64, Mat4, F64]:
        """(tracker_from_base (4, 4), the readings' corrected base_from_flange (n, 4, 4), flange_from_board (4, 4),
        the SMR point (3,) board frame), mm, at `x`."""
        tr = self.tracker
        assert tr is not None and tr.tracker_from_base0 is not None and self.X0 is not None
        X = self.X0
        if "flange_from_board" in self.slices:
            X = perturbed(X, x[self.slices["flange_from_board"]])[0]
        F = np.asarray(tr.base_from_flange, dtype=np.float64)
        if "robot" in self.slices:
            p = np.zeros((len(F), 6))
            has = self.tracker_index >= 0
            p[has] = x[self.slices["robot"]].reshape(-1, 6)[self.tracker_index[has]]
            F = perturbed(F, p)
        T = jt.perturbed_transform(tr.tracker_from_base0, x[self.slices["tracker_from_base"]])
        return T, F, X, tr.smr_board0_mm + x[self.slices["smr"]]

    def residuals(self, x: F64) -> F64:
        """Weighted reprojection residuals (px), then the robot poses' priors and the tracker readings (in px of
        corner noise)."""
        r = np.asarray((self.projected(x) - self.img).ravel() * self.w, dtype=np.float64)
        parts = [r]
        if "robot" in self.slices:
            rs = self.robot_sigma
            assert rs is not None
            scale = rs.corner_px / np.array([np.radians(rs.rotation_deg)] * 3 + [rs.position_mm] * 3)
            parts.append((x[self.slices["robot"]].reshape(-1, 6) * scale).ravel())
        if self.tracker is not None:
            parts.append(jt.residuals(self.tracker, *self.tracker_chain(x)))
        return np.concatenate(parts) if len(parts) > 1 else r

    def sparsity(self) -> coo_matrix:
        row_view = np.repeat(self.corner_view, 2)
        rows = np.arange(self.m_reprojection)
        loc_of = self.view_loc[row_view]
        rr: list[NDArray[np.int64]] = []
        cc: list[NDArray[np.int64]] = []
        for key, sl in self.slices.items():
            kind, _, idx = key.partition("/")
            width = sl.stop - sl.start
            if kind in ("tracker_from_base", "smr"):
                continue  # the readings' rows only (`_tracker_sparsity`)
            if kind == "flange_from_board" or (kind == "intrinsics" and self.shared):
                sel, base = rows, np.full(self.m_reprojection, sl.start)
            elif kind in ("intrinsics", "base_from_cam"):
                sel = rows[loc_of == int(idx)]
                base = np.full(len(sel), sl.start)
            elif kind == "robot":  # the correction of the row's stop, and each correction's own prior row
                chained = np.array(self.chained)[loc_of]
                sel = rows[chained]
                stop_global = np.array([self.robot_index[k][i] for k, i in
                                        zip(loc_of[sel], self.view_stop[row_view[sel]], strict=True)], dtype=np.int64)
                base, width = sl.start + 6 * stop_global, 6
                rr.append(self.m_reprojection + np.arange(sl.stop - sl.start))
                cc.append(np.arange(sl.start, sl.stop))
            else:  # per-view poses of location idx: 6 columns of the row's own view
                sel = rows[loc_of == int(idx)]
                base, width = sl.start + 6 * self.view_stop[row_view[sel]], 6
            rr.append(np.repeat(sel, width))
            cc.append((base[:, None] + np.arange(width)[None, :]).ravel())
        if self.tracker is not None:
            self._tracker_sparsity(rr, cc)
        r, c = np.concatenate(rr), np.concatenate(cc)
        return coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(self.m, self.n))

    def _tracker_sparsity(self, rr: list[NDArray[np.int64]], cc: list[NDArray[np.int64]]) -> None:
        """A reading's 3 rows depend on tracker_from_base, the SMR point, flange_from_board and its stop's
        robot correction."""
        first = self.m_reprojection + self.m_prior
        shared = [np.arange(self.slices[k].start, self.slices[k].stop)
                  for k in ("tracker_from_base", "smr", "flange_from_board") if k in self.slices]
        for j, i_robot in enumerate(self.tracker_index):
            cols = list(shared)
            if i_robot >= 0 and "robot" in self.slices:
                cols.append(self.slices["robot"].start + 6 * int(i_robot) + np.arange(6))
            c = np.concatenate(cols)
            rr.append(np.repeat(first + 3 * j + np.arange(3), len(c)))
            cc.append(np.tile(c, 3))


def _adjusted(pb: _Problem, locations: Sequence[LocationData], x: F64, sigma: F64, e: F64, B: list[Mat4 | None],
              C: list[F64]) -> list[LocationAdjusted]:
    """Each location at `x`: intrinsics and σ (`sigma`), poses `C`, camera transform `B` and σ, RMS px of `e` (m, 2)."""
    intr, loc_of, out = pb.intrinsics(x), pb.view_loc[pb.corner_view], []
    for k, loc in enumerate(locations):
        s = 0 if pb.shared else k
        std = np.full(len(INTRINSIC_NAMES), np.nan)
        if f"intrinsics/{s}" in pb.slices:
            std[pb.free_intr] = sigma[pb.slices[f"intrinsics/{s}"]]
        la = LocationAdjusted(loc.label, intr[s], std, C[k], float(np.sqrt(np.mean(np.sum(e[loc_of == k] ** 2, 1)))),
                              base_from_cam=B[k])
        if (key := f"base_from_cam/{k}") in pb.slices:
            sg = sigma[pb.slices[key]]
            la.sd_base_from_cam_rotation_deg, la.sd_base_from_cam_translation_mm = np.degrees(sg[:3]), sg[3:]
        out.append(la)
    return out


def adjust(locations: Sequence[LocationData], object_points_mm: F64, intrinsics0: Sequence[F64],
           dist_model: DistortionModel, *, shared: bool = True, blocks: Blocks | None = None,
           flange_from_board0: Mat4 | None = None, robot_sigma: RobotSigma | None = None,
           f_scale_px: float = F_SCALE_PX, max_nfev: int = 100, mount: Mount = "eye_to_hand",
           tracker: jt.TrackerData | None = None) -> JointResult:
    """The joint adjustment (module docstring) from the sequential path's start.

    `object_points_mm` (N, 3) board frame, mm; `intrinsics0` one 13-vector (`projection.INTRINSIC_NAMES`; px)
    when `shared`, else one per location; `flange_from_board0` (4, 4) mm the board transform's start (with robot
    poses): flange_from_board eye-to-hand, base_from_board eye-in-hand (`mount`). `tracker` (eye-to-hand, with
    robot poses): the tracker's readings, adjusted with tracker_from_base and the SMR point as unknowns when they
    determine them (`vantage.core.joint_tracker`; otherwise left out, `result.tracker.source` "sequential").
    Returns `source` "joint"; when the solver fails or ends worse than its start, the start is returned with
    `source` "sequential" and the reason in `warnings`. Raises InvalidInputError for inconsistent inputs,
    CalibrationError when there are fewer residuals than parameters.
    """
    t0 = time.perf_counter()
    check_mount(mount)
    n_sets = 1 if shared else len(locations)
    if len(intrinsics0) != n_sets:
        raise InvalidInputError(f"{'shared' if shared else 'per-location'} intrinsics need {n_sets} start "
                                f"vector(s), got {len(intrinsics0)}")
    if DIST_LENGTH[dist_model] > 8:
        raise InvalidInputError(f"distortion model {dist_model} is longer than OpenCV's 8 coefficients")
    warnings: list[str] = []
    tracker, tracker_out = _tracker_start(tracker, locations, flange_from_board0, mount, warnings)
    pb = _Problem(locations, np.asarray(object_points_mm, dtype=np.float64).reshape(-1, 3), intrinsics0, shared,
                  dist_model, blocks or Blocks(), flange_from_board0, robot_sigma, mount, tracker)
    if pb.m <= pb.n:
        raise CalibrationError(f"joint adjustment: {pb.m} residuals cannot determine {pb.n} parameters")
    x0 = pb.start()
    r0 = pb.residuals(x0)
    S = pb.sparsity().tocsc()
    groups = colour_groups(S)
    try:
        sol = levenberg_marquardt(pb.residuals, lambda x: grouped_differences(pb.residuals, x, S, groups), x0,
                                  f_scale_px, max_iterations=max_nfev)
        ok = bool(np.all(np.isfinite(sol.x))) and sol.converged and float(sol.fun @ sol.fun) <= float(r0 @ r0)
        if not ok:
            warnings.append(f"the joint adjustment did not improve on the sequential start ({sol.message})")
    except (ValueError, np.linalg.LinAlgError) as exc:
        ok, sol = False, None
        warnings.append(f"the joint adjustment failed ({exc})")
    x = sol.x if ok and sol is not None else x0
    r = pb.residuals(x)
    s2 = float(r @ r) / (pb.m - pb.n)
    cov, sigma = None, np.full(pb.n, np.nan)
    if ok and sol is not None:
        JTJ = (sol.jac.T @ sol.jac).toarray()
        try:
            cov = np.linalg.inv(JTJ) * s2
            sigma = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        except np.linalg.LinAlgError:
            warnings.append("the Jacobian is singular: some parameter is not determined by the data; no σ")
    X, B, C = pb.transforms(x)
    e = (pb.projected(x) - pb.img)
    res = JointResult(_adjusted(pb, locations, x, sigma, e, B, C), "joint" if ok else "sequential",
                      float(np.sqrt(np.mean(np.sum(e**2, 1)))), float(np.sqrt(s2)), flange_from_board=X,
                      covariance=cov, parameter_names=pb.names, seconds=time.perf_counter() - t0,
                      nfev=sol.iterations if sol is not None else 0, warnings=warnings, mount=mount, shared=shared,
                      slices=dict(pb.slices), free_intrinsics=list(pb.free_intr))
    if "robot" in pb.slices:
        res.robot_stops, res.robot_correction = list(pb.robot_stops), x[pb.slices["robot"]].reshape(-1, 6).copy()
    if "flange_from_board" in pb.slices:
        sg = sigma[pb.slices["flange_from_board"]]
        res.sd_flange_from_board_rotation_deg, res.sd_flange_from_board_translation_mm = np.degrees(sg[:3]), sg[3:]
    if tracker_out is not None:
        res.tracker = _tracker_result(pb, x, cov, tracker_out) if ok else dataclasses.replace(
            tracker_out, source="sequential", message="the joint adjustment fell back to its sequential start, so "
                                                      "the numbers are the sequential registration's")
    return res


def _tracker_start(tracker: jt.TrackerData | None, locations: Sequence[LocationData], X0: Mat4 | None, mount: Mount,
                   warnings: list[str]) -> tuple[jt.TrackerData | None, jt.TrackerAdjusted | None]:
    """(the readings the problem adjusts, or None; the tracker block's start) — None, None without readings; the
    readings left out (with the reason in the block and in `warnings`) when they cannot determine
    tracker_from_base and the SMR point (`joint_tracker.observability`)."""
    if tracker is None:
        return None, None
    if mount != "eye_to_hand":
        raise InvalidInputError(f"tracker readings join the {mount} chain nowhere: the tracker reads the board, "
                                "which stands still eye-in-hand")
    if X0 is None or not any(loc.base_from_flange is not None for loc in locations):
        raise InvalidInputError("tracker readings in the joint adjustment need the hand-eye chain (robot poses and "
                                "a start flange_from_board)")
    T0 = tracker.tracker_from_base0
    if T0 is None:
        T0 = jt.start_transform(tracker.base_from_flange, X0, tracker.smr_board0_mm, tracker.points_mm)
        tracker = dataclasses.replace(tracker, tracker_from_base0=T0)
    ratios, message = jt.observability(tracker, X0, T0)
    out = jt.TrackerAdjusted("joint", list(tracker.stops), tracker.sigma_mm, ratios.tolist(), message)
    if message is None:
        return tracker, out
    warnings.append(message)
    return None, dataclasses.replace(out, source="sequential")


def _tracker_result(pb: _Problem, x: F64, cov: F64 | None, out: jt.TrackerAdjusted) -> jt.TrackerAdjusted:
    """The tracker block at the solution `x`: transform, SMR point, residuals (mm) and, with the covariance
    `cov`, their σ (deg, mm), σ of the predicted SMR positions (mm)."""
    if pb.tracker is None:
        return out
    T, F, X, s = pb.tracker_chain(x)
    res = dataclasses.replace(out, tracker_from_base=T, smr_board_mm=s,
                              residuals_mm=jt.smr_points(T, F, X, s) - pb.tracker.points_mm)
    if cov is not None:
        a, b = pb.slices["tracker_from_base"], pb.slices["smr"]
        sg = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        res.sd_rotation_deg, res.sd_translation_mm, res.sd_smr_mm = np.degrees(sg[a][:3]), sg[a][3:], sg[b]
        block = cov[a, a]
        lever = jt.smr_points(T, F, X, s) - T[:3, 3]  # ∂p/∂(ω, δt) = [−[R₀q]×, I] per point
        G = np.zeros((len(lever), 3, 6))
        G[:, :, 3:] = np.eye(3)
        G[:, 0, 1], G[:, 0, 2], G[:, 1, 2] = lever[:, 2], -lever[:, 1], lever[:, 0]
        G[:, 1, 0], G[:, 2, 0], G[:, 2, 1] = -lever[:, 2], lever[:, 1], -lever[:, 0]
        res.sd_at_points_mm = float(np.sqrt(np.mean(np.einsum("nai,ij,naj->n", G, block, G))))
    return res
