"""Analysis of one session's locations: detection, calibration, ΔY, registration, averaging.

A location's result is `vantage.core.result.LocationResult` (its rows: `vantage.store.results`). Pure of
the database except the `apply_*` functions, which fill rows on a session the caller owns. Frames and
units as in README "Conventions": poses are cam_from_board with tvec in mm.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import as_completed
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from vantage.core import averaging as avg
from vantage.core import filters as filt
from vantage.core import registration as reg_core
from vantage.core import resampling, targets
from vantage.core.board import Board, board_centres_cam, delta_y, labelled_corners_cam, location_displacement
from vantage.core.calibration import CalibrationOptions, CalibrationResult, ViewCorrespondence, calibrate
from vantage.core.calibration import ViewResult as ViewSolution
from vantage.core.camera_model import CameraModel
from vantage.core.detection import Detection, Detector, detect_corners, read_image
from vantage.core.detection_notes import board_size_hint, low_margin_warning
from vantage.core.quality import assess
from vantage.core.result import LocationResult, ViewResult
from vantage.errors import InvalidInputError
from vantage.services import detection_pool
from vantage.services.solve_digest import own_solve_digest
from vantage.store.models import BoardSpec

#: Fewer usable views than this cannot give a trustworthy calibration (the paper recommends 10–20).
MIN_VIEWS = 3
AVERAGING_LEVELS = (1, 2, 4, 8, 16, 32)

ProgressFn = Callable[[float, str], None]


def board_from_spec(spec: BoardSpec) -> Board:
    """The stored board: a chessboard `Board`, or the `vantage.core.targets` type its `target_type` names."""
    if spec.target_type not in (None, "chessboard"):
        return targets.target_from_fields({
            "cols": spec.cols, "rows": spec.rows, "square_mm": spec.square_mm, "pairing": spec.pairing.value,
            "use_outline": spec.use_outline, "outline_width_mm": spec.outline_width_mm,
            "outline_height_mm": spec.outline_height_mm, **(spec.target or {}), "type": spec.target_type})
    return Board(cols=spec.cols, rows=spec.rows, square_mm=spec.square_mm, pairing=spec.pairing.value,
                 use_outline=spec.use_outline, outline_width_mm=spec.outline_width_mm,
                 outline_height_mm=spec.outline_height_mm)


def board_from_manifest(b: Any) -> Board:
    """Board from the `board` object of session.json (`vantage.services.manifest.BoardIn`); a `board.type`
    other than chessboard gives that `vantage.core.targets` type."""
    if getattr(b, "type", "chessboard") != "chessboard":
        return targets.target_from_fields(b.model_dump())
    return Board(cols=b.cols, rows=b.rows, square_mm=b.square_mm, pairing=b.pairing, use_outline=b.use_outline,
                 outline_width_mm=b.outline_width_mm, outline_height_mm=b.outline_height_mm)


# --- detection across a process pool -------------------------------------------------------------------------


def detect_many(
    images: dict[tuple[str, str], Path], board: Board, *, detector: Detector = "classic", workers: int = 1,
    max_pixels: int = 50_000_000, progress: Callable[[int, int], None] | None = None,
    ready: Callable[[Path], Path] | None = None,
    on_result: Callable[[tuple[str, str], Detection], None] | None = None,
) -> dict[tuple[str, str], Detection]:
    """Detect `board` in every image; keys are (location, stop). With `workers` > 1 the images go to the
    process-wide pool of spawned workers (`vantage.services.detection_pool`), else this process.

    `ready(path)`, when given, blocks until an image is on disk (an extraction still running): images
    are taken in the order of `images`, each as soon as it is there. `on_result(key, detection)` is called
    (in this thread) as each image's detection comes in, so a caller can start on a location early.
    """
    results: dict[tuple[str, str], Detection] = {}
    total = len(images)
    wait = ready or (lambda p: p)
    if workers <= 1 or total <= 2:
        for i, (key, path) in enumerate(images.items(), 1):
            results[key] = detection_pool.detect_image_file(wait(path), board, detector, max_pixels)
            if on_result:
                on_result(key, results[key])
            if progress:
                progress(i, total)
        return results
    executor = detection_pool.pool(workers)
    futures: dict[Any, tuple[str, str]] = {}
    try:
        for key, p in images.items():
            futures[executor.submit(detection_pool.detect_task, str(wait(p)), board, detector, max_pixels)] = key
        for i, fut in enumerate(as_completed(futures), 1):
            results[futures[fut]] = fut.result()
            if on_result:
                on_result(futures[fut], results[futures[fut]])
            if progress:
                progress(i, total)
    finally:
        for fut in futures:
            fut.cancel()
    return results


# --- one location --------------------------------------------------------------------------------------------


def verdict_dict(result: CalibrationResult, notes: Sequence[str] = (),
                 std_resampled: Mapping[str, float | None] | None = None) -> dict[str, Any]:
    """The quality verdict with `notes` among its warnings; its σ checks use the larger of the analytic and
    `std_resampled` σ (px)."""
    v = assess(result, std_resampled=std_resampled)
    v.warnings.extend(notes)
    return {
        "notes": list(notes),
        "ok": v.ok,
        "checks": [{"name": c.name, "value": c.value, "threshold": c.threshold, "status": c.status,
                    "message": c.message, "kind": c.kind, "action": c.action} for c in v.checks],
        "coverage_counts": np.asarray(v.coverage_counts).tolist(),
        "worst_views": [{"stop": n, "rms_px": r} for n, r in v.worst_views],
        "warnings": list(v.warnings),
    }


def with_displacement(board: Board, result: LocationResult) -> LocationResult:
    """`result` with each posed view's labelled corners (camera frame, mm) and Δy, and the location's ΔY
    (sum and mean over those views, mm), computed from the views' cam_from_board."""
    views, dsum, dmean, n = _displacement(board, list(result.views))
    return replace(result, views=tuple(views), delta_y_sum_mm=dsum, delta_y_mean_mm=dmean, n_views=n)


