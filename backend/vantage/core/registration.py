"""Camera → tracker registration: the rigid `tracker_from_cam` that best maps board centres onto the
laser-tracker readings of the same stops, and the paper's detection errors.

Cost minimised (both methods): Σ_i ‖R·c_cam_i + t − p_tracker_i‖² over proper rotations R and
translations t (mm), no scale. At least 3 stops, not (nearly) collinear.

* ``svd`` — closed form (Kabsch 1976 / Umeyama 1991 without scale): centre both clouds,
  H = Σ c̃_i p̃_iᵀ = U S Vᵀ, R = V diag(1, 1, det(V Uᵀ)) Uᵀ, t = p̄ − R c̄.
* ``simplex`` — the paper's way: `scipy.optimize.minimize(method="Nelder-Mead")` over the six
  parameters (α, β, γ, x, y, z) of T = [Rz(α)·Ry(β)·Rx(γ) | t]. Start: the best rotation of a coarse
  30° grid over (α, β, γ) with t matching the centroids (no use of the SVD answer), then Nelder–Mead
  restarted from its own result until the cost stops improving. It reaches the SVD optimum.

Errors per stop e_i = T·c_cam_i − p_tracker_i (tracker frame, mm): Ex, Ey, Ez = mean |e| per axis,
overall = mean ‖e‖ (the paper's "overall error"), RMS = √(mean ‖e‖²), max = max ‖e‖. Leave-one-out:
fit (SVD) on the other n − 1 stops, measure ‖e‖ on the left-out one; its mean is `loo_overall_mm`.

Degeneracy: let s1 ≥ s2 ≥ s3 be the singular values of the centred camera cloud (mm). Planar stops
(s3 ≈ 0) are fine. When s2 / s1 < `COLLINEAR_RATIO` the stops are (nearly) on a line and the rotation
about that line is unobservable: `DegenerateGeometryError` with (s1, s2, s3). With `allow_degenerate`,
the result is flagged `degenerate=True` with a reason and the rotation is the *smallest* rotation that
turns the camera cloud's line direction onto the tracker cloud's (shortest arc); the rotation about the
line is thereby set to "none", which is arbitrary: only errors along the line mean anything then.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.rotation import angle_between, matrix_from_zyx, zyx_from_matrix
from vantage.errors import DegenerateGeometryError, InvalidInputError

Method = Literal["svd", "simplex"]
#: s2/s1 below this = (near-)collinear stops. With stops spread over ~1 m (s1 ≈ 1000 mm for 10 stops)
#: and the paper's ~1 mm errors, the rotation about the line has a standard deviation of about
#: σ/s2 = 1 mm / (0.01·1000 mm) ≈ 6° at this ratio — no longer a measurement (test_registration shows it).
COLLINEAR_RATIO = 0.01


def match_stops(
    cam_stops: list[str] | tuple[str, ...],
    c_cam_mm: ArrayLike,
    tracker_stops: list[str] | tuple[str, ...],
    p_tracker_mm: ArrayLike,
) -> tuple[tuple[str, ...], NDArray[np.float64], NDArray[np.float64]]:
    """Pair camera points and tracker readings by stop id: (stops, c_cam (n, 3), p_tracker (n, 3)), mm.

    Order follows `cam_stops`. Raises `InvalidInputError` on a length mismatch, a repeated stop id,
    NaN/inf (naming the stop) or a stop present on only one side (listing them).
    """
    c = np.asarray(c_cam_mm, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(p_tracker_mm, dtype=np.float64).reshape(-1, 3)
    sides = (("camera", list(map(str, cam_stops)), c), ("tracker", list(map(str, tracker_stops)), p))
    index: dict[str, dict[str, int]] = {}
    for side, ids, pts in sides:
        if len(ids) != len(pts):
            raise InvalidInputError(f"{side}: {len(ids)} stop ids but {len(pts)} points")
        index[side] = {}
        for i, s in enumerate(ids):
            if s in index[side]:
                raise InvalidInputError(f"{side}: stop {s!r} appears twice; expected one point per stop")
            if not np.all(np.isfinite(pts[i])):
                raise InvalidInputError(f"{side}: stop {s!r} has a non-finite coordinate {pts[i].tolist()}")
            index[side][s] = i
    cam_only = [s for s in index["camera"] if s not in index["tracker"]]
    tr_only = [s for s in index["tracker"] if s not in index["camera"]]
    if cam_only or tr_only:
        hint = ""
        if {s.lstrip("0") for s in cam_only} & {s.lstrip("0") for s in tr_only}:
            hint = " (ids are compared as text: '07' and '7' differ)"
        raise InvalidInputError(
            f"unmatched stops: camera only {cam_only}, tracker only {tr_only}; expected the same stops "
            f"in both{hint}"
        )
    stops = tuple(index["camera"])
    order = [index["tracker"][s] for s in stops]
    return stops, c.copy(), p[order].copy()


def centred_singular_values(points_mm: ArrayLike) -> NDArray[np.float64]:
    """(3,) singular values s1 ≥ s2 ≥ s3 (mm) of the (n, 3) point cloud minus its centroid."""
    p = np.asarray(points_mm, dtype=np.float64).reshape(-1, 3)
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return np.pad(sv, (0, 3 - sv.size))


def centred_singular_values_stack(points_mm: ArrayLike) -> NDArray[np.float64]:
    """(m, 3) `centred_singular_values` of each of m (k, 3) point clouds (mm), given as (m, k, 3), k ≥ 3."""
    p = np.asarray(points_mm, dtype=np.float64)
    sv: NDArray[np.float64] = np.linalg.svd(p - p.mean(axis=1, keepdims=True), compute_uv=False)
    return sv


def without_each(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, n − 1, …) the n leave-one-out subsets of `points` (n, …), row i without point i, in order."""
    n = len(points)
    keep = np.arange(1, n)[None, :] - (np.arange(1, n)[None, :] <= np.arange(n)[:, None])
    return points[keep]


