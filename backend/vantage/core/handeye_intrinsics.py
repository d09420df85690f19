"""The intrinsics drift check of a hand-eye data set: the camera calibrated from the first and from the last
third of the stops, in capture order. A lens warming up lengthens its focal length while the robot moves
(+0.7 % is what users of ROS hand-eye tools report); the hand-eye, holding the intrinsics fixed, then
absorbs the change into the camera's transform. A `vantage.core.handeye_checks.Check` with value, limit and
action. Units: px (fx, fy, cx, cy, corners), mm (board points, translations), rad (rotations); OpenCV's camera
model and distortion order; poses cam_from_board (OpenCV camera frame).

Each third's calibration minimises what ``cv2.calibrateCameraExtended`` minimises with the distortion fixed and
the camera's K as its guess — the squared reprojection error of every seen corner over fx, fy, cx, cy and each
view's pose — and gives the σ it gives (the intrinsic block of (JᵀJ)⁻¹ times ‖r‖² / (2·corners − parameters)).
Given each view's pose under the camera's model (the location's calibration), it is solved here
(`warm_third`): Gauss–Newton from those poses and K, each view's 6 × 6 pose block eliminated (Schur complement),
Levenberg–Marquardt damping only where a step would raise the cost; the σ from the same reduced 4 × 4 system.
From that start it converges in ≈ 3 steps, where OpenCV's solve first re-derives every pose from its homography
and takes ≈ 10 (tests: the intrinsics equal OpenCV's to 1e-9 and their σ to 1e-5, relative). A skew K[0, 1]
(`analysis.skew`) is held at its value, where OpenCV's solve refuses a skewed K. Without the poses, or where it
does not converge, OpenCV's solve is used (`opencv_third`).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.handeye_checks import Check
from vantage.core.reposing import project_with_jacobian, rotations

F64 = NDArray[np.float64]

#: An intrinsic of the last third of the stops this many σ (of the two thirds' difference) off the first's: drift.
INTRINSICS_DRIFT_SIGMA = 3.0
#: Fewest stops for the intrinsics drift check (three thirds of 3 views; each third calibrates 4 intrinsics).
MIN_DRIFT_STOPS = 9
#: `warm_third` has converged when the Gauss–Newton step predicts a decrease below this fraction of the cost
#: (px²/px²; that step is taken); it gives up (OpenCV's solve then decides) after `WARM_MAX_STEPS` steps.
WARM_COST_TOLERANCE = 1e-14
WARM_MAX_STEPS = 30
_LAMBDA_START, _LAMBDA_MAX = 1e-3, 1e12


def _padded(dist: F64) -> F64:
    """OpenCV's 8-coefficient distortion (k1 k2 p1 p2 k3 k4 k5 k6) of `dist` (any shorter OpenCV order)."""
    d = np.zeros(8)
    d[:min(dist.size, 8)] = dist.ravel()[:8]
    return d


def opencv_third(P: F64, corners: F64, K: F64, dist: F64, size: tuple[int, int]) -> tuple[F64, F64]:
    """(fx, fy, cx, cy) px and their 1σ px, calibrated from the views `corners` (m, N, 2) px (NaN rows: unseen)
    of the board points `P` (N, 3) mm by ``cv2.calibrateCameraExtended``, with the distortion `dist` (OpenCV
    order) held at its value and `K` (3, 3) px the start. Raises cv2.error for views that do not constrain it."""
    obj, img = [], []
    for c in corners:
        seen = np.isfinite(c).all(axis=1)
        obj.append(P[seen].astype(np.float32))
        img.append(c[seen].astype(np.float32).reshape(-1, 1, 2))
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6 | cv2.CALIB_RATIONAL_MODEL)
    _, Kt, _, _, _, sd, _, _ = cv2.calibrateCameraExtended(obj, img, size, K.astype(np.float64).copy(),
                                                           _padded(dist), None, None, flags=flags)
    return (np.array([Kt[0, 0], Kt[1, 1], Kt[0, 2], Kt[1, 2]], dtype=np.float64),
            np.asarray(sd, dtype=np.float64).ravel()[:4])


