"""Zhang calibration through OpenCV (`calibrateCamera`) with σ of every parameter, per-view and
per-corner residuals, board poses, and re-solving without chosen views.

The σ are OpenCV's (those `calibrateCameraExtended` reports: the inverse of JᵀJ at the solution times the
residual variance ‖r‖² / (2·corners − free parameters)), computed here through the Schur complement of the
views' pose blocks: O(views) instead of the O(views³) dense inverse `calibrateCameraExtended` takes, which
made 500 views 70 × slower than the solve itself.

Frames and units: image points in px (OpenCV pixel convention, centre of the top-left pixel is (0, 0));
object points in the board frame, mm (`vantage.core.board`); board poses cam_from_board (rvec rad,
tvec mm, X_cam = R·X_board + t). A residual is *detected − reprojected*, px. A view's RMS is
sqrt(mean over its corners of |residual|²) — OpenCV's per-view error; the overall RMS is the same over
all corners of all views.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from cv2.typing import MatLike  # OpenCV's own name for the arrays it takes and returns

from vantage.core import calibration_schur
from vantage.core.board import Board
from vantage.core.calibration_types import _STD_NAMES
from vantage.core.calibration_types import CalibrationOptions as CalibrationOptions
from vantage.core.calibration_types import CalibrationResult as CalibrationResult
from vantage.core.calibration_types import ViewCorrespondence as ViewCorrespondence
from vantage.core.calibration_types import ViewResult as ViewResult
from vantage.core.camera_model import DIST_LENGTH, CameraModel
from vantage.core.detection import Detection
from vantage.core.observations import pose_support_problem
from vantage.core.skew_refinement import refine_with_skew
from vantage.errors import CalibrationError, InvalidInputError


def correspondences_from_detections(detections: Iterable[Detection], board: Board) -> list[ViewCorrespondence]:
    """Views of every found Detection, paired with `board.object_points()` (mm); missing boards skipped."""
    obj = board.object_points()
    return [ViewCorrespondence(d.name, np.asarray(d.corners_px, dtype=np.float64), obj)
            for d in detections if d.found]


def _content(points: NDArray[np.float64]) -> tuple[tuple[int, ...], bytes]:
    """A key equal for equal point arrays (shape and values): views of one board share it, copies or not."""
    return points.shape, np.ascontiguousarray(points).tobytes()


def _validate(views: Sequence[ViewCorrespondence]) -> list[ViewCorrespondence]:
    out, names = [], set()
    # Views of a whole board share their object points: their pose support is checked once for each distinct
    # set (by content: views made one by one, as a joint solve's are, hold equal copies, not one array).
    support: dict[tuple[tuple[int, ...], bytes], str | None] = {}
    for v in views:
        img = np.asarray(v.image_points_px, dtype=np.float64)
        obj = np.asarray(v.object_points_mm, dtype=np.float64)
        if img.ndim != 2 or img.shape[1] != 2:
            raise InvalidInputError(f"view {v.name!r}: image points must be (n, 2) px, got shape {img.shape}")
        if obj.ndim != 2 or obj.shape[1] != 3:
            raise InvalidInputError(f"view {v.name!r}: object points must be (n, 3) mm, got shape {obj.shape}")
        if len(img) != len(obj):
            raise InvalidInputError(f"view {v.name!r} has {len(img)} image points, its object points need {len(obj)}")
        if not (np.all(np.isfinite(img)) and np.all(np.isfinite(obj))):
            raise InvalidInputError(f"view {v.name!r}: correspondences contain NaN or inf")
        key = _content(obj)
        if (problem := support.get(key, "")) == "":
            problem = support[key] = pose_support_problem(obj)
        if problem is not None:
            raise InvalidInputError(f"view {v.name!r} refused: {problem}")
        if v.name in names:
            raise InvalidInputError(f"view name {v.name!r} appears twice; names must be unique")
        names.add(v.name)
        out.append(ViewCorrespondence(v.name, img, obj))
    return out


def calibrate(views: Sequence[ViewCorrespondence], image_size: tuple[int, int],
              options: CalibrationOptions | None = None, *, exclude: Iterable[str] = (),
              board: Board | None = None, workers: int = 1, sparse: bool = False) -> CalibrationResult:
    """Zhang calibration of the views not in `exclude` (names).

    `views`: image points (n, 2) px and object points (n, 3) mm, board frame (planar, z = 0 for OpenCV's
    initialisation). `image_size` (width, height) px. Raises InvalidInputError (shapes, NaN, unknown
    exclude names), CalibrationError (fewer than 2 views left, OpenCV failing or diverging).
    Two views do solve; their σ are large and the quality verdict says so.
    With `options.drop_undetermined_k3` and model k1k2p1p2k3, a k3 the views do not determine
    (`k3_undetermined`) is dropped: the result is the k1k2p1p2 solve, its `k3_dropped` the (k3, σ_k3) of
    the first one. The result's options are those of the solve it is (the flag off: its model is fixed).
    With `workers` > 1 that k1k2p1p2 solve runs on a second thread beside the first (OpenCV and the sparse
    solve's kernel release the GIL) and is used only if k3 is dropped: the same result, one solve's wall time
    instead of two.
    `sparse`: solved by `calibration_schur` (Levenberg–Marquardt with the pose blocks eliminated: O(views) a step)
    instead of `cv2.calibrateCamera`, from OpenCV's start (`zhang_start`, made once: the k1k2p1p2 solve that may
    replace a dropped k3 starts from it too, its distortion the first four zeros); OpenCV's solve where it does
    not apply (the rational model) or does not converge. The same minimum (tests), for the many views of a joint
    model.
    """
    opts = options or CalibrationOptions()
    all_views = _validate(views)
    w, h = (int(image_size[0]), int(image_size[1]))
    if w <= 0 or h <= 0:
        raise InvalidInputError(f"image size must be positive (width, height) px, got {image_size}")
    excl = list(dict.fromkeys(exclude))
    unknown = sorted(set(excl) - {v.name for v in all_views})
    if unknown:
        raise InvalidInputError(f"cannot exclude {unknown}: no such view (views are {[v.name for v in all_views]})")
    used = [v for v in all_views if v.name not in set(excl)]
    if len(used) < 2:
        raise CalibrationError(f"calibration needs at least 2 usable views, got {len(used)}"
                               + (f" after excluding {excl}" if excl else ""))
    may_drop = opts.drop_undetermined_k3 and opts.dist_model == "k1k2p1p2k3"
    simpler = replace(opts, dist_model="k1k2p1p2", drop_undetermined_k3=False)
    t0 = time.perf_counter()
    start = _SparseStart.of(used, (w, h), opts) if sparse else None
    start_seconds = time.perf_counter() - t0  # the solve's time counts its start, made here once for both solves
    ahead_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vantage-k1k2") \
        if may_drop and workers > 1 else None
    with ahead_pool if ahead_pool is not None else nullcontext() as pool:
        ahead = None if pool is None else pool.submit(_solve, used, all_views, (w, h), simpler, excl, board, start)
        solved = _solve(used, all_views, (w, h), replace(opts, drop_undetermined_k3=False), excl, board, start)
        if may_drop and k3_undetermined(solved):
            # the views do not determine k3: the model is the next simpler one, and the result says why
            k3, sigma_k3 = float(solved.dist[4]), solved.std["k3"]
            first = solved.seconds
            solved = _simpler(ahead, used, all_views, (w, h), simpler, excl, board, start)
            solved.seconds += first
            solved.k3_dropped = (k3, float("nan") if sigma_k3 is None else float(sigma_k3))
    solved.seconds += start_seconds
    if opts.skew:  # OpenCV cannot estimate γ: its solve seeds the 7-parameter refinement
        return replace(refine_with_skew(solved), k3_dropped=solved.k3_dropped)
    return solved


def _simpler(ahead: Future[CalibrationResult] | None, used: Sequence[ViewCorrespondence],
             all_views: list[ViewCorrespondence], size: tuple[int, int], opts: CalibrationOptions, excl: list[str],
             board: Board | None, start: _SparseStart | None) -> CalibrationResult:
    """The k1k2p1p2 solve (`opts`) of `calibrate`: the one started ahead on a thread, or solved now (by
    `calibration_schur` from `start` when given)."""
    if ahead is not None:
        return ahead.result()
    return _solve(used, all_views, size, opts, excl, board, start)


@dataclass(frozen=True)
class _SparseStart:
    """What `calibration_schur.schur_lm` starts from: the views as OpenCV's solve reads them (corners px and board
    points mm rounded to float32, so both minimise the same cost) and OpenCV's start of them (`zhang_start`: K
    (3, 3) px, the distortion zero, each view's cam_from_board rvec (n, 3) rad, tvec (n, 3) mm); None (`of`) where
    there is none (a model the sparse solve does not take, a degenerate homography)."""

    views: list[ViewCorrespondence]
    K: NDArray[np.float64]
    rvecs: NDArray[np.float64]
    tvecs: NDArray[np.float64]

    @staticmethod
    def of(used: Sequence[ViewCorrespondence], size: tuple[int, int],
           opts: CalibrationOptions) -> _SparseStart | None:
        """The start of `used` (px, mm) in an image of `size` (w, h) px under `opts`."""
        if opts.dist_model not in calibration_schur.MODELS:
            return None
        views = [ViewCorrespondence(v.name, v.image_points_px.astype(np.float32).astype(np.float64),
                                    v.object_points_mm.astype(np.float32).astype(np.float64)) for v in used]
        begin = calibration_schur.zhang_start(views, size, opts)
        return None if begin is None else _SparseStart(views, begin[0], begin[2], begin[3])


def k3_undetermined(result: CalibrationResult) -> bool:
    """Whether `result` (model k1k2p1p2k3) leaves k3 undetermined: its 1σ exceeds |k3| (both unitless), or
    OpenCV gave no finite σ for it."""
    sigma = result.std.get("k3")
    return sigma is None or not np.isfinite(sigma) or float(sigma) > abs(float(result.dist[4]))


def _solve(used: Sequence[ViewCorrespondence], all_views: list[ViewCorrespondence], size: tuple[int, int],
           opts: CalibrationOptions, excl: list[str], board: Board | None,
           start: _SparseStart | None = None) -> CalibrationResult:
    """The solve of the validated `used` views (px, mm) of an image `size` (w, h) px under `opts`: with a `start`
    `calibration_schur`'s from it where it converges, else OpenCV's."""
    w, h = size
    t0 = time.perf_counter()
    found = _sparse_solve(opts, start) if start is not None else None
    rms, K, dist, rvecs, tvecs = found if found is not None else _opencv_solve(used, (w, h), opts)
    seconds = time.perf_counter() - t0
    n_dist = DIST_LENGTH[opts.dist_model]
    dist = np.asarray(dist, dtype=np.float64).ravel()[:n_dist]
    values = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist, rms]
    if not np.all(np.isfinite(values)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f"calibration of {len(used)} views diverged (fx={K[0, 0]}, fy={K[1, 1]}, rms={rms})")

    poses = [(np.asarray(r, dtype=np.float64).reshape(3), np.asarray(t, dtype=np.float64).reshape(3))
             for r, t in zip(rvecs, tvecs, strict=True)]
    std_in, std_ex, residuals, view_rms = _sigmas(used, poses, np.asarray(K, dtype=np.float64), dist, opts)
    tilts = _view_tilts(poses, used)
    fixed = opts.fixed()
    std: dict[str, float | None] = {}
    for i, key in enumerate(_STD_NAMES[: 4 + n_dist]):
        std[key] = None if key in fixed else float(std_in[i])
    if opts.fix_aspect_ratio:  # σ(fx) follows σ(fy): fx is tied to fy by the fixed ratio
        std["fx"] = float(std_in[1] * K[0, 0] / K[1, 1])

    results = []
    for i, v in enumerate(used):
        rvec, tvec = poses[i]
        results.append(ViewResult(
            name=v.name, rvec=rvec, tvec_mm=tvec, std_rvec=std_ex[i, :3].copy(), std_tvec_mm=std_ex[i, 3:].copy(),
            rms_px=float(view_rms[i]), residuals_px=residuals[i],
            image_points_px=v.image_points_px, tilt_rad=float(tilts[i])))
    return CalibrationResult(
        fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]), skew=float(K[0, 1]),
        dist=dist, dist_model=opts.dist_model, image_size=(w, h), rms_px=float(rms), std=std, views=results,
        options=opts, correspondences=all_views, excluded=excl, board=board, seconds=seconds)


#: A solve as `cv2.calibrateCamera` returns it: RMS px, K (3, 3) px, dist, each view's rvec rad and tvec mm.
_Solved = tuple[float, NDArray[np.float64], NDArray[np.float64], list[NDArray[np.float64]], list[NDArray[np.float64]]]


def _opencv_solve(used: Sequence[ViewCorrespondence], size: tuple[int, int], opts: CalibrationOptions) -> _Solved:
    """`cv2.calibrateCamera` of `used` (px, mm; float32 as OpenCV takes them) with the service's criteria."""
    obj = [v.object_points_mm.astype(np.float32) for v in used]
    img = [v.image_points_px.astype(np.float32).reshape(-1, 1, 2) for v in used]
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
            obj, img, size, np.eye(3), None, flags=opts.cv_flags(),
            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unknown OpenCV error"
        raise CalibrationError(f"OpenCV could not calibrate {len(used)} views: {msg}") from exc
    return (float(rms), np.asarray(K, dtype=np.float64), np.asarray(dist, dtype=np.float64),
            [np.asarray(r, dtype=np.float64) for r in rvecs], [np.asarray(t, dtype=np.float64) for t in tvecs])