def _displacement(board: Board, views: list[ViewResult]) -> tuple[list[ViewResult], float, float, int]:
    """(views with corners_cam_mm and delta_y_mm filled in, ΔY sum mm, ΔY mean mm, n) over the posed views."""
    used = [v for v in views if v.posed]
    if not used:
        raise InvalidInputError("no usable view left for ΔY")
    corners = labelled_corners_cam(board, [v.rvec for v in used if v.rvec is not None],
                                   [v.tvec_mm for v in used if v.tvec_mm is not None])
    dys = delta_y(corners)
    filled = {v.stop: replace(v, corners_cam_mm=c, delta_y_mm=float(dy))
              for v, c, dy in zip(used, corners, dys, strict=True)}
    d = location_displacement(dys)
    return [filled.get(v.stop, v) for v in views], d.sum_mm, d.mean_mm, d.n_views


def solve_location(
    label: str, board: Board, corners: dict[str, np.ndarray], image_size: tuple[int, int],
    failures: dict[str, str], options: CalibrationOptions, exclude: Sequence[str] = (),
    notes: Sequence[str] = (),
    resample: int = resampling.DEFAULT_GROUPS, delta_y_sigma: bool = True,
) -> LocationResult:
    """Calibrate one location from its detected corners (stop → (cols·rows, 2) px) and compute ΔY.

    `failures` maps the stops whose board was not found to the reason; they are kept as undetected views.
    `exclude` names stops to leave out: one that is no view at all is an error, one whose board was not
    found is a note. `notes` (board size, labelling margin) join the verdict's warnings.
    `resample` caps the jackknife groups of the resampled σ (0: no resampling; `vantage.core.resampling`);
    `delta_y_sigma` False skips σ(ΔY) under this location's own model (a shared model will replace it).
    The result's `own_solve_digest` is the digest of these arguments (`solve_digest.own_solve_digest`).
    Raises InvalidInputError naming the location when fewer than MIN_VIEWS usable views remain.
    """
    unknown = sorted(set(exclude) - set(corners) - set(failures))
    if unknown:
        raise InvalidInputError(f"location {label}: cannot exclude stop(s) {', '.join(unknown)}: no such view")
    digest = own_solve_digest(board, corners, failures, image_size, options, exclude, notes, resample)
    undetected = sorted(set(exclude) & set(failures))
    notes = list(notes) + ([f"stop(s) {', '.join(undetected)} excluded, but their board was not found anyway"]
                           if undetected else [])
    exclude = [s for s in exclude if s in corners]
    usable = [s for s in corners if s not in set(exclude)]
    if len(usable) < MIN_VIEWS:
        why = "; ".join(f"{s}: {r}" for s, r in sorted(failures.items())[:4])
        raise InvalidInputError(
            f"location {label}: {len(usable)} usable view(s), at least {MIN_VIEWS} needed"
            + (f" (board not found in {len(failures)} image(s) — {why})" if failures else "")
            + (f" after excluding {', '.join(exclude)}" if exclude else "")
        )
    # Per-view object points: a partial view (NaN rows, `vantage.core.targets`) gives only the corners it saw
    views_in = [ViewCorrespondence(s, *targets.view_points(board, corners[s])) for s in sorted(corners)]
    result = calibrate(views_in, image_size, options, exclude=exclude, board=board)
    poses = {vr.name: vr for vr in result.views}
    views = [_solved_view(s, corners.get(s), failures.get(s), s in exclude, poses.get(s))
             for s in sorted(set(corners) | set(failures))]
    views, dsum, dmean, n = _displacement(board, views)
    reps = resampling.resample_calibration(result, resample) if resample else None
    used = {c.name: c for c in result.correspondences}
    sigma = resampling.delta_y_uncertainty(
        board, [used[v.name] for v in result.views], np.array([v.rvec for v in result.views]),
        np.array([v.tvec_mm for v in result.views]), result.K, result.dist, reps).as_dict() if delta_y_sigma else {}
    return LocationResult(
        label=label, image_size=image_size, model=result.camera_model(), source="images",
        views=tuple(views), std=dict(result.std), verdict=verdict_dict(result, notes, reps.std if reps else None),
        delta_y_sum_mm=dsum, delta_y_mean_mm=dmean, n_views=n, replicates=reps,
        uncertainty={"std_resampled": reps.as_dict() if reps else None, "intrinsics_mode": "per_location",
                     "intrinsics_source": "own calibration", **sigma},
        own_solve_digest=digest,
    )


