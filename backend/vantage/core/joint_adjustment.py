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

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.spatial.transform import Rotation

from vantage.core.camera_model import DIST_FREE, DIST_LENGTH, DistortionModel
from vantage.core.handeye import FRAMES, Mount, check_mount
from vantage.core.projection import DIST_OFFSET, INTRINSIC_NAMES, project_cam
from vantage.core.sparse_lm import colour_groups, grouped_differences, levenberg_marquardt
from vantage.errors import CalibrationError, InvalidInputError

F64 = NDArray[np.float64]
Mat4 = NDArray[np.float64]
#: Scale of the soft-L1 loss, px: corner residuals well below it count fully, far beyond it as |r|.
F_SCALE_PX = 1.0
#: Floor of the corner σ that weighs the robot's priors, px (noise-free corners would make them weightless).
MIN_CORNER_SIGMA_PX = 0.01


@dataclass(frozen=True)
class Blocks:
    """Which parameter blocks are adjusted (mrcal's problem selections); a block off is held at its start.

    `skew` frees γ (with `intrinsics`); `distortion` frees the coefficients `dist_model` leaves free."""

    intrinsics: bool = True
    distortion: bool = True
    skew: bool = False
    poses: bool = True
    hand_eye: bool = True


@dataclass(frozen=True)
class RobotSigma:
    """The robot's repeatability, to adjust each reported flange pose as a measurement: σ per axis of position
    (mm, base frame) and orientation (deg), and the corner noise σ per image axis (px) that weighs the two."""

    position_mm: float
    rotation_deg: float
    corner_px: float

    def __post_init__(self) -> None:
        if not (self.position_mm > 0 and self.rotation_deg > 0 and self.corner_px > 0):
            raise InvalidInputError(f"robot and corner σ must be positive, got {self.position_mm} mm, "
                                    f"{self.rotation_deg} deg, {self.corner_px} px")


@dataclass
class LocationData:
    """One location's observations and start.

    `stops` (n,) ids; `image_points_px` per stop (n_i, 2) px; `corner_ids` per stop (n_i,) indices into the
    object points; `weights` per stop (n_i,) or None (all 1); `cam_from_board` (n, 4, 4) mm the start poses
    (the sequential path's); `base_from_flange` (n, 4, 4) mm the robot's reported poses (either mount) or None
    (no chain); `base_from_cam` (4, 4) mm the camera transform's start (needed with `base_from_flange`):
    base_from_cam eye-to-hand, flange_from_cam eye-in-hand."""

    label: str
    stops: tuple[str, ...]
    image_points_px: list[F64]
    corner_ids: list[NDArray[np.int64]]
    cam_from_board: F64
    weights: list[F64] | None = None
    base_from_flange: F64 | None = None
    base_from_cam: Mat4 | None = None


@dataclass
class LocationAdjusted:
    """One location after the adjustment: intrinsics (13,) and σ (13,) (None = held), view poses cam_from_board
    (n, 4, 4) mm, the camera's transform (4, 4) mm (base_from_cam eye-to-hand, flange_from_cam eye-in-hand) with
    σ of its rotation (3,) deg and translation (3,) mm in its target frame, RMS px."""

    label: str
    intrinsics: F64
    std_intrinsics: F64
    cam_from_board: F64
    rms_px: float
    base_from_cam: Mat4 | None = None
    sd_base_from_cam_rotation_deg: F64 | None = None
    sd_base_from_cam_translation_mm: F64 | None = None


@dataclass
class JointResult:
    """The adjustment: per location results, the shared board transform (4, 4) mm with σ (deg, mm) —
    flange_from_board eye-to-hand, base_from_board eye-in-hand (`mount`; `FRAMES[mount]`) —, the overall
    RMS px, s (px, the residuals' own scale), `source` ("joint" or "sequential": which one produced the
    numbers, the sequential start being the fallback), the covariance of the free parameters with their names,
    seconds, and warnings."""

    locations: list[LocationAdjusted]
    source: Literal["joint", "sequential"]
    rms_px: float
    sigma_px: float
    flange_from_board: Mat4 | None = None
    sd_flange_from_board_rotation_deg: F64 | None = None
    sd_flange_from_board_translation_mm: F64 | None = None
    covariance: F64 | None = None
    parameter_names: list[str] = field(default_factory=list)
    seconds: float = 0.0
    nfev: int = 0
    warnings: list[str] = field(default_factory=list)
    mount: str = "eye_to_hand"
    #: one intrinsics set for every location (else one per location)
    shared: bool = True
    #: parameter block → its columns in `covariance` ("intrinsics/s", "base_from_cam/k", "flange_from_board",
    #: "poses/k", "robot"), and the indices into the 13-vector of the intrinsics that were free
    slices: dict[str, slice] = field(default_factory=dict)
    free_intrinsics: list[int] = field(default_factory=list)
    #: with `RobotSigma`: the stop ids of the flange corrections (the "robot" block's order) and the corrections
    #: (len(robot_stops), 6) = (ω rad, δt mm), base frame: corrected = Rod(ω)·R, t + δt of the reported pose
    robot_stops: list[str] = field(default_factory=list)
    robot_correction: F64 | None = None