def _sparse_solve(opts: CalibrationOptions, start: _SparseStart) -> _Solved | None:
    """`calibration_schur`'s minimum under `opts` from `start` (its views, float32-rounded px and mm) as
    `cv2.calibrateCamera` returns one: (RMS px, K, dist, rvecs rad, tvecs mm); None where it does not apply or
    does not converge."""
    if opts.dist_model not in calibration_schur.MODELS:
        return None
    solution = calibration_schur.schur_lm(start.views, opts, start.K, np.zeros(DIST_LENGTH[opts.dist_model]),
                                          start.rvecs, start.tvecs)
    if solution is None:
        return None
    return solution.rms_px, solution.K, solution.dist, list(solution.rvecs), list(solution.tvecs)


def _free_columns(opts: CalibrationOptions, K: NDArray[np.float64], n_dist: int,
                  ) -> tuple[NDArray[np.float64], list[int]]:
    """(4 + n_dist, k) map from the k free intrinsic parameters to OpenCV's [fx, fy, cx, cy, dist…] (a fixed
    one has no column; with a fixed aspect ratio fx moves with fy: fx = fy · fx/fy, as in OpenCV's solve),
    and the index in that list of each free parameter."""
    fixed = opts.fixed()
    names = _STD_NAMES[: 4 + n_dist]
    columns: list[NDArray[np.float64]] = []
    index: list[int] = []
    for i, key in enumerate(names):
        if key in fixed or (key == "fx" and opts.fix_aspect_ratio):
            continue
        col = np.zeros(len(names))
        col[i] = 1.0
        if key == "fy" and opts.fix_aspect_ratio:
            col[0] = K[0, 0] / K[1, 1]
        columns.append(col)
        index.append(i)
    return np.stack(columns, axis=1), index


