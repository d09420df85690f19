"""The re-solve's joint model started ahead: solved from the stored corners (px) and the re-solve's exclusions on a
thread of its own while the own solves run, as the import starts it from its detections beside the last own
solves; taken only if the own solves then used exactly those views (else `intrinsics.apply_mode` solves it again).

Frames and units: corners px (OpenCV pixel centres), board frame mm.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from vantage.core import targets
from vantage.core.board import Board
from vantage.core.calibration import ViewCorrespondence
from vantage.core.result import LocationResult
from vantage.services import intrinsics as intrinsics_svc
from vantage.services.analysis_options import AnalysisOptions
from vantage.store.models import CameraLocation


@dataclass(frozen=True)
class StoredView:
    """What the joint solve reads of a stored view: its stop, whether its board was found and is excluded, its
    corners (N × 2 px, NaN rows not seen; None when not found)."""

    stop: str
    detected: bool
    excluded: bool
    corners_px: np.ndarray | None


@dataclass(frozen=True)
class StoredLocation:
    """A stored image-based location as the joint solve reads it: its label, image size (w, h) px and views."""

    label: str
    image_size: tuple[int, int] | None
    views: tuple[StoredView, ...]

    @classmethod
    def of(cls, location: CameraLocation) -> StoredLocation:
        """The location's loaded rows (its calibration's image size, its views)."""
        cal = location.calibration
        return cls(location.label, None if cal is None else (cal.image_width, cal.image_height),
                   tuple(StoredView(v.stop_id, v.detected, v.excluded,
                                    None if v.corners_px is None else np.asarray(v.corners_px, dtype=np.float64))
                         for v in location.views))


@dataclass(frozen=True)
class JointAhead:
    """The joint model (`intrinsics.joint_model_of`) solving on `future`; `used` label → the stops and corners (px)
    of the views it was solved from, in the order `intrinsics.used_views` takes them from the own solves."""

    used: dict[str, list[tuple[str, np.ndarray]]]
    future: Future[intrinsics_svc.SharedModel]

    @classmethod
    def start(cls, pool: ThreadPoolExecutor, board: Board, located: Sequence[StoredLocation],
              exclude: Mapping[str, Sequence[str]], opts: AnalysisOptions, workers: int) -> JointAhead | None:
        """Submit to `pool` the joint solve `apply_mode` would make under `opts.intrinsics` from every image-based
        location in `located` (session order): its stored corners (px) of the views whose board was found, less
        the stops `exclude[label]` names (a location not named: its stored exclusions), by stop (as
        `analysis.solve_location` orders a location's views); the jackknife with `opts.resample` groups in `shared`
        mode, none in `per_location` (as the import), its replicates on `workers` threads. None when that mode
        solves none (`file`, or one location per_location) or the locations' images differ in size (`apply_mode`
        then raises in its own place)."""
        if opts.intrinsics == "file" or not intrinsics_svc.joint_wanted(opts.intrinsics, len(located)):
            return None
        sizes = {loc.image_size for loc in located}
        if len(sizes) != 1 or None in sizes:
            return None
        used: dict[str, list[tuple[str, np.ndarray]]] = {}
        for loc in located:
            left_out = set(exclude[loc.label]) if loc.label in exclude else {v.stop for v in loc.views if v.excluded}
            used[loc.label] = [(v.stop, np.asarray(v.corners_px, dtype=np.float64).reshape(-1, 2))
                               for v in sorted(loc.views, key=lambda v: v.stop)
                               if v.detected and v.corners_px is not None and v.stop not in left_out]
        views = {label: [ViewCorrespondence(stop, *targets.view_points(board, c)) for stop, c in seen]
                 for label, seen in used.items()}
        resample = opts.resample if opts.intrinsics == "shared" else 0
        size = next(iter(sizes))
        assert size is not None
        return cls(used, pool.submit(intrinsics_svc.joint_model_of, board, views, size, opts.options, resample,
                                     workers))

    def model(self, outcomes: Sequence[LocationResult]) -> intrinsics_svc.SharedModel | None:
        """The joint model, if the own solves `outcomes` (session order) used the views it was solved from, stop
        for stop and corner for corner; None otherwise or if it failed (`apply_mode` then solves it again)."""
        seen = {o.label: [(v.stop, v.corners_px) for v in o.views if v.detected and not v.excluded
                          and v.corners_px is not None] for o in outcomes if o.source == "images"}
        same = list(seen) == list(self.used) and all(
            len(seen[label]) == len(views) and all(
                a == b and np.array_equal(np.asarray(c, dtype=np.float64).reshape(-1, 2), d, equal_nan=True)
                for (a, c), (b, d) in zip(seen[label], views, strict=True))
            for label, views in self.used.items())
        if not same or self.future.exception() is not None:
            return None
        return self.future.result()
