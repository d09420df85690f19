"""Compiled kernels for the hottest loops of the calibration, the hand-eye refinement and the planner's survey (C,
loaded with ctypes, which releases the GIL while they run).

Each kernel does what its numpy reference does, expression for expression, so every figure is the same to the bit
with or without it (tests): a machine where the library is missing, built for another version, or switched off
with `VANTAGE_NATIVE=0` computes the same figures with numpy, only slower. `python -m vantage.core.native.build`
compiles it next to this file (`make setup` does; so does the Docker image). `docs/development.md` says more.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

import numpy as np
from numpy.ctypeslib import ndpointer
from numpy.typing import NDArray

#: The library `build` writes, and the one loaded.
LIBRARY = Path(__file__).with_name("libvantage_native.so")
#: The version of the functions this module calls; a library reporting another one is not used.
ABI = 4

_DOUBLES = ndpointer(np.float64, flags="C_CONTIGUOUS")
_INTS = ndpointer(np.int64, flags="C_CONTIGUOUS")
_BYTES = ndpointer(np.uint8, flags="C_CONTIGUOUS")


def _load() -> ctypes.CDLL | None:
    """The library, or None where it is switched off, missing, unloadable, or of another ABI."""
    if os.environ.get("VANTAGE_NATIVE", "1").strip() == "0" or not LIBRARY.exists():
        return None
    try:
        lib = ctypes.CDLL(str(LIBRARY))
        lib.vantage_native_abi.restype = ctypes.c_int64
        lib.vantage_native_abi.argtypes = []
        if lib.vantage_native_abi() != ABI:
            return None
        rows, costs, handeye = lib.vantage_jacobian_rows, lib.vantage_view_costs, lib.vantage_handeye_rows
        survey = lib.vantage_survey_rows
    except (OSError, AttributeError):  # built for another machine, or an older library without these symbols
        return None
    rows.restype = costs.restype = survey.restype = None
    survey.argtypes = [ctypes.c_int64, ctypes.c_int64, ctypes.c_int64, _DOUBLES, _DOUBLES, _BYTES, _DOUBLES,
                       ctypes.c_int64, ctypes.c_int64, _INTS, _INTS, ctypes.c_int64, ctypes.c_int64, _DOUBLES,
                       _DOUBLES, _DOUBLES]
    handeye.restype = ctypes.c_int64
    handeye.argtypes = [ctypes.c_int64, ctypes.c_int64, ctypes.c_int64, _DOUBLES, _DOUBLES, _DOUBLES, ctypes.c_int64,
                        _DOUBLES, _DOUBLES, ctypes.c_int64, _DOUBLES, ctypes.c_int64, _BYTES, ctypes.c_double,
                        _DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES]
    rows.argtypes = [ctypes.c_int64, ctypes.c_int64, ctypes.c_int64, _DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES,
                     _DOUBLES, _DOUBLES]
    costs.argtypes = [ctypes.c_int64, ctypes.c_int64, ctypes.c_int64, _DOUBLES, _INTS, _DOUBLES, _DOUBLES]
    return lib


_LIB = _load()


def available() -> bool:
    """Whether the compiled kernels are in use (else their numpy references run)."""
    return _LIB is not None


def jacobian_rows(theta: NDArray[np.float64], p_cam: NDArray[np.float64], q_cam: NDArray[np.float64],
                  image_points: NDArray[np.float64], J: NDArray[np.float64], residuals: NDArray[np.float64]) -> bool:
    """Write the reprojection Jacobian's rows and the residuals of M corners under g models, as
    `ReplicateSolver._jacobian_rows` computes them with numpy, to the bit; False (nothing written) without the
    library.

    theta (g, 4 + m): fx, fy, cx, cy px and m ≤ 8 distortion coefficients (OpenCV's order, no skew);
    p_cam (g, M, 3) mm the camera-frame corners R·P + t, q_cam (g, M, 3) mm their rotated board points R·P;
    image_points (M, 2) px the detected corners. Out: J (g, M, 2, 10 + m) ∂(u, v)/∂(fx, fy, cx, cy, dist…, δω rad,
    δt mm) for a pose step R ← Rod(δω)·R, t ← t + δt; residuals (g, M, 2) px, detected − projected. Every array
    float64 and C-contiguous (ctypes refuses others)."""
    g, m = theta.shape[0], theta.shape[1] - 4
    if _LIB is None or not 0 <= m <= 8:  # no library, or a model the numpy reference alone knows how to refuse
        return False
    M = image_points.shape[0]
    if p_cam.shape != (g, M, 3) or q_cam.shape != (g, M, 3) or J.shape != (g, M, 2, 10 + m) \
            or residuals.shape != (g, M, 2):
        raise ValueError(f"jacobian_rows: shapes theta {theta.shape}, p_cam {p_cam.shape}, q_cam {q_cam.shape}, "
                         f"image_points {image_points.shape}, J {J.shape}, residuals {residuals.shape} do not agree")
    _LIB.vantage_jacobian_rows(g, M, m, np.ascontiguousarray(theta, dtype=np.float64),
                               np.ascontiguousarray(p_cam, dtype=np.float64),
                               np.ascontiguousarray(q_cam, dtype=np.float64),
                               np.ascontiguousarray(image_points, dtype=np.float64), J, residuals)
    return True


def view_costs(residuals: NDArray[np.float64], starts: NDArray[np.int64]) -> NDArray[np.float64] | None:
    """Each view's cost (g, n) px² from the residuals (g, M, 2) px of M corners, view i's the run
    [starts[i], starts[i + 1]) (the last to M): `np.add.reduceat(np.sum(residuals**2, axis=2), starts, axis=1)`,
    numpy's pairwise summation to the bit; None without the library."""
    if _LIB is None:
        return None
    g, M = residuals.shape[0], residuals.shape[1]
    first = np.ascontiguousarray(starts, dtype=np.int64)
    n = len(first)
    if residuals.shape != (g, M, 2) or n == 0 or np.any(first < 0) or np.any(first >= M) or np.any(np.diff(first) < 0):
        raise ValueError(f"view_costs: residuals {residuals.shape} and starts {first.tolist()} do not agree")
    cost = np.empty((g, n))
    _LIB.vantage_view_costs(g, M, n, np.ascontiguousarray(residuals, dtype=np.float64), first, np.empty(M), cost)
    return cost


def handeye_rows(cam_from_board_R: NDArray[np.float64], cam_from_board_t: NDArray[np.float64],
                 board_points: NDArray[np.float64], K: NDArray[np.float64], dist: NDArray[np.float64],
                 observed: NDArray[np.float64], seen: NDArray[np.bool_], f_scale_px: float) -> tuple[
                     NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """What `handeye_replicates._handeye_rows` computes with numpy, to the bit, for the hand-eye refinement's robust
    Gauss–Newton (soft-L1 loss of scale `f_scale_px` px); None without the library or for a distortion model
    other than OpenCV's 0, 4, 5 or 8 coefficients (numpy's reference hands those to OpenCV).

    cam_from_board R (m, n, 3, 3) and t (m, n, 3) mm of m replicates × n stops, the board points (N, 3) mm, K (3, 3)
    px (γ = K[0, 1] honoured), `dist` OpenCV's order, the detected corners `observed` (m or 1, n, N, 2) px and
    which are counted, `seen` (m, n, N). Returns (J (m, n, 6, 2N): each corner's rows ∂(u, v)/∂(φ rad, τ mm) of a
    camera-frame turn and shift, u rows then v rows; J·(w/z) likewise; w·r (m, n, 2, N) px; √z (m, n, 2, N)),
    r = projected − detected px, z = 1 + (r/f)², w = seen/√z."""
    d = np.asarray(dist, dtype=np.float64).ravel()
    if _LIB is None or d.size not in (0, 4, 5, 8):
        return None
    R = np.ascontiguousarray(cam_from_board_R, dtype=np.float64)
    m, n = R.shape[0], R.shape[1]
    P = np.ascontiguousarray(board_points, dtype=np.float64)
    N = len(P)
    obs = np.ascontiguousarray(observed, dtype=np.float64)
    if R.shape != (m, n, 3, 3) or cam_from_board_t.shape != (m, n, 3) or P.shape != (N, 3) or \
            obs.shape[1:] != (n, N, 2) or obs.shape[0] not in (1, m) or seen.shape != (m, n, N):
        raise ValueError(f"handeye_rows: shapes R {R.shape}, t {cam_from_board_t.shape}, points {P.shape}, observed "
                         f"{obs.shape}, seen {seen.shape} do not agree")
    k = np.zeros(8)
    k[:d.size] = d
    planar = not P[:, 2].any() and bool(np.isfinite(R).all())  # `camera_coordinates`' test
    radial_only = bool(k[5] == 0.0 and k[6] == 0.0 and k[7] == 0.0)  # `_project`'s, but for r²'s finiteness
    J, Jw = np.empty((m, n, 6, 2 * N)), np.empty((m, n, 6, 2 * N))
    wr, root = np.empty((m, n, 2, N)), np.empty((m, n, 2, N))
    args = (m, n, N, R, np.ascontiguousarray(cam_from_board_t, dtype=np.float64), P, int(planar),
            np.ascontiguousarray(K, dtype=np.float64))
    rest = (obs, 0 if obs.shape[0] == 1 else n * N * 2, np.ascontiguousarray(seen, dtype=np.uint8), float(f_scale_px),
            J, Jw, wr, root)
    if _LIB.vantage_handeye_rows(*args, k, int(radial_only), *rest):
        # some r² was not finite: numpy's `_project` then takes the rational branch for every point
        _LIB.vantage_handeye_rows(*args, k, 0, *rest)
    return J, Jw, wr, root


def survey_rows(coefficients: NDArray[np.float64], rational: bool, tie_fy: bool, v: NDArray[np.float64],
                t: NDArray[np.float64], hide: NDArray[np.bool_], board_cols: int, cols: list[int],
                position: list[int], J: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
    """The planner survey's smallest projected square side per stop and, into `J`, its corners' jacobian's varying
    entries, as `plan_propagation._smallest_square_px` of `plan_jacobian.Pinhole`'s pixels and `write_jacobian`
    compute them with numpy, to the bit; None (nothing written) without the library.

    `coefficients` (13,): fx, fy, cx, cy, γ px and k1 k2 p1 p2 k3 k4 k5 k6 (zero-padded), `rational` as
    `plan_jacobian.distortion` says; v (3, b, M, N) mm R·X_board in the camera frame (components first), t (b, M, 3)
    mm, `hide` (b, M) the stops whose corners are moved to (0, 0, 1000) mm; the board's corners row-major,
    `board_cols` a row; `cols` the intrinsics' columns and `position` the layout (`plan_jacobian.row_split_layout`).
    J (2, K, B, M, N), C-contiguous, B ≥ b: the batch's jacobian is J[:, :, :b], its constant entries left as they
    are; None: the squares only. Returns the squares (b, M) px."""
    if _LIB is None:
        return None
    _, b, M, N = v.shape
    if t.shape != (b, M, 3) or hide.shape != (b, M) or coefficients.shape != (13,) or board_cols < 1 or \
            (J is not None and (J.shape[0] != 2 or J.shape[2] < b or J.shape[3:] != (M, N)
                                or not J.flags.c_contiguous)):
        raise ValueError(f"survey_rows: shapes v {v.shape}, t {t.shape}, hide {hide.shape}, coefficients "
                         f"{coefficients.shape}, J {None if J is None else J.shape} do not agree")
    square = np.empty((b, M))
    flags = int(rational) | 2 * int(tie_fy) | 4 * int(J is None)
    K, stride = (J.shape[1], J[0, 0].size) if J is not None else (0, 0)
    _LIB.vantage_survey_rows(b * M * N, N, board_cols, np.ascontiguousarray(v, dtype=np.float64),
                             np.ascontiguousarray(t, dtype=np.float64), np.ascontiguousarray(hide, dtype=np.uint8),
                             np.ascontiguousarray(coefficients, dtype=np.float64), flags, len(cols),
                             np.asarray(cols, dtype=np.int64), np.asarray(position, dtype=np.int64), K, stride,
                             J if J is not None else np.empty(1), np.empty(2 * N), square)
    return square