def _solved_view(stop: str, corners_px: np.ndarray | None, failure: str | None, excluded: bool,
                 pose: ViewSolution | None) -> ViewResult:
    """The view of `stop` after calibration: its corners (px) or why the board was not found, and the pose."""
    if corners_px is None:
        return ViewResult(stop=stop, detected=False, failure_reason=failure)
    if pose is None:
        return ViewResult(stop=stop, detected=True, excluded=excluded, corners_px=_floats(corners_px, (-1, 2)))
    corners = _floats(corners_px, (-1, 2))  # a partial view's residuals: on its corner list, NaN unseen
    return ViewResult(stop=stop, detected=True, excluded=excluded, corners_px=corners,
                      rvec=_floats(pose.rvec, (3,)), tvec_mm=_floats(pose.tvec_mm, (3,)), rms_px=float(pose.rms_px),
                      residuals_px=targets.on_grid(corners, pose.residuals_px))


def _floats(a: Any, shape: tuple[int, ...]) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).reshape(shape)


def location_from_model(label: str, board: Board, model: CameraModel, source_format: str) -> LocationResult:
    """A location from an imported calibration: its per-view extrinsics stand in for detected views."""
    if len(model.views) < 1:
        raise InvalidInputError(f"location {label}: the imported calibration has no per-view extrinsics; "
                                "ΔY needs the board poses")
    views = [ViewResult(stop=v.name, detected=True, rvec=_floats(v.rvec, (3,)), tvec_mm=_floats(v.tvec_mm, (3,)),
                        rms_px=v.rms_px) for v in sorted(model.views, key=lambda v: v.name)]
    views, dsum, dmean, n = _displacement(board, views)
    return LocationResult(label=label, image_size=model.image_size, model=model, source="imported",
                          views=tuple(views), delta_y_sum_mm=dsum, delta_y_mean_mm=dmean, n_views=n,
                          source_format=source_format)