def _by_corner_count(used: Sequence[ViewCorrespondence]) -> list[NDArray[np.intp]]:
    """Indices of `used` grouped by the views' corner count (whole boards: one group), so per-view arrays
    stack into (views, corners, …) blocks."""
    counts = np.array([len(v.image_points_px) for v in used])
    return [np.flatnonzero(counts == m) for m in np.unique(counts)]


def _view_tilts(poses: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
                used: Sequence[ViewCorrespondence]) -> NDArray[np.float64]:
    """`view_tilt` (rad) of every view at once: poses cam_from_board (rvec rad, tvec mm), board points mm."""
    R = np.stack([cv2.Rodrigues(r)[0] for r, _ in poses])
    t = np.stack([t for _, t in poses])
    means: dict[tuple[tuple[int, ...], bytes], NDArray[np.float64]] = {}  # whole-board views share their points
    keys = [_content(v.object_points_mm) for v in used]
    for key, v in zip(keys, used, strict=True):
        if key not in means:
            means[key] = v.object_points_mm.mean(axis=0)
    centre = np.einsum("nij,nj->ni", R, np.stack([means[key] for key in keys])) + t
    cosang = np.abs(np.einsum("ni,ni->n", R[:, :, 2], centre)) / np.maximum(np.linalg.norm(centre, axis=1), 1e-12)
    tilts: NDArray[np.float64] = np.arccos(np.clip(cosang, 0.0, 1.0))
    return tilts