def kabsch_stack(c_cam_mm: ArrayLike, p_tracker_mm: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(R (m, 3, 3), t (m, 3) mm): `kabsch` of each of m pairs of (k, 3) camera and tracker clouds (mm), given as
    (m, k, 3) each, in one numpy pass (a leave-one-out's fits, `without_each`).

    Every sum runs over a fixed axis in a fixed order, so a fit's bits do not depend on the others in the stack;
    they equal `kabsch`'s (a single fit's quicker code: 2-D products) to rounding. No checks of count or
    degeneracy (see `register`).
    """
    c = np.asarray(c_cam_mm, dtype=np.float64)
    p = np.asarray(p_tracker_mm, dtype=np.float64)
    cm, pm = c.mean(axis=1), p.mean(axis=1)
    # H = Σ_k c̃_k p̃_kᵀ (m, 3, 3): the sum over the points' axis, not the last one, adds them in order
    H = np.sum((c - cm[:, None])[:, :, :, None] * (p - pm[:, None])[:, :, None, :], axis=1)
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2)
    sign = np.sign(np.linalg.det(np.sum(V[:, :, :, None] * Ut[:, None, :, :], axis=2)))
    d = np.ones((len(H), 3))
    d[:, 2] = np.where(sign == 0.0, 1.0, sign)
    # R = V · diag(d) · Uᵀ
    R = np.sum((V * d[:, None, :])[:, :, :, None] * Ut[:, None, :, :], axis=2)
    t = pm - np.sum(R * cm[:, None, :], axis=2)
    return R, t


def kabsch(c_cam_mm: ArrayLike, p_tracker_mm: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(R (3, 3), t (3,) mm) minimising Σ‖R·c + t − p‖²; (n, 3) camera points and tracker points, mm.

    No checks of count or degeneracy (see `register`); with collinear input the rotation about the line
    is whatever LAPACK's singular vectors give.
    """
    c = np.asarray(c_cam_mm, dtype=np.float64)
    p = np.asarray(p_tracker_mm, dtype=np.float64)
    cm, pm = c.mean(axis=0), p.mean(axis=0)
    H = (c - cm).T @ (p - pm)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return R, pm - R @ cm


def _principal_direction(points: NDArray[np.float64]) -> NDArray[np.float64]:
    direction: NDArray[np.float64] = np.linalg.svd(points - points.mean(axis=0))[2][0]
    return direction


def _shortest_arc(u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Smallest rotation taking unit vector u to unit vector v (Rodrigues)."""
    w = np.cross(u, v)
    cos = float(np.dot(u, v))
    s = float(np.linalg.norm(w))
    if s < 1e-12:
        if cos > 0:
            return np.eye(3)
        axis = np.cross(u, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(u, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = w / s
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R: NDArray[np.float64] = np.eye(3) + s * Kx + (1.0 - cos) * (Kx @ Kx)
    return R


def line_fit(c_cam_mm: NDArray[np.float64], p_tracker_mm: NDArray[np.float64]) -> tuple[
        NDArray[np.float64], NDArray[np.float64]]:
    """(R, t) for collinear stops: shortest-arc rotation between the two clouds' line directions.

    The direction sign is taken so that the stops' order along the line agrees. The rotation about the
    line is arbitrary (set to none); t maps the camera centroid onto the tracker centroid.
    """
    u = _principal_direction(c_cam_mm)
    v = _principal_direction(p_tracker_mm)
    if np.dot((c_cam_mm - c_cam_mm.mean(0)) @ u, (p_tracker_mm - p_tracker_mm.mean(0)) @ v) < 0:
        v = -v
    R = _shortest_arc(u, v)
    return R, p_tracker_mm.mean(axis=0) - R @ c_cam_mm.mean(axis=0)


def _cost(q: NDArray[np.float64], c: NDArray[np.float64], p: NDArray[np.float64], L: float) -> float:
    """Σ‖R·c̃ + δ − p̃‖² (mm²) with q = (α·L, β·L, γ·L, δx, δy, δz) on centred clouds c̃, p̃."""
    R = matrix_from_zyx(*(q[:3] / L))
    return float(np.sum((c @ R.T + q[3:] - p) ** 2))


def simplex_fit(c_cam_mm: ArrayLike, p_tracker_mm: ArrayLike, x0: ArrayLike | None = None,
                max_restarts: int = 6) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(R, t mm) by Nelder–Mead over the six parameters (α, β, γ rad, x, y, z mm), the paper's search.

    The search runs in conditioned coordinates with the same minimum: the angles times the cloud's RMS
    radius L (so every coordinate moves points by comparable mm) and the translation as an offset δ
    from the centroid match, t = p̄ − R·c̄ + δ (which decouples it from the rotation). `x0` (6,) is an
    optional start (α, β, γ, x, y, z); default: the best rotation of a 30° grid (12 × 7 × 12) over
    (α, β, γ) with δ = 0 — no use of the closed-form answer. Nelder–Mead restarts from its own
    result with a fresh, smaller simplex until the cost drops by less than 1e-12 mm².
    """
    c = np.asarray(c_cam_mm, dtype=np.float64)
    p = np.asarray(p_tracker_mm, dtype=np.float64)
    cm, pm = c.mean(axis=0), p.mean(axis=0)
    cc, pc = c - cm, p - pm
    L = max(1.0, float(np.sqrt(np.mean(np.sum(cc**2, axis=1)))))
    if x0 is None:
        step = np.radians(30.0)
        grid = np.array([(a, b, g) for a in np.arange(-np.pi, np.pi, step)
                         for b in np.arange(-np.pi / 2, np.pi / 2 + 1e-9, step)
                         for g in np.arange(-np.pi, np.pi, step)])
        costs = [_cost(np.concatenate([angles * L, np.zeros(3)]), cc, pc, L) for angles in grid]
        q = np.concatenate([grid[int(np.argmin(costs))] * L, np.zeros(3)])
    else:
        x = np.asarray(x0, dtype=np.float64).reshape(6)
        q = np.concatenate([x[:3] * L, x[3:] - (pm - matrix_from_zyx(*x[:3]) @ cm)])
    from scipy.optimize import minimize  # here: only the simplex needs it (≈ 50 MB and 0.3 s to import)

    step_mm = 0.1 * L
    fq = _cost(q, cc, pc, L)
    for _ in range(max_restarts + 1):
        simplex = np.vstack([q, q + np.eye(6) * step_mm])
        res = minimize(_cost, q, args=(cc, pc, L), method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": 1e-7, "fatol": 1e-12,
                                "maxiter": 20000, "maxfev": 20000})
        improved = fq - res.fun
        q, fq = res.x, res.fun
        if improved < 1e-12:
            break
        step_mm = max(step_mm * 0.01, 1e-6)
    R = matrix_from_zyx(*(q[:3] / L))
    return R, pm - R @ cm + q[3:]


class ErrorStats:
    """The detection-error figures of per-stop errors `errors_mm` (n, 3) mm and optional leave-one-out norms
    `loo_errors_mm` (n,) mm, in the frame the errors are expressed in: Ex, Ey, Ez = mean |e| per axis,
    overall = mean ‖e‖ (the paper's overall detection error), RMS = √(mean ‖e‖²), max = max ‖e‖."""

    errors_mm: NDArray[np.float64]
    loo_errors_mm: NDArray[np.float64] | None

    @property
    def norms_mm(self) -> NDArray[np.float64]:
        norms: NDArray[np.float64] = np.linalg.norm(self.errors_mm, axis=1)
        return norms

    @property
    def ex_mm(self) -> float:
        return float(np.mean(np.abs(self.errors_mm[:, 0])))

    @property
    def ey_mm(self) -> float:
        return float(np.mean(np.abs(self.errors_mm[:, 1])))

    @property
    def ez_mm(self) -> float:
        return float(np.mean(np.abs(self.errors_mm[:, 2])))

    @property
    def overall_mm(self) -> float:
        """Mean ‖e‖, mm (the paper's overall detection error)."""
        return float(np.mean(self.norms_mm))

    @property
    def rms_mm(self) -> float:
        """√(mean ‖e‖²), mm."""
        return float(np.sqrt(np.mean(self.norms_mm**2)))

    @property
    def max_mm(self) -> float:
        return float(np.max(self.norms_mm))

    @property
    def loo_overall_mm(self) -> float | None:
        return None if self.loo_errors_mm is None else float(np.mean(self.loo_errors_mm))


@dataclass(frozen=True)
class Registration(ErrorStats):
    """tracker_from_cam and the detection errors of the stops it was fitted on.

    `tracker_from_cam` (4, 4): p_tracker ≈ R·c_cam + t, t in mm. `alpha, beta, gamma` (rad) with
    R = Rz(α)·Ry(β)·Rx(γ). `errors_mm` (n, 3): e = T·c_cam − p_tracker per stop (tracker frame, mm).
    `loo_errors_mm` (n,): ‖e‖ of each stop under the fit without it, or None for fewer than 4 stops.
    `singular_values_mm` (3,): of the centred camera cloud. `weak_rotation_sd_deg`: first-order standard
    deviation of the rotation about the cloud's first principal axis, σ̂/√(s2² + s3²) with
    σ̂² = Σ‖e‖²/(3n − 6) (None for n = 3, or when degenerate).
    """

    method: Method
    stops: tuple[str, ...]
    R: NDArray[np.float64]
    t_mm: NDArray[np.float64]
    errors_mm: NDArray[np.float64]
    loo_errors_mm: NDArray[np.float64] | None
    singular_values_mm: NDArray[np.float64]
    degenerate: bool = False
    reason: str | None = None
    loo_degenerate_stops: tuple[str, ...] = field(default_factory=tuple)

    @property
    def tracker_from_cam(self) -> NDArray[np.float64]:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.t_mm
        return T

    @property
    def angles_rad(self) -> tuple[float, float, float]:
        """(α, β, γ), radians, R = Rz(α)·Ry(β)·Rx(γ)."""
        return zyx_from_matrix(self.R)


    @property
    def weak_rotation_sd_deg(self) -> float | None:
        return None if self.degenerate else weak_rotation_sd_deg(self.errors_mm, self.singular_values_mm)

    def apply(self, c_cam_mm: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) tracker-frame mm of (n, 3) camera-frame points, mm."""
        return np.asarray(c_cam_mm, dtype=np.float64).reshape(-1, 3) @ self.R.T + self.t_mm


def weak_rotation_sd_deg(errors_mm: ArrayLike, singular_values_mm: ArrayLike) -> float | None:
    """First-order standard deviation (degrees) of the rotation about the stops' first principal axis, the
    least determined one: σ̂/√(s2² + s3²) with σ̂² = Σ‖e‖²/(3n − 6), from the (n, 3) errors e (mm) of a fit and
    the (3,) singular values of the centred camera points (mm). None for n ≤ 3 (no degree of freedom left)."""
    e = np.asarray(errors_mm, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(singular_values_mm, dtype=np.float64).reshape(3)
    n = len(e)
    if n <= 3 or math.hypot(s[1], s[2]) == 0.0:
        return None
    sigma = math.sqrt(float(np.sum(e**2)) / (3 * n - 6))
    return math.degrees(sigma / math.hypot(s[1], s[2]))


def collinearity(singular_values_mm: ArrayLike, collinear_ratio: float = COLLINEAR_RATIO) -> tuple[float, str]:
    """(s2/s1, a sentence on what it means) for the (3,) singular values s1 ≥ s2 ≥ s3 of the centred camera
    points (mm): below `collinear_ratio` the rotation about the stops' line is unobservable (module docstring)."""
    s = np.asarray(singular_values_mm, dtype=np.float64).reshape(3)
    ratio = float(s[1] / s[0]) if s[0] > 0 else 0.0
    values = f"s1, s2, s3 = {s[0]:.4g}, {s[1]:.4g}, {s[2]:.4g} mm"
    if ratio < collinear_ratio:
        return ratio, (f"The stops are (nearly) on a line ({values}; s2/s1 = {ratio:.3g}, limit {collinear_ratio:g}): "
                       "the rotation about that line is not observable, so tracker_from_cam is set to the smallest "
                       "rotation between the two lines (arbitrary about it) and the errors understate the real "
                       "ones. Move the robot to stops off the line (a second row, or a different height) and "
                       "measure again.")
    planar = " The stops lie in a plane (s3 ≈ 0); that is fine." if s[2] < collinear_ratio * s[0] else ""
    return ratio, (f"The stops span {values} (s2/s1 = {ratio:.3g}, above the {collinear_ratio:g} below which "
                   f"the rotation about their main line would be unobservable).{planar}")


def _check_points(c: NDArray[np.float64], p: NDArray[np.float64]) -> None:
    if c.shape != p.shape or c.ndim != 2 or c.shape[1] != 3:
        raise InvalidInputError(f"need matching (n, 3) camera and tracker points, got {c.shape} and {p.shape}")
    if c.shape[0] < 3:
        raise InvalidInputError(f"registration needs at least 3 stops, got {c.shape[0]}")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(p))):
        raise InvalidInputError("camera or tracker points contain NaN or inf")


