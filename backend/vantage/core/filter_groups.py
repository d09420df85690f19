"""The filter study's pass over the bursts (`vantage.core.filters.filter_study`): every candidate filter run on
disjoint groups of N consecutive frames of one stop's burst, the board detected and its pose solved in each
filtered image, and the running sums each candidate's figures are made of (`CandidateSums`).

Frames: images (H, W) of a static board; corners px (OpenCV pixel origin); board centres in the camera frame,
mm. The stop's reference corners are detected on the mean of its whole burst.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.averaging import (
    Detector,
    board_pose,
    detect_images,
    group_burst,
    mean_frames,
    scatter_ss,
    seen,
    to_uint8,
)
from vantage.core.board import Board
from vantage.core.filter_specs import FilterSpec


@dataclass
class CandidateSums:
    """What one candidate's figures are made of, summed over the stops seen so far (px, camera-frame mm)."""

    groups: int = 0
    groups_per_stop: dict[str, int] = field(default_factory=dict)
    detected: int = 0
    corner_ss: float = 0.0
    corner_dof: int = 0
    reproj_ss: float = 0.0
    reproj_count: int = 0
    pose_ss: dict[str, float] = field(default_factory=dict)  # stop → Σ‖c − c̄‖² of its group centres
    pose_dof: dict[str, int] = field(default_factory=dict)
    centres: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)  # stop → group centres, mm
    mean_corners: dict[str, NDArray[np.float64]] = field(default_factory=dict)  # stop → mean − reference, px
    short: list[str] = field(default_factory=list)  # stops with fewer frames than the candidate takes


@dataclass(frozen=True)
class Camera:
    """The location's camera model and board: `K` (3, 3) px, `dist` OpenCV order, the board's object points
    (n, 3) and centre (3,) in the board frame, mm."""

    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    obj: NDArray[np.float64]
    c_board: NDArray[np.float64]

    @classmethod
    def of(cls, K: NDArray[np.float64], dist: NDArray[np.float64], board: Board) -> Camera:
        return cls(K, dist, board.object_points(), board.centre_board())


def add_stop(sums: Mapping[FilterSpec, CandidateSums], candidates: Sequence[FilterSpec], stop: str,
             frames: Sequence[NDArray[np.generic]], detect: Detector, camera: Camera, board: Board, workers: int,
             max_groups: int) -> None:
    """Add stop `stop`'s burst (`frames`, (H, W) each) to the `sums` of each of `candidates`: its first `max_groups`
    disjoint groups filtered and detected (`detect`, on up to `workers` threads), each group's board pose
    solved with `camera`. A candidate that needs more frames than the burst has records the stop as short."""
    whole = mean_frames(frames)
    ref_corners = detect(to_uint8(whole), whole)
    del whole  # 4 bytes a pixel: not kept while the candidates' images are made and detected
    tasks = []
    for c in candidates:
        if len(frames) < c.n_frames:
            sums[c].short.append(stop)
            continue
        groups = group_burst(frames, c.n_frames)[:max_groups]
        tasks += [(c, g, group) for g, group in enumerate(groups)]

    found = detect_images([functools.partial(t[0].apply, t[2]) for t in tasks], detect, board, stop, workers,
                          "vantage-filter")
    per: dict[FilterSpec, list[tuple[int, NDArray[np.float64] | None]]] = {}
    for (c, g, _), corners in zip(tasks, found, strict=True):
        per.setdefault(c, []).append((g, corners))
    for c, views in per.items():
        _add_views(sums[c], stop, [corners for _g, corners in views], camera, ref_corners)


def _add_views(a: CandidateSums, stop: str, views: Sequence[NDArray[np.float64] | None], camera: Camera,
               ref_corners: NDArray[np.float64] | None) -> None:
    """Add one candidate's filtered images of `stop` (their corners px, None: board not found) to `a`: pose,
    reprojection, corner and pose scatter, and the mean corners' shift from `ref_corners` (px)."""
    a.groups += len(views)
    a.groups_per_stop[stop] = len(views)
    ck, pk = [], []
    for corners in views:
        if corners is None:
            continue
        rvec, tvec, sq = board_pose(corners, camera.obj, camera.K, camera.dist)
        centre = cv2.Rodrigues(rvec)[0] @ camera.c_board + tvec
        a.detected += 1
        a.reproj_ss += sq
        a.reproj_count += int(seen(corners).sum())
        ck.append(corners)
        pk.append(centre)
        a.centres.setdefault(stop, []).append(centre)
    if ck:
        a.mean_corners[stop] = np.mean(ck, axis=0)
    if len(ck) >= 2:
        ss, dof = scatter_ss(ck)
        a.corner_ss += ss
        a.corner_dof += dof
        parr = np.array(pk)
        a.pose_ss[stop] = float(np.sum((parr - parr.mean(axis=0)) ** 2))
        a.pose_dof[stop] = len(pk) - 1
    if ref_corners is not None and stop in a.mean_corners:
        a.mean_corners[stop] = a.mean_corners[stop] - np.asarray(ref_corners, dtype=np.float64)
    else:
        a.mean_corners.pop(stop, None)