def _sigmas(used: Sequence[ViewCorrespondence], poses: Sequence[tuple[NDArray[np.float64], NDArray[np.float64]]],
            K: NDArray[np.float64], dist: NDArray[np.float64], opts: CalibrationOptions,
            ) -> tuple[NDArray[np.float64], NDArray[np.float64], list[NDArray[np.float64]], NDArray[np.float64]]:
    """σ of [fx, fy, cx, cy, dist…] (0 where fixed; px, unitless), σ of each view's [rvec rad, tvec mm] (views, 6),
    each view's residuals (n, 2) px at the solution and its RMS (px): (JᵀJ)⁻¹ · ‖r‖² / (2·corners − free
    parameters), with the pose blocks eliminated by the Schur complement (each view's 6×6 block inverted on
    its own). OpenCV projects one pose a call; the products are batched over the views of one corner count."""
    n_dist = dist.size
    M, free = _free_columns(opts, K, n_dist)
    k = M.shape[1]
    A = np.zeros((k, k))
    B = np.empty((len(used), k, 6))
    C = np.empty((len(used), 6, 6))
    view_rms = np.empty(len(used))
    residuals: list[NDArray[np.float64]] = []
    jacobians: list[NDArray[np.float64]] = []
    for v, (rvec, tvec) in zip(used, poses, strict=True):
        proj, jac = cv2.projectPoints(v.object_points_mm, rvec, tvec, K, dist)
        residuals.append(v.image_points_px - proj.reshape(-1, 2))
        jacobians.append(np.asarray(jac, dtype=np.float64))
    sum_sq, corners = 0.0, 0
    for group in _by_corner_count(used):
        J = np.stack([jacobians[i] for i in group])  # (g, 2m, 10 + dist…): rows u0, v0, u1, v1, …
        r = np.stack([residuals[i] for i in group])  # (g, m, 2) px
        J_pose = J[:, :, :6]
        J_int = J[:, :, 6: 10 + n_dist] @ M
        flat = J_int.reshape(-1, k)
        A += flat.T @ flat
        B[group] = np.transpose(J_int, (0, 2, 1)) @ J_pose
        C[group] = np.transpose(J_pose, (0, 2, 1)) @ J_pose
        per_view = np.sum(r**2, axis=(1, 2))
        view_rms[group] = np.sqrt(per_view / r.shape[1])
        sum_sq += float(np.sum(per_view))
        corners += r.shape[0] * r.shape[1]
    try:
        C_inv = np.linalg.inv(C)
    except np.linalg.LinAlgError:  # a pose the view does not fix (OpenCV's SVD inverse does the same)
        C_inv = np.linalg.pinv(C)
    BC = B @ C_inv  # (views, k, 6)
    S_inv = np.linalg.pinv(A - np.einsum("nij,nkj->ik", BC, B))
    dof = 2 * corners - (k + 6 * len(used))
    var = sum_sq / dof if dof > 0 else float("nan")
    std_int = np.zeros(4 + n_dist)
    std_int[free] = np.sqrt(np.clip(np.diag(S_inv), 0.0, None) * var)
    # each view's pose block of the inverse: C⁻¹ + (B C⁻¹)ᵀ S⁻¹ (B C⁻¹); its diagonal only
    pose_var = np.diagonal(C_inv, axis1=1, axis2=2) + np.einsum("nji,jk,nki->ni", BC, S_inv, BC)
    std_views = np.sqrt(np.clip(pose_var, 0.0, None) * var)
    return std_int, std_views, residuals, view_rms