class _ThirdProblem:
    """The reprojection cost of one third's views over fx, fy, cx, cy and each view's pose (module docstring):
    corners and board points rounded to float32 as OpenCV's solve takes them, unseen corners weighted out."""

    def __init__(self, P: F64, corners: F64, dist: F64) -> None:
        self.obj = P.astype(np.float32).astype(np.float64)
        self.seen: NDArray[np.bool_] = np.asarray(np.isfinite(corners).all(axis=2))  # (m, N)
        self.img = np.where(self.seen[..., None], corners, 0.0).astype(np.float32).astype(np.float64)
        self.weight: F64 = self.seen.astype(np.float64)[..., None]  # (m, N, 1)
        self.dist = _padded(dist)[None]

    def blocks(self, theta: F64, R: F64, t: F64, skew: float) -> tuple[F64, F64, float]:
        """(per-view JᵀJ (m, 10, 10), Jᵀr (m, 10), cost ‖r‖² px²) at intrinsics theta (fx, fy, cx, cy) px, the
        skew γ = K[0, 1] px held, and poses R (m, 3, 3), t (m, 3) mm; the columns fx, fy, cx, cy, then the pose
        step δω rad (R ← Rod(δω)·R), δt mm. Every corner's ∂(u, v)/∂p is `reposing.project_with_jacobian`'s
        (OpenCV's model, u += γ·y'')."""
        m, N = self.seen.shape
        K = np.array([[[theta[0], skew, theta[2]], [0.0, theta[1], theta[3]], [0.0, 0.0, 1.0]]])
        q = np.einsum("nij,mj->nmi", R, self.obj)  # R·P (m, N, 3)
        uv, duv = project_with_jacobian((q + t[:, None, :]).reshape(1, -1, 3), K, self.dist)
        uv, duv = uv.reshape(m, N, 2), duv.reshape(m, N, 2, 3)
        J = np.zeros((m, N, 2, 10))
        J[..., 1, 1] = (uv[..., 1] - theta[3]) / theta[1]  # ∂v/∂fy = y'' (the distorted normalised y)
        J[..., 0, 0] = (uv[..., 0] - theta[2] - skew * J[..., 1, 1]) / theta[0]  # ∂u/∂fx = x''
        J[..., 0, 2] = J[..., 1, 3] = 1.0
        J[..., 7:] = duv
        qx, qy, qz = (q[:, :, None, c] for c in range(3))  # ∂(u, v)/∂δω = R·P × ∂(u, v)/∂p
        J[..., 4] = qy * duv[..., 2] - qz * duv[..., 1]
        J[..., 5] = qz * duv[..., 0] - qx * duv[..., 2]
        J[..., 6] = qx * duv[..., 1] - qy * duv[..., 0]
        J *= self.weight[..., None]
        r = (self.img - uv) * self.weight
        Jv = J.reshape(m, -1, 10)
        return np.swapaxes(Jv, 1, 2) @ Jv, np.einsum("nmk,nm->nk", Jv, r.reshape(m, -1)), float(np.sum(r * r))


def _reduced_step(H: F64, b: F64, lam: float) -> tuple[F64, F64, float, F64]:
    """The step of the normal equations `H` (m, 10, 10), `b` (m, 10) damped by λ·diag (0: Gauss–Newton), the
    poses eliminated: (δ intrinsics (4,) px, δ poses (m, 6) rad / mm, the decrease it predicts px², the
    undamped reduced 4 × 4 system S = Σ U − Σ W·V⁻¹·Wᵀ when λ = 0). Raises LinAlgError where singular."""
    U, W, V = H[:, :4, :4].sum(axis=0), H[:, :4, 4:], H[:, 4:, 4:]
    if lam:
        V = V + lam * np.eye(6) * np.diagonal(V, axis1=1, axis2=2)[:, :, None]
    V_inv = np.linalg.inv(V)
    WVi = W @ V_inv
    S = U - np.einsum("nij,nkj->ik", WVi, W)
    b_int, b_pose = b[:, :4].sum(axis=0), b[:, 4:]
    d_int = np.linalg.solve(S + lam * np.diag(np.diag(U)), b_int - np.einsum("nij,nj->i", WVi, b_pose))
    d_pose = np.einsum("nij,nj->ni", V_inv, b_pose - np.einsum("nji,j->ni", W, d_int))
    return d_int, d_pose, float(d_int @ b_int + np.sum(d_pose * b_pose)), S


def warm_third(P: F64, corners: F64, K: F64, dist: F64, rvecs: F64, tvecs: F64) -> tuple[F64, F64] | None:
    """`opencv_third`'s (fx, fy, cx, cy) px and 1σ px, solved from the views' poses under the camera's model
    (`rvecs` (m, 3) rad, `tvecs` (m, 3) mm, cam_from_board) and `K` (3, 3) px (module docstring); `corners`
    (m, N, 2) px with NaN rows for unseen corners, `P` (N, 3) mm, `dist` OpenCV order (held fixed). None where a
    system is singular, the cost is not finite, or it has not converged in `WARM_MAX_STEPS` steps. A skew
    K[0, 1] is held at its value (OpenCV's solve refuses a skewed K)."""
    problem = _ThirdProblem(P, corners, dist)
    theta = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dtype=np.float64)
    R, t = rotations(np.asarray(rvecs, dtype=np.float64).reshape(-1, 3)), np.array(tvecs, dtype=np.float64)
    skew = float(K[0, 1])
    H, b, cost = problem.blocks(theta, R, t, skew)
    lam = 0.0
    try:
        for _ in range(WARM_MAX_STEPS):
            d_int, d_pose, gain, S = _reduced_step(H, b, lam)
            moved = theta + d_int, rotations(d_pose[:, :3]) @ R, t + d_pose[:, 3:]
            if not (np.isfinite(cost) and np.all(np.isfinite(moved[0]))):
                return None
            if lam == 0.0 and gain <= WARM_COST_TOLERANCE * cost:  # converged: the last step is ≈ 1e-7 σ
                dof = 2 * int(problem.seen.sum()) - (4 + 6 * len(R))
                if dof <= 0:
                    return None
                var = np.diag(np.linalg.inv(S)) * cost / dof
                return moved[0], np.sqrt(np.clip(var, 0.0, None))
            H_new, b_new, cost_new = problem.blocks(*moved, skew)
            if np.isfinite(cost_new) and cost_new < cost:
                (theta, R, t), H, b, cost = moved, H_new, b_new, cost_new
                lam = 0.0 if lam <= _LAMBDA_START else lam / 10.0
            else:
                lam = _LAMBDA_START if lam == 0.0 else lam * 10.0
                if lam > _LAMBDA_MAX:
                    return None
    except np.linalg.LinAlgError:
        return None
    return None


