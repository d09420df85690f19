"""Frame averaging (the paper's "averaging filter") and the study that picks the number of frames N.

Frames are (H, W) or (H, W, C) images in OpenCV's pixel convention. The mean of N frames is the
per-pixel mean in float32 (`cv2.accumulate`, ≈ 3 ms for 32 frames of 1280×960; no uint8 overflow).
A burst of K frames of one stop is cut into ⌊K/N⌋ disjoint groups of N consecutive frames; frames left
over at the end are not used.

The study, per N (default 1, 2, 4, 8, 16, 32):

* corner scatter (px): RMS distance of a corner's detected position from its mean over the disjoint
  N-averages of the same stop, with the (k − 1) correction, pooled over corners and stops (for an
  isotropic per-axis noise σ this is σ·√2);
* pose scatter (mm): the same for the board centre in the camera frame (solvePnP per N-average);
* reprojection RMS (px) of the solvePnP poses;
* with tracker readings: the registration of the first N-average of every stop (the first N frames,
  as a camera running that filter would deliver) to the tracker — Ex, Ey, Ez, overall (mean ‖e‖).

Best N: with a tracker, the least overall error after registration; without, the least pose scatter
(ties to the smaller N). On a perfectly static scene scatter only falls with N, so without a tracker
the criterion favours the largest N that still gives two groups; drift or vibration in real bursts is
what makes a middle N win.

The tracker criterion compares one registration per level, and its overall error has a floor that
does not depend on N: the detector's bias (cornerSubPix on small oblique squares is off by a few
hundredths of a pixel even in noise-free images, the same in every frame, so averaging keeps it),
the calibration's error and the tracker's noise. Averaging changes only the noise on top of that. A
mean of distances moves with the noise to first order but with its variance only to second, so the
expected gain is far smaller than one burst's spread (roughly the `pose_scatter_mm` of the level).
On the simulator's default scene (4 stops, 32 frames) the mean over noise redraws falls
0.136 → 0.1325 mm from N = 1 to 32 while one draw's sd is 0.026 mm at N = 1, and the least-error N
of a single burst is N = 1 about a third of the time (tests/test_simulated_truth.py). Read the
overall errors next to the pose scatter before trusting a tracker-based best N.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.board import Board
from vantage.core.registration import Method, Registration, match_stops, register
from vantage.errors import InvalidInputError

LEVELS = (1, 2, 4, 8, 16, 32)
#: detect(frame_u8, frame_f32) -> (n_corners, 2) px in the board's object-point order, or None.
Detector = Callable[[NDArray[np.uint8], NDArray[np.float32]], "NDArray[np.float64] | None"]
_ACCUMULABLE = (np.uint8, np.uint16, np.float32)


def mean_frames(frames: Sequence[NDArray[np.generic]]) -> NDArray[np.float32]:
    """Per-pixel mean (float32, same shape) of N ≥ 1 frames of one shape (uint8, uint16 or float32).

    Sums in float32 with `cv2.accumulate` (exact for up to 65 793 uint8 frames) then divides by N.
    """
    if len(frames) == 0:
        raise InvalidInputError("averaging needs at least one frame, got none")
    first = np.asarray(frames[0])
    if first.dtype not in _ACCUMULABLE or first.ndim not in (2, 3):
        raise InvalidInputError(f"frames must be (H, W[, C]) uint8, uint16 or float32; got {first.dtype} "
                                f"{first.shape}")
    acc = np.zeros(first.shape, dtype=np.float32)
    for i, frame in enumerate(frames):
        f = np.asarray(frame)
        if f.shape != first.shape or f.dtype != first.dtype:
            raise InvalidInputError(f"frame {i} is {f.dtype} {f.shape}; expected {first.dtype} {first.shape} "
                                    "like frame 0")
        cv2.accumulate(f, acc)
    acc /= np.float32(len(frames))
    return acc


def group_burst(frames: Sequence[NDArray[np.generic]], n: int) -> list[Sequence[NDArray[np.generic]]]:
    """⌊K/n⌋ disjoint groups of `n` consecutive frames from a burst of K; the remainder is dropped."""
    if int(n) != n or n < 1:
        raise InvalidInputError(f"frames per group must be a positive integer, got {n}")
    n = int(n)
    if len(frames) < n:
        raise InvalidInputError(f"a burst of {len(frames)} frames cannot make a group of {n}")
    return [frames[i:i + n] for i in range(0, len(frames) - n + 1, n)]


def averaged_burst(frames: Sequence[NDArray[np.generic]], n: int) -> list[NDArray[np.float32]]:
    """The float32 means of the disjoint `n`-frame groups of a burst (see `group_burst`)."""
    return [mean_frames(g) for g in group_burst(frames, n)]


def to_uint8(frame_f32: NDArray[np.float32]) -> NDArray[np.uint8]:
    """Rounded, clipped uint8 copy of an averaged frame (for detectors that need 8-bit input)."""
    r = np.rint(frame_f32)  # rounded and clipped in place: one float32 temporary, not two
    np.clip(r, 0, 255, out=r)
    return r.astype(np.uint8)


@dataclass(frozen=True)
class LevelResult:
    """Study figures for one averaging level `n_frames` (module docstring for definitions).

    `groups_per_stop` maps stop → number of disjoint N-averages; `detected` counts successful
    detections over all of them. A figure is None when it cannot be formed (fewer than two detected
    groups for every stop; no tracker; fewer than 3 stops detected), and `note` says why.
    """

    n_frames: int
    groups_per_stop: dict[str, int]
    detected: int
    corner_scatter_px: float | None
    pose_scatter_mm: float | None
    reproj_rms_px: float | None
    registration: Registration | None
    note: str | None = None
    scatter_dof: int = 0


@dataclass(frozen=True)
class AveragingStudy:
    levels: tuple[LevelResult, ...]
    best_n: int | None
    criterion: str


def detect_images(images: Sequence[Callable[[], NDArray[np.float32]]], detect: Detector, board: Board, stop: str,
                  workers: int = 1, thread_name: str = "vantage-avg") -> list[NDArray[np.float64] | None]:
    """Corners (board.n_corners, 2) px, or None where not found, of each lazily built float32 image of one stop.

    `images` are called where they are detected (with `workers` > 1 in threads: OpenCV releases the GIL), so
    one image per thread exists at a time. A detector returning another corner count raises InvalidInputError.
    """

    def corners_of(make: Callable[[], NDArray[np.float32]]) -> NDArray[np.float64] | None:
        img = make()
        corners = detect(to_uint8(img), img)
        if corners is None:
            return None
        corners = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
        if corners.shape[0] != board.n_corners:
            raise InvalidInputError(f"stop {stop!r}: the detector returned {corners.shape[0]} corners, "
                                    f"board {board.cols}x{board.rows} needs {board.n_corners}")
        return corners

    if workers > 1 and len(images) > 1:
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix=thread_name) as pool:
            return list(pool.map(corners_of, images))
    return [corners_of(make) for make in images]


def seen(corners_px: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(n,) True for the corner ids a frame shows: its finite rows (a partial target view has NaN rows)."""
    return np.asarray(np.isfinite(corners_px).all(axis=1), dtype=bool)


