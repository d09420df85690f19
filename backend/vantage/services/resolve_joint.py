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
class JointAhead:
    """The joint model (`intrinsics.joint_model_of`) solving on `future`; `used` label → the stops and corners (px)
    of the views it was solved from, in the order `intrinsics.used_views` takes them from the own solves."""

    used: dict[str, list[tuple[str, np.ndarray]]]
    future: Future[intrinsics_svc.SharedModel]

    @classmethod
    def start(cls, pool: ThreadPoolExecutor, board: Board, located: Sequence[CameraLocation],
              wanted: Mapping[str, Sequence[str]], opts: AnalysisOptions, workers: int) -> JointAhead | None:
        """Submit to `pool` the joint solve `apply_mode` would make under `opts.intrinsics` from every image-based
        location in `located` (session order): its stored corners (px) of the views whose board was found, less
        the stops `wanted[label]` excludes, by stop (as `analysis.solve_location` orders a location's views); the
        jackknife with `opts.resample` groups in `shared` mode, none in `per_location` (as the import), its
        replicates on `workers` threads. None when that mode solves none (`file`, or one location per_location) or
        the locations' images differ in size (`apply_mode` then raises in its own place)."""
        if opts.intrinsics == "file" or not intrinsics_svc.joint_wanted(opts.intrinsics, len(located)):
            return None
        sizes = {(loc.calibration.image_width, loc.calibration.image_height) for loc in located
                 if loc.calibration is not None}
        if len(sizes) != 1 or any(loc.calibration is None for loc in located):
            return None
        used: dict[str, list[tuple[str, np.ndarray]]] = {}
        for loc in located:
            left_out = set(wanted[loc.label])
            used[loc.label] = [(v.stop_id, np.asarray(v.corners_px, dtype=np.float64).reshape(-1, 2))
                               for v in sorted(loc.views, key=lambda v: v.stop_id)
                               if v.detected and v.corners_px is not None and v.stop_id not in left_out]
        views = {label: [ViewCorrespondence(stop, *targets.view_points(board, c)) for stop, c in seen]
                 for label, seen in used.items()}
        resample = opts.resample if opts.intrinsics == "shared" else 0
        return cls(used, pool.submit(intrinsics_svc.joint_model_of, board, views, next(iter(sizes)), opts.options,
                                     resample, workers))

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