def check_imported_calibration(label: str, filename: str, model: CameraModel, file_board: Board | None,
                               board: Board, image_size: tuple[int, int] | None, size_source: str) -> None:
    """Refuse a calibration file whose own image size or board differ from the session's, naming both: its
    extrinsics would give ΔY in the session's board, not the one they were measured with.

    `file_board` is the board the file states (None when its format has none); `image_size` (w, h) px
    is the session's (from `size_source`, e.g. "the session's camera"), None when unknown.
    """
    if image_size is not None and tuple(model.image_size) != tuple(image_size):
        w, h = model.image_size
        raise InvalidInputError(f"location {label}: {filename} is a calibration of {w}×{h} px images, "
                                f"{size_source} gives {image_size[0]}×{image_size[1]} px")
    if file_board is not None:
        same = (file_board.cols, file_board.rows) == (board.cols, board.rows) and \
            abs(file_board.square_mm - board.square_mm) <= 1e-6 * board.square_mm
        if not same:
            raise InvalidInputError(
                f"location {label}: {filename} was calibrated with a {file_board.cols}x{file_board.rows} board of "
                f"{file_board.square_mm:g} mm squares, the session's board is {board.cols}x{board.rows} of "
                f"{board.square_mm:g} mm (ΔY from its board poses needs the board they were measured with; "
                "check the file's length unit too)")


def detections_to_corners(
    label: str, detections: dict[str, Detection],
) -> tuple[dict[str, np.ndarray], dict[str, str], tuple[int, int]]:
    """Split detections into found corners and failure reasons; all images must share one size."""
    sizes: dict[tuple[int, int], list[str]] = {}
    for stop, d in detections.items():
        if d.reason != "unreadable":
            sizes.setdefault(d.image_size, []).append(stop)
    if len(sizes) > 1:
        detail = "; ".join(f"{w}×{h}: {', '.join(sorted(s)[:3])}" for (w, h), s in sorted(sizes.items()))
        raise InvalidInputError(f"location {label}: images of different sizes ({detail}); one camera gives one size")
    unreadable = {s: d.message for s, d in detections.items() if d.reason == "unreadable"}
    if unreadable:
        stop, msg = sorted(unreadable.items())[0]
        raise InvalidInputError(f"location {label}, image {stop}: {msg}")
    if not sizes:
        raise InvalidInputError(f"location {label}: no images")
    corners = {s: d.corners_px for s, d in detections.items() if d.found and d.corners_px is not None}
    failures = {s: f"{d.reason}: {d.message}" if d.message else str(d.reason)
                for s, d in detections.items() if not d.found}
    return corners, failures, next(iter(sizes))


def detection_notes(detections: dict[str, Detection], board: Board) -> list[str]:
    """Warnings about a location's detections (stop → Detection): a board declared smaller than the printed
    grid (`board_size_hint`) and views whose corner labels are close to flipping (`low_margin_warning`)."""
    named = [replace(d, name=stop) for stop, d in sorted(detections.items())]
    return [n for n in (board_size_hint(named, board), low_margin_warning(named)) if n]


# --- registration and averaging ---------------------------------------------------------------------------


def centres_by_stop(board: Board, views: Sequence[ViewResult]) -> dict[str, np.ndarray]:
    """stop → the board centre (3,) in the camera frame, mm, of each posed view."""
    used = [v for v in views if v.posed]
    if not used:
        return {}
    c = board_centres_cam(board, [v.rvec for v in used if v.rvec is not None],
                          [v.tvec_mm for v in used if v.tvec_mm is not None])
    return {v.stop: c[i] for i, v in enumerate(used)}


def register_location(
    board: Board, result: LocationResult, tracker: dict[str, np.ndarray], method: reg_core.Method = "svd",
) -> reg_core.Registration | None:
    """tracker_from_cam of one location from the board centres of the stops the tracker also measured.

    Returns None when fewer than 3 stops are shared; (near-)collinear stops give a result flagged
    degenerate (the paper's robot moved on a line).
    """
    centres = centres_by_stop(board, result.views)
    shared = sorted(set(centres) & set(tracker))
    if len(shared) < 3:
        return None
    c = np.array([centres[s] for s in shared])
    p = np.array([tracker[s] for s in shared])
    return reg_core.register(c, p, stops=shared, method=method, allow_degenerate=True)


def error_sigma(board: Board, result: LocationResult, tracker: dict[str, np.ndarray],
                r: reg_core.Registration | None) -> float | None:
    """Jackknife σ (mm) of the location's overall detection error over its registered stops (None: no
    registration or fewer than 4 stops); see `vantage.core.resampling.error_jackknife`."""
    if r is None:
        return None
    centres = centres_by_stop(board, result.views)
    stops = list(r.stops)
    return resampling.error_jackknife(np.array([centres[s] for s in stops]), np.array([tracker[s] for s in stops]),
                                      r.degenerate)


