"""The bare loops of benchmarks 1 and 20: what the import computes, written plainly with OpenCV and numpy.

`detect_folder` is detection alone (benchmark 20's baseline): per image read + imdecode, the classic
detector on a ≤ 800 px copy, then on a blurred ≤ 1600 px copy, SB at full size where both fail, cornerSubPix
on the float32 image with the service's window. `bare_loop` (benchmark 1's baseline) adds what the import
then computes from the corners (px), with the service's flags and criteria:

- per location, `calibrateCamera` (K px, distortion, poses cam_from_board rad / mm), the solver the import's
  calibration calls (its analytic σ, a Schur complement over the views, is the import's own extra);
- its jackknife: ≤ 20 leave-one-group-out re-solves (views dealt round-robin), each `calibrateCamera` from
  the full solution (CALIB_USE_INTRINSIC_GUESS | CALIB_USE_LU, 30 iterations / 1e-6);
- σ(ΔY) (mm): each view's pose σ from the reprojection Jacobian (`projectPoints`), pushed through Δy by
  central differences, and every view re-posed (`solvePnP` + `solvePnPRefineLM`) under every replicate;
- in "shared" intrinsics mode also the joint calibration over every location's views, its jackknife, every
  view re-posed under it and σ(ΔY) from the joint model's replicates;
- registration: the board centres (camera frame, mm) against tracker.csv (mm) by Kabsch (numpy SVD), and
  the jackknife of the mean error (one refit without each stop).

Only the board's geometry (object points, p1…p4 and the centre in the board frame, mm) is taken from
Vantage's `Board`, untimed. Returns (wall s, CPU s of this process).
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

GROUPS = 20
SOLVE = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
REPLICATE = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 1e-6)
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)


def _manifest(folder: Path) -> tuple[dict[str, Any], tuple[int, int], np.ndarray]:
    """(session.json, (cols, rows), object points (n, 3) float32 board frame mm)."""
    manifest = json.loads((folder / "session.json").read_text())
    b = manifest["board"]
    obj = np.zeros((b["cols"] * b["rows"], 3), np.float32)
    obj[:, :2] = np.mgrid[0:b["cols"], 0:b["rows"]].T.reshape(-1, 2) * b["square_mm"]
    return manifest, (b["cols"], b["rows"]), obj


def _detect(path: Path, pattern: tuple[int, int]) -> tuple[np.ndarray | None, tuple[int, int]]:
    """(corners (n, 1, 2) float32 px or None, (w, h) px) of one image file."""
    from vantage.core.detection import subpix_half_window
    from vantage.core.detection_chain import CLASSIC_MAX_SIDE, CLASSIC_SECOND_BLUR_PX, CLASSIC_SECOND_MAX_SIDE

    img = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_GRAYSCALE)
    size = img.shape[::-1]
    ok, levels, corners = False, -1, None
    for max_side, blur in ((CLASSIC_MAX_SIDE, 0.0), (CLASSIC_SECOND_MAX_SIDE, CLASSIC_SECOND_BLUR_PX)):
        small, k = img, 0
        while max(small.shape) > max_side:
            small, k = cv2.pyrDown(small), k + 1
        if k == levels:  # no second, larger copy
            break
        levels = k
        ok, corners = cv2.findChessboardCorners(cv2.GaussianBlur(small, (0, 0), blur) if blur else small,
                                                pattern, flags=0)
        if ok:
            corners = ((corners + 0.5) * 2**levels - 0.5).astype(np.float32)
            break
    if not ok:
        ok, corners = cv2.findChessboardCornersSB(img, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok or corners is None:
        return None, size
    grid = corners.reshape(pattern[1], pattern[0], 2)
    square = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                 np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
    hw = subpix_half_window(float(square))
    return cv2.cornerSubPix(img.astype(np.float32), corners, (hw, hw), (-1, -1), SUBPIX), size


def _detect_all(folder: Path, manifest: dict[str, Any], pattern: tuple[int, int],
                ) -> dict[str, tuple[list[str], list[np.ndarray], tuple[int, int]]]:
    """label → (stops, corners px, image size) of the images where the board was found."""
    out = {}
    for loc in manifest["locations"]:
        stops, imgs, size = [], [], (0, 0)
        for path in sorted((folder / loc["label"]).glob("*.png")):
            corners, size = _detect(path, pattern)
            if corners is not None:
                stops.append(path.stem)
                imgs.append(corners)
        out[loc["label"]] = (stops, imgs, size)
    return out


def detect_folder(folder: Path) -> tuple[float, float]:
    """(wall s, CPU s) of detection alone over every location image of the session folder `folder`."""
    manifest, pattern, _ = _manifest(folder)
    t0, c0 = time.perf_counter(), time.process_time()
    _detect_all(folder, manifest, pattern)
    return time.perf_counter() - t0, time.process_time() - c0


def _calibrate(obj: np.ndarray, imgs: list[np.ndarray], size: tuple[int, int], flags: int) -> dict[str, Any]:
    """The full solve, then its jackknife replicates: {"K", "dist", "rvecs" (n, 3), "tvecs" (n, 3), "reps"}."""
    objs = [obj] * len(imgs)
    _, K, dist, rv, tv = cv2.calibrateCamera(objs, imgs, size, np.eye(3), None, flags=flags, criteria=SOLVE)
    n, reps = len(imgs), []
    g = min(n, GROUPS)
    for k in range(g if n >= 3 else 0):
        keep = [i for i in range(n) if i % g != k]
        _, Kk, dk, _, _ = cv2.calibrateCamera([obj] * len(keep), [imgs[i] for i in keep], size, K.copy(),
                                              dist.copy(), flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS
                                              | cv2.CALIB_USE_LU, criteria=REPLICATE)
        reps.append((Kk, dk))
    return {"K": K, "dist": dist, "rvecs": np.array(rv).reshape(-1, 3), "tvecs": np.array(tv).reshape(-1, 3),
            "reps": reps}


def _jackknife(values: list[float]) -> float:
    v = np.asarray(values)
    return float(np.sqrt((len(v) - 1) / len(v) * np.sum((v - v.mean()) ** 2))) if len(v) > 1 else 0.0


def _delta_y(p_board: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> float:
    """Δy (mm) of one pose (rvec rad, tvec mm): (y_p1 + y_p2) − (y_p3 + y_p4) in the camera frame."""
    y = (p_board @ cv2.Rodrigues(rvec)[0].T + tvec)[:, 1]
    return float(y[0] + y[1] - y[2] - y[3])


def _delta_y_sigma(obj: np.ndarray, imgs: list[np.ndarray], cal: dict[str, Any], p_board: np.ndarray) -> float:
    """σ of the location's mean ΔY (mm): view poses' Gauss–Newton σ and the intrinsics' jackknife."""
    obj64, var_views = obj.astype(np.float64), 0.0
    for img, r, t in zip(imgs, cal["rvecs"], cal["tvecs"], strict=True):
        proj, jac = cv2.projectPoints(obj64, r, t, cal["K"], cal["dist"])
        res = img.reshape(-1, 2) - proj.reshape(-1, 2)
        J = jac[:, :6]
        s2 = float(np.sum(res**2)) / max(2 * len(obj) - 6, 1)
        sd = np.sqrt(np.clip(np.diag(s2 * np.linalg.pinv(J.T @ J)), 0, None))
        for k in range(3):
            step = np.zeros(3)
            step[k] = max(float(sd[k]), 1e-9)
            var_views += ((_delta_y(p_board, r + step, t) - _delta_y(p_board, r - step, t)) / 2) ** 2
    means = []
    for Kk, dk in cal["reps"]:
        dys = []
        for img, r, t in zip(imgs, cal["rvecs"], cal["tvecs"], strict=True):
            _, rk, tk = cv2.solvePnP(obj64, img.astype(np.float64), Kk, dk, r.reshape(3, 1).copy(),
                                     t.reshape(3, 1).copy(), useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
            rk, tk = cv2.solvePnPRefineLM(obj64, img.astype(np.float64), Kk, dk, rk, tk)
            dys.append(_delta_y(p_board, rk.ravel(), tk.ravel()))
        means.append(float(np.mean(dys)))
    return float(np.hypot(_jackknife(means), np.sqrt(var_views) / len(imgs)))


def _kabsch(c: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t (mm) minimising Σ‖R c + t − p‖² over matched (n, 3) points, mm."""
    cc, pc = c.mean(axis=0), p.mean(axis=0)
    U, _, Vt = np.linalg.svd((c - cc).T @ (p - pc))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, pc - R @ cc


def _register(stops: list[str], cal: dict[str, Any], centre: np.ndarray, tracker: dict[str, np.ndarray]) -> None:
    """Kabsch of the board centres (camera frame, mm) onto the tracker points, and its error jackknife."""
    shared = [i for i, s in enumerate(stops) if s in tracker]
    if len(shared) < 3:
        return
    c = np.array([cv2.Rodrigues(cal["rvecs"][i])[0] @ centre + cal["tvecs"][i] for i in shared])
    p = np.array([tracker[stops[i]] for i in shared])
    _kabsch(c, p)
    reps = []
    for i in range(len(c) if len(c) >= 4 else 0):
        keep = np.arange(len(c)) != i
        R, t = _kabsch(c[keep], p[keep])
        reps.append(float(np.mean(np.linalg.norm(c[keep] @ R.T + t - p[keep], axis=1))))
    _jackknife(reps)


def _tracker(folder: Path) -> dict[str, np.ndarray]:
    """stop → tracker point (3,) mm from tracker.csv (stop,x_mm,y_mm,z_mm), {} when absent."""
    path = folder / "tracker.csv"
    if not path.exists():
        return {}
    with path.open(newline="") as f:
        return {r["stop"]: np.array([float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])]) for r in csv.DictReader(f)}


def bare_loop(folder: Path) -> tuple[float, float]:
    """(wall s, CPU s) of the import's computation on the session folder `folder`, plainly (module docstring)."""
    from vantage.core.calibration import CalibrationOptions
    from vantage.services.analysis import board_from_manifest
    from vantage.services.manifest import AnalysisIn, BoardIn

    manifest, pattern, obj = _manifest(folder)
    analysis = AnalysisIn.model_validate(manifest.get("analysis") or {})  # the import's defaults
    board = board_from_manifest(BoardIn.model_validate(manifest["board"]))
    p_board, centre = board.labelled_corners_board(), board.centre_board()
    flags = CalibrationOptions(dist_model=analysis.dist_model or "k1k2p1p2k3").cv_flags()
    shared = analysis.intrinsics == "shared"
    t0, c0 = time.perf_counter(), time.process_time()
    tracker = _tracker(folder)
    found = _detect_all(folder, manifest, pattern)
    cals = {}
    for label, (_, imgs, size) in found.items():
        cals[label] = cal = _calibrate(obj, imgs, size, flags)
        if not shared:
            _delta_y_sigma(obj, imgs, cal, p_board)
    if shared:
        all_imgs = [c for _, imgs, _ in found.values() for c in imgs]
        joint = _calibrate(obj, all_imgs, next(iter(found.values()))[2], flags)
        for label, (_, imgs, _) in found.items():
            rv, tv = [], []
            for img, r, t in zip(imgs, cals[label]["rvecs"], cals[label]["tvecs"], strict=True):
                _, rk, tk = cv2.solvePnP(obj, img, joint["K"], joint["dist"], r.reshape(3, 1).copy(),
                                         t.reshape(3, 1).copy(), useExtrinsicGuess=True)
                rk, tk = cv2.solvePnPRefineLM(obj, img, joint["K"], joint["dist"], rk, tk)
                rv.append(rk.ravel())
                tv.append(tk.ravel())
            cals[label] = {**joint, "rvecs": np.array(rv), "tvecs": np.array(tv)}
            _delta_y_sigma(obj, imgs, cals[label], p_board)
    for label, (stops, _, _) in found.items():
        _register(stops, cals[label], centre, tracker)
    return time.perf_counter() - t0, time.process_time() - c0