def _is_collinear(sv: NDArray[np.float64], ratio: float) -> bool:
    return bool(sv[0] <= 0.0 or sv[1] / sv[0] < ratio)


def _fit(c: NDArray[np.float64], p: NDArray[np.float64], method: Method, degenerate: bool) -> tuple[
        NDArray[np.float64], NDArray[np.float64]]:
    if degenerate:
        return line_fit(c, p)
    return kabsch(c, p) if method == "svd" else simplex_fit(c, p)


def register(
    c_cam_mm: ArrayLike,
    p_tracker_mm: ArrayLike,
    stops: list[str] | tuple[str, ...] | None = None,
    *,
    method: Method = "svd",
    allow_degenerate: bool = False,
    collinear_ratio: float = COLLINEAR_RATIO,
) -> Registration:
    """Fit tracker_from_cam to matched (n, 3) camera points `c_cam_mm` and tracker points `p_tracker_mm` (mm).

    `stops` (n,) names the rows (default "1".."n"); use `match_stops` to pair tables by id first.
    Raises `InvalidInputError` for fewer than 3 stops, mismatched shapes or NaN, and
    `DegenerateGeometryError` (with the singular values) for (near-)collinear stops unless
    `allow_degenerate` (module docstring).
    """
    if method not in ("svd", "simplex"):
        raise InvalidInputError(f"method must be 'svd' or 'simplex', got {method!r}")
    c = np.asarray(c_cam_mm, dtype=np.float64)
    p = np.asarray(p_tracker_mm, dtype=np.float64)
    _check_points(c, p)
    n = c.shape[0]
    names = tuple(str(s) for s in stops) if stops is not None else tuple(str(i + 1) for i in range(n))
    if len(names) != n:
        raise InvalidInputError(f"{len(names)} stop names for {n} points")
    sv = centred_singular_values(c)
    degenerate = _is_collinear(sv, collinear_ratio)
    reason = None
    if degenerate:
        ratio = sv[1] / sv[0] if sv[0] > 0 else 0.0
        reason = (f"the {n} stops are (nearly) collinear: singular values of the centred camera points "
                  f"{sv[0]:.4g}, {sv[1]:.4g}, {sv[2]:.4g} mm, s2/s1 = {ratio:.3g} < {collinear_ratio:g}; the "
                  "rotation about their line is unobservable")
        if not allow_degenerate:
            raise DegenerateGeometryError(reason + "; move the stops off a line or pass allow_degenerate",
                                          tuple(sv))
        reason += "; it is set to the smallest rotation between the two lines (arbitrary)"
    R, t = _fit(c, p, method, degenerate)
    errors = c @ R.T + t - p
    loo = None
    loo_degenerate: list[str] = []
    if n >= 4:
        # every leave-one-out fit (SVD) in one pass; a (nearly) collinear subset fits its line instead
        cs, ps = without_each(c), without_each(p)
        Rs, ts = kabsch_stack(cs, ps)
        for i, sub_sv in enumerate(centred_singular_values_stack(cs)):
            if _is_collinear(sub_sv, collinear_ratio):
                loo_degenerate.append(names[i])
                Rs[i], ts[i] = line_fit(cs[i], ps[i])
        loo = np.linalg.norm(np.sum(Rs * c[:, None, :], axis=2) + ts - p, axis=1)
    return Registration(method=method, stops=names, R=R, t_mm=t, errors_mm=errors, loo_errors_mm=loo,
                        singular_values_mm=sv, degenerate=degenerate, reason=reason,
                        loo_degenerate_stops=tuple(loo_degenerate))


def rotation_error_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Angle (degrees) between two rotations, for comparing fits."""
    return math.degrees(angle_between(R_a, R_b))
