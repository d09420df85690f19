"""The intrinsics drift check of a hand-eye data set: the camera calibrated from the first and from the last
third of the stops, in capture order. A lens warming up lengthens its focal length while the robot moves
(+0.7 % is what users of ROS hand-eye tools report); the hand-eye, holding the intrinsics fixed, then
absorbs the change into the camera's transform. A `vantage.core.handeye_checks.Check` with value, limit and
action. Units: px (fx, fy, cx, cy, corners), mm (board points); OpenCV's camera model and distortion order.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.handeye_checks import Check

#: An intrinsic of the last third of the stops this many σ (of the two thirds' difference) off the first's: drift.
INTRINSICS_DRIFT_SIGMA = 3.0
#: Fewest stops for the intrinsics drift check (three thirds of 3 views; each third calibrates 4 intrinsics).
MIN_DRIFT_STOPS = 9


def _third_intrinsics(P: NDArray[np.float64], corners: NDArray[np.float64], K: NDArray[np.float64],
                      dist: NDArray[np.float64], size: tuple[int, int]) -> tuple[NDArray[np.float64], NDArray[
                          np.float64]]:
    """(fx, fy, cx, cy) px and their 1σ px, calibrated from the views `corners` (m, N, 2) px (NaN rows: unseen)
    of the board points `P` (N, 3) mm, with the distortion `dist` held at its value and `K` the start."""
    obj, img = [], []
    for c in corners:
        seen = np.isfinite(c).all(axis=1)
        obj.append(P[seen].astype(np.float32))
        img.append(c[seen].astype(np.float32).reshape(-1, 1, 2))
    d = np.zeros(8)
    d[:min(dist.size, 8)] = dist[:8]
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3 | cv2.CALIB_FIX_K4 | cv2.CALIB_FIX_K5 | cv2.CALIB_FIX_K6 | cv2.CALIB_RATIONAL_MODEL)
    _, Kt, _, _, _, sd, _, _ = cv2.calibrateCameraExtended(obj, img, size, K.astype(np.float64).copy(), d, None,
                                                           None, flags=flags)
    return (np.array([Kt[0, 0], Kt[1, 1], Kt[0, 2], Kt[1, 2]], dtype=np.float64),
            np.asarray(sd, dtype=np.float64).ravel()[:4])


def intrinsics_drift_check(stops: tuple[str, ...], object_points_mm: NDArray[np.float64],
                           corners_px: NDArray[np.float64] | None, K: NDArray[np.float64],
                           dist: NDArray[np.float64], image_size: tuple[int, int]) -> Check:
    """fx, fy, cx, cy (px) calibrated from the first and from the last third of the stops, in capture order
    (`stops` as given: the caller's order is the capture order), with the distortion held at the camera's;
    each difference against its σ (the two calibrations' 1σ combined). A focal length that grows while the
    camera warms up shows here. `object_points_mm` (N, 3) board frame, `corners_px` (n, N, 2) px (NaN rows:
    unseen corners; None: no detected corners), `K` (3, 3) px, `dist` OpenCV order, `image_size` (w, h) px."""
    name = "intrinsics drift"
    limit = f"|Δ| ≤ {INTRINSICS_DRIFT_SIGMA:g} σ for each of fx, fy, cx, cy"
    n = len(stops)
    if corners_px is None or n < MIN_DRIFT_STOPS:
        why = "no detected corners (an imported calibration, or camera poses only)" if corners_px is None else \
            f"{n} stops, fewer than {MIN_DRIFT_STOPS}"
        return Check(name, "ok", "—", limit, f"not tested: {why}", "none")
    k = n // 3
    try:
        first, sd_first = _third_intrinsics(object_points_mm, corners_px[:k], K, dist, image_size)
        last, sd_last = _third_intrinsics(object_points_mm, corners_px[-k:], K, dist, image_size)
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