def scatter_ss(corners: Sequence[NDArray[np.float64]]) -> tuple[float, int]:
    """(Σ squared distances px² of each group's corners from their mean, degrees of freedom) over the corner
    ids every group of a stop shows: k groups of (n, 2) px, NaN rows for ids not seen (a partial view)."""
    arr = np.array(corners)
    common = np.isfinite(arr).all(axis=(0, 2))
    arr = arr[:, common]
    return float(np.sum((arr - arr.mean(axis=0)) ** 2)), (len(corners) - 1) * int(common.sum())


def board_pose(corners_px: NDArray[np.float64], obj: NDArray[np.float64], K: NDArray[np.float64],
               dist: NDArray[np.float64], flag: int = cv2.SOLVEPNP_IPPE,
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """(rvec (3,), tvec (3,) mm, Σ squared reprojection residuals px²) of cam_from_board from `corners_px`
    (n, 2) px of the object points `obj` (n, 3) mm, camera `K` (3, 3) px and `dist` (OpenCV order); rows
    of ids not seen (NaN, a partial view) are left out."""
    keep = seen(corners_px)
    corners_px, obj = corners_px[keep], obj[keep]
    ok, rvec, tvec = cv2.solvePnP(obj, corners_px.reshape(-1, 1, 2), K, dist, flags=flag)
    if not ok:
        raise InvalidInputError("solvePnP found no board pose for a detected set of corners")
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    sq = float(np.sum((proj.reshape(-1, 2) - corners_px) ** 2))
    return rvec.reshape(3).astype(np.float64, copy=False), tvec.reshape(3).astype(np.float64, copy=False), sq


@dataclass
class _LevelSums:
    """Running sums of one averaging level over the stops seen so far."""

    groups: dict[str, int] = field(default_factory=dict)
    detected: int = 0
    corner_ss: float = 0.0
    corner_dof: int = 0
    pose_ss: float = 0.0
    pose_dof: int = 0
    reproj_ss: float = 0.0
    reproj_count: int = 0
    first_centre: dict[str, NDArray[np.float64]] = field(default_factory=dict)


def averaging_study(
    bursts: Mapping[str, Sequence[NDArray[np.uint8]]],
    detect: Detector,
    K: ArrayLike,
    dist: ArrayLike,
    board: Board,
    *,
    p_tracker_mm: Mapping[str, ArrayLike] | None = None,
    levels: Sequence[int] = LEVELS,
    pnp_flag: int = cv2.SOLVEPNP_IPPE,
    allow_degenerate: bool = False,
    workers: int = 1,
    method: Method = "svd",
) -> AveragingStudy:
    """Compare averaging levels on per-stop bursts (stop id → list of (H, W) uint8 frames of a static board).

    `detect` gets (rounded uint8 mean, float32 mean) and returns (board.n_corners, 2) px in object-point
    order, or None. `K` (3, 3) px and `dist` (OpenCV order) are the camera model used for the poses.
    `p_tracker_mm` (stop → (3,) mm, tracker frame) switches on the registration per level. A level is
    skipped (with a note) for stops whose burst is shorter than N. `method` ("svd" | "simplex") fits
    every level's registration, so all rows of one table come from the same fit. `workers` threads detect the N-averages
    of a stop concurrently (`detect` must then be thread-safe); the figures do not depend on it.
    """
    if not bursts:
        raise InvalidInputError("the averaging study needs at least one stop burst")
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    dist = np.asarray(dist, dtype=np.float64).ravel()
    ns = sorted(set(int(x) for x in levels))
    acc = {n: _LevelSums() for n in ns}
    # Stops outer, levels inner: each stop's burst is taken from `bursts` once and dropped before the next,
    # so a lazy mapping (the import reads a stop's files on access) holds one burst in memory at a time.
    for stop, frames in bursts.items():
        _add_stop(acc, stop, frames, detect, K, dist, board, pnp_flag, workers)
        del frames
    results = [_level_result(n, acc[n], bursts, p_tracker_mm, method, allow_degenerate) for n in ns]
    if p_tracker_mm is not None:
        criterion = "least overall detection error (mean ‖e‖, mm, after registration to the tracker)"
        scored = [(r.registration.overall_mm, r.n_frames) for r in results if r.registration is not None]
    else:
        criterion = "least pose scatter (RMS spread of the board centre over disjoint N-averages, mm)"
        scored = [(r.pose_scatter_mm, r.n_frames) for r in results if r.pose_scatter_mm is not None]
    best = min(scored)[1] if scored else None
    return AveragingStudy(levels=tuple(results), best_n=best, criterion=criterion)


def _add_stop(acc: dict[int, _LevelSums], stop: str, frames: Sequence[NDArray[np.uint8]], detect: Detector,
              K: NDArray[np.float64], dist: NDArray[np.float64], board: Board, pnp_flag: int, workers: int) -> None:
    """Add one stop's burst (of (H, W) uint8 frames) to every level's sums in `acc` (N → sums): each disjoint
    N-average detected, its pose solved with `K` (3, 3) px and `dist`, its board centre (camera frame, mm) kept."""
    obj = board.object_points()
    c_board = board.centre_board()
    # Every (level, group) average of this stop is detected independently: with `workers` > 1 in
    # threads (OpenCV releases the GIL), all sharing the one decoded burst.
    tasks = [(n, g, group) for n in acc if len(frames) >= n for g, group in enumerate(group_burst(frames, n))]

    found = detect_images([functools.partial(mean_frames, t[2]) for t in tasks], detect, board, stop, workers,
                          "vantage-avg")
    per_level: dict[int, list[tuple[int, NDArray[np.float64] | None]]] = {}
    for (n, g), corners in zip([t[:2] for t in tasks], found, strict=True):  # no name keeps a group alive
        per_level.setdefault(n, []).append((g, corners))
    for n in acc:
        if n not in per_level:
            continue
        a = acc[n]
        corners_k, centres_k = [], []
        a.groups[stop] = len(per_level[n])
        for g, corners in per_level[n]:
            if corners is None:
                continue
            rvec, tvec, sq = board_pose(corners, obj, K, dist, pnp_flag)
            centre = cv2.Rodrigues(rvec)[0] @ c_board + tvec
            a.detected += 1
            a.reproj_ss += sq
            a.reproj_count += int(seen(corners).sum())
            corners_k.append(corners)
            centres_k.append(centre)
            if g == 0:
                a.first_centre[stop] = centre
        k = len(corners_k)
        if k >= 2:
            ss, dof = scatter_ss(corners_k)
            a.corner_ss += ss
            a.corner_dof += dof
            pk = np.array(centres_k)
            a.pose_ss += float(np.sum((pk - pk.mean(axis=0)) ** 2))
            a.pose_dof += k - 1


def _level_result(n: int, a: _LevelSums, bursts: Mapping[str, object], p_tracker_mm: Mapping[str, ArrayLike] | None,
                  method: Method, allow_degenerate: bool) -> LevelResult:
    """Level N's row from its sums `a`: the scatters (px, mm), the reprojection RMS (px) and, with `p_tracker_mm`
    (stop → (3,) mm, tracker frame), the registration of the stops' first N-average board centres."""
    groups, detected, first_centre = a.groups, a.detected, a.first_centre
    corner_ss, corner_dof, pose_ss, pose_dof = a.corner_ss, a.corner_dof, a.pose_ss, a.pose_dof
    reproj_ss, reproj_count = a.reproj_ss, a.reproj_count
    notes = []
    if not groups:
        return LevelResult(n, {}, 0, None, None, None, None, f"no burst has {n} frames")
    short = sorted(set(bursts) - set(groups))
    if short:
        notes.append(f"stops with fewer than {n} frames left out: {short}")
    if corner_dof == 0:
        notes.append(f"no stop gave two detected {n}-frame averages, so no scatter")
    reg = None
    if p_tracker_mm is not None:
        detected_stops = [s for s in bursts if s in first_centre]
        # a stop without a reading (e.g. a view cut by the border, whose partial target the studies
        # use) is left out of the registration only, as the filter study does
        missing = [s for s in detected_stops if s not in p_tracker_mm]
        if missing:
            notes.append(f"stops without a tracker reading left out of the registration: {missing}")
        stops = [s for s in detected_stops if s in p_tracker_mm]
        if len(stops) >= 3:
            ids, c, p = match_stops(stops, [first_centre[s] for s in stops],
                                    stops, [np.asarray(p_tracker_mm[s], dtype=np.float64) for s in stops])
            reg = register(c, p, ids, method=method, allow_degenerate=allow_degenerate)
        else:
            notes.append(f"only {len(stops)} stops detected at N = {n}; registration needs 3")
    return LevelResult(
        n_frames=n, groups_per_stop=groups, detected=detected,
        corner_scatter_px=float(np.sqrt(corner_ss / corner_dof)) if corner_dof else None,
        pose_scatter_mm=float(np.sqrt(pose_ss / pose_dof)) if pose_dof else None,
        reproj_rms_px=float(np.sqrt(reproj_ss / reproj_count)) if reproj_count else None,
        registration=reg, note="; ".join(notes) or None, scatter_dof=int(pose_dof),
    )
