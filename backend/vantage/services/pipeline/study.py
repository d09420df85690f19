"""Stage `study`: a location's bursts (stop → frame files) → its `BurstStudy`, the averaging study (the mean
of N frames, N in `AVERAGING_LEVELS`) and the filter study (every candidate filter) under one camera model.

The frames are decoded once: the first study decodes each stop's burst and keeps the raw arrays in a scratch
folder (not in memory: 8 stops × 32 frames of 1280×960 are 315 MB), the second reads them back undecoded.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from vantage.core import filters as filt
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.location_analysis import BurstStudy
from vantage.core.registration import Method
from vantage.services.analysis import DecodedOnce, averaging_study, filter_study


def study(board: Board, model: CameraModel, bursts: Mapping[str, Sequence[Path]],
          tracker: Mapping[str, np.ndarray] | None, candidates: Sequence[filt.FilterSpec] = filt.DEFAULT_FILTERS,
          method: Method = "svd", workers: int = 1, scratch_dir: Path | None = None,
          on_step: Callable[[], None] | None = None) -> BurstStudy:
    """Both studies of one location's `bursts` (stop → its frame files, in frame order) under `model` (px),
    registered by `method` against `tracker` (stop → tracker frame, mm; None: the filter study's own
    reference); `workers` threads detect each stop's averages. `scratch_dir`: where the decoded frames are
    kept between the two studies (a temporary folder there, removed after; None: the system's); `on_step()`
    is called between the two studies (for progress)."""
    with tempfile.TemporaryDirectory(prefix="vantage-bursts-", dir=scratch_dir) as tmp:
        frames = DecodedOnce(bursts, Path(tmp))
        averaging = averaging_study(board, model, frames, dict(tracker) if tracker else None,
                                             method=method, workers=workers)
        if on_step is not None:
            on_step()
        filters = filter_study(board, model, frames, dict(tracker) if tracker else None, candidates,
                                        method=method, workers=workers)
    return BurstStudy(averaging, filters)