def calibrate_detections(detections: Sequence[Detection], board: Board, options: CalibrationOptions | None = None,
                         *, exclude: Iterable[str] = ()) -> CalibrationResult:
    """`calibrate` the found Detections of `board`; all found images must share one image size."""
    found = [d for d in detections if d.found]
    sizes = sorted({d.image_size for d in found})
    if len(sizes) > 1:
        by = {s: [d.name for d in found if d.image_size == s] for s in sizes}
        detail = "; ".join(f"{s[0]}×{s[1]}: {', '.join(n[:3])}{'…' if len(n) > 3 else ''}" for s, n in by.items())
        raise InvalidInputError(f"views have different image sizes ({detail}); one camera gives one size")
    if not found:
        raise CalibrationError(f"calibration needs at least 2 usable views, got 0 (board "
                               f"{board.cols}x{board.rows} found in none of {len(detections)} images)")
    return calibrate(correspondences_from_detections(found, board), sizes[0], options, exclude=exclude, board=board)


def recalibrate(result: CalibrationResult, exclude: Iterable[str] = (),
                options: CalibrationOptions | None = None) -> CalibrationResult:
    """Re-solve `result`'s views without the named ones (names add to nothing: the list replaces)."""
    return calibrate(result.correspondences, result.image_size, options or result.options, exclude=exclude,
                     board=result.board)