def _third_intrinsics(P: F64, corners: F64, K: F64, dist: F64, size: tuple[int, int],
                      poses: tuple[F64, F64] | None) -> tuple[F64, F64]:
    """(fx, fy, cx, cy) px and their 1σ px of one third's views: `warm_third` from `poses` (rvecs rad, tvecs mm)
    where they are given, else or where it fails `opencv_third`."""
    if poses is not None:
        found = warm_third(P, corners, K, dist, *poses)
        if found is not None:
            return found
    return opencv_third(P, corners, K, dist, size)


def intrinsics_drift_check(stops: tuple[str, ...], object_points_mm: NDArray[np.float64],
                           corners_px: NDArray[np.float64] | None, K: NDArray[np.float64],
                           dist: NDArray[np.float64], image_size: tuple[int, int],
                           poses: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None) -> Check:
    """fx, fy, cx, cy (px) calibrated from the first and from the last third of the stops, in capture order
    (`stops` as given: the caller's order is the capture order), with the distortion held at the camera's;
    each difference against its σ (the two calibrations' 1σ combined). A focal length that grows while the
    camera warms up shows here. `object_points_mm` (N, 3) board frame, `corners_px` (n, N, 2) px (NaN rows:
    unseen corners; None: no detected corners), `K` (3, 3) px, `dist` OpenCV order, `image_size` (w, h) px;
    `poses` each stop's (rvecs (n, 3) rad, tvecs (n, 3) mm) cam_from_board under `K` and `dist` in the same order,
    the start of each third's solve (module docstring; None: OpenCV's solve)."""
    name = "intrinsics drift"
    limit = f"|Δ| ≤ {INTRINSICS_DRIFT_SIGMA:g} σ for each of fx, fy, cx, cy"
    n = len(stops)
    if corners_px is None or n < MIN_DRIFT_STOPS:
        why = "no detected corners (an imported calibration, or camera poses only)" if corners_px is None else \
            f"{n} stops, fewer than {MIN_DRIFT_STOPS}"
        return Check(name, "ok", "—", limit, f"not tested: {why}", "none")
    k = n // 3
    try:
        first, sd_first = _third_intrinsics(object_points_mm, corners_px[:k], K, dist, image_size,
                                            None if poses is None else (poses[0][:k], poses[1][:k]))
        last, sd_last = _third_intrinsics(object_points_mm, corners_px[-k:], K, dist, image_size,
                                          None if poses is None else (poses[0][-k:], poses[1][-k:]))
    except cv2.error as exc:  # a third whose views do not constrain the intrinsics
        return Check(name, "warn", "—", limit, f"a third of the stops could not be calibrated on its own "
                     f"({type(exc).__name__})", "add stops that tilt the board in the image")
    delta = last - first
    sigma = np.sqrt(sd_first**2 + sd_last**2)
    z = np.abs(delta) / np.where(sigma > 0, sigma, np.inf)
    labels = ("fx", "fy", "cx", "cy")
    value = ", ".join(f"{lab} {d:+.3g} px ({z_:.2g} σ)" for lab, d, z_ in zip(labels, delta, z, strict=True))
    value += f"; fx {100 * delta[0] / first[0]:+.2g} % (first third {first[0]:.6g} px, last {last[0]:.6g} px)"
    worst = int(np.argmax(z))
    if z[worst] > INTRINSICS_DRIFT_SIGMA:
        return Check(name, "warn", value, limit, f"{labels[worst]} of the last third of the stops differs from the "
                     f"first third's by {delta[worst]:+.3g} px, {z[worst]:.2g} × its σ: the camera changed during "
                     "the capture (a lens warming up lengthens the focal length; a knocked focus ring, a loose lens)",
                     "let the camera warm up until its focal length settles before capturing, fix the focus "
                     "ring; or calibrate and solve from the stops after the warm-up only")
    return Check(name, "ok", value, limit, "the intrinsics of the first and the last third of the stops agree "
                 "within their σ", "none")