def _rigid(R: F64, t: F64) -> Mat4:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def invert_rigid(T: F64) -> F64:
    """The inverse of rigid transforms T (…, 4, 4) mm."""
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def perturbed(T0: F64, p: F64) -> F64:
    """T0 (…, 4, 4) with rotation Rod(ω)·R₀ and translation t₀ + δt, p (…, 6) = (ω rad, δt mm)."""
    p = p.reshape(-1, 6)
    T = np.array(T0, dtype=np.float64).reshape(-1, 4, 4).copy()
    T[:, :3, :3] = Rotation.from_rotvec(p[:, :3]).as_matrix() @ T[:, :3, :3]
    T[:, :3, 3] += p[:, 3:]
    return T


class _Problem:
    """Parameter layout, residuals and sparsity of one adjustment (module docstring)."""

    def __init__(self, locations: Sequence[LocationData], object_points_mm: F64, intrinsics0: Sequence[F64],
                 shared: bool, dist_model: DistortionModel, blocks: Blocks, flange_from_board0: Mat4 | None,
                 robot_sigma: RobotSigma | None = None, mount: Mount = "eye_to_hand"):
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
        # Flat observations: view index per corner, location per view.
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
        self.n = sum(s.stop - s.start for s in self.slices.values())
        self.robot_sigma = robot_sigma
        self.m_reprojection = 2 * len(self.img)
        self.m = self.m_reprojection + (6 * len(self.robot_stops) if "robot" in self.slices else 0)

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

    def residuals(self, x: F64) -> F64:
        """Weighted reprojection residuals (px), then the robot poses' priors (in px of corner noise)."""
        r = np.asarray((self.projected(x) - self.img).ravel() * self.w, dtype=np.float64)
        if "robot" not in self.slices:
            return r
        rs = self.robot_sigma
        assert rs is not None
        scale = np.tile(rs.corner_px / np.array([np.radians(rs.rotation_deg)] * 3 + [rs.position_mm] * 3), 1)
        return np.concatenate([r, (x[self.slices["robot"]].reshape(-1, 6) * scale).ravel()])

    def sparsity(self) -> coo_matrix:
        row_view = np.repeat(self.corner_view, 2)
        rows = np.arange(self.m_reprojection)
        loc_of = self.view_loc[row_view]
        rr: list[NDArray[np.int64]] = []
        cc: list[NDArray[np.int64]] = []
        for key, sl in self.slices.items():
            kind, _, idx = key.partition("/")
            width = sl.stop - sl.start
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
        r, c = np.concatenate(rr), np.concatenate(cc)
        return coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(self.m, self.n))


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
           f_scale_px: float = F_SCALE_PX, max_nfev: int = 100, mount: Mount = "eye_to_hand") -> JointResult:
    """The joint adjustment (module docstring) from the sequential path's start.

    `object_points_mm` (N, 3) board frame, mm; `intrinsics0` one 13-vector (`projection.INTRINSIC_NAMES`; px)
    when `shared`, else one per location; `flange_from_board0` (4, 4) mm the board transform's start (with robot
    poses): flange_from_board eye-to-hand, base_from_board eye-in-hand (`mount`).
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
    pb = _Problem(locations, np.asarray(object_points_mm, dtype=np.float64).reshape(-1, 3), intrinsics0, shared,
                  dist_model, blocks or Blocks(), flange_from_board0, robot_sigma, mount)
    if pb.m <= pb.n:
        raise CalibrationError(f"joint adjustment: {pb.m} residuals cannot determine {pb.n} parameters")
    x0 = pb.start()
    r0 = pb.residuals(x0)
    warnings: list[str] = []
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
    return res