def undistort_image(image: ArrayLike, camera: CameraModel | CalibrationResult,
                    new_K: ArrayLike | None = None) -> NDArray[np.generic]:
    """The image (h, w[, c]) with lens distortion removed; the output pinhole is `new_K` (3×3 px, default K)."""
    img = np.asarray(image)
    w, h = camera.image_size
    if img.shape[:2] != (h, w):
        raise InvalidInputError(f"image is {img.shape[1]}×{img.shape[0]} px, the camera model is {w}×{h}")
    map1, map2 = undistort_maps(camera, new_K)
    return np.asarray(cv2.remap(img, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))


def undistort_maps(camera: CameraModel | CalibrationResult,
                   new_K: ArrayLike | None = None) -> tuple[MatLike, MatLike]:
    """(map1, map2) for cv2.remap from initUndistortRectifyMap — compute once, apply to many frames. The
    source pixel of a skewed model gets its γ·y'' (OpenCV reads only fx, fy, cx, cy of the camera's K;
    `vantage.core.projection.add_skew`); `new_K`'s own skew OpenCV honours."""
    K = camera.K
    nk = K if new_K is None else np.asarray(new_K, dtype=np.float64).reshape(3, 3)
    map1, map2 = cv2.initUndistortRectifyMap(K, np.asarray(camera.dist, dtype=np.float64), None, nk,
                                             tuple(camera.image_size), cv2.CV_32FC1)
    if K[0, 1]:
        map1 = (map1 + (K[0, 1] / K[1, 1]) * (map2 - K[1, 2])).astype(np.float32)
    return map1, map2