def with_error_sigma(board: Board, result: LocationResult, tracker: dict[str, np.ndarray],
                     r: reg_core.Registration | None) -> LocationResult:
    """`result` with the jackknife σ of its overall detection error (`error_sigma`, mm) in its uncertainty."""
    return result.with_uncertainty(overall_error_sigma_mm=error_sigma(board, result, tracker, r),
                                   error_method="jackknife over the registered stops (refit without each)")


def averaging_study(
    board: Board, model: CameraModel, bursts: Mapping[str, Sequence[Path]] | BurstFiles,
    tracker: dict[str, np.ndarray] | None,
    levels: Sequence[int] = AVERAGING_LEVELS, method: reg_core.Method = "svd", workers: int = 1,
) -> avg.AveragingStudy:
    """The paper's stand-alone frame-averaging study of one location (`vantage.core.averaging`; every disjoint
    N-average, mm, px): not run by the import, whose averaging table is the mean×N family of the filter study
    (`vantage.services.pipeline.study`); kept as the baseline of benchmark 9 and for the simulator's checks.
    `workers` threads detect a stop's N-averages concurrently (OpenCV releases the GIL)."""

    def detect(_frame_u8: np.ndarray, frame_f32: np.ndarray) -> np.ndarray | None:
        # detect_corners detects on the rounded copy and refines on the float32 average itself.
        return _study_corners(frame_f32, board)

    return avg.averaging_study(_frames(bursts), detect, model.K, model.dist, board,
                               p_tracker_mm=tracker or None, levels=levels, allow_degenerate=True,
                               workers=workers, method=method)


def _study_corners(frame_f32: np.ndarray, board: Board) -> np.ndarray | None:
    """(n_corners, 2) px of a burst frame, or None: the chessboard detector, or the target's own (a ChArUco
    frame partly cut or covered keeps the corners it shows by id, NaN rows for the others: the studies
    compare, per stop, the ids every frame shows)."""
    if targets.kind_of(board) == "chessboard":
        return detect_corners(frame_f32, board).corners_px
    o = targets.detect(frame_f32, board)
    return o.grid(board.n_corners) if o.found else None


def filters_of(options: Mapping[str, Any]) -> tuple[filt.FilterSpec, ...]:
    """The candidate filters of a session's stored analysis options (`analysis.filters`, or the defaults)."""
    raw = options.get("filters")
    return filt.DEFAULT_FILTERS if raw is None else filt.parse_filters(raw)


def filter_study(
    board: Board, model: CameraModel, bursts: Mapping[str, Sequence[Path]] | BurstFiles,
    tracker: dict[str, np.ndarray] | None,
    candidates: Sequence[filt.FilterSpec] = filt.DEFAULT_FILTERS, method: reg_core.Method = "svd", workers: int = 1,
) -> filt.FilterStudy:
    """The filter study of one location (see vantage.core.filters) on its bursts, read one stop at a time;
    the detection error is against the tracker readings when there are any."""

    def detect(_frame_u8: np.ndarray, frame_f32: np.ndarray) -> np.ndarray | None:
        return _study_corners(frame_f32, board)

    return filt.filter_study(_frames(bursts), detect, model.K, model.dist, board, candidates,
                             p_reference_mm=tracker or None, reference="tracker", method=method, workers=workers)


class BurstFiles(Mapping[str, list[np.ndarray]]):
    """stop → its decoded frames, read from the files on access: the study holds one burst at a time
    (8 stops × 32 frames of 1280×960 decoded at once were 315 MB)."""

    def __init__(self, paths: Mapping[str, Sequence[Path]]) -> None:
        self._paths = {stop: list(ps) for stop, ps in paths.items()}

    def __getitem__(self, stop: str) -> list[np.ndarray]:
        return [read_image(p) for p in self._paths[stop]]

    def __iter__(self) -> Iterator[str]:
        return iter(self._paths)

    def __len__(self) -> int:
        return len(self._paths)


def _frames(bursts: Mapping[str, Sequence[Path]] | BurstFiles) -> BurstFiles:
    return bursts if isinstance(bursts, BurstFiles) else BurstFiles(bursts)
