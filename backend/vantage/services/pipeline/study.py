"""Stage `study`: a location's bursts (stop → frame files) → its `BurstStudy`: one frame-processing study,
the filter study (every candidate filter, the frame-averaging family mean×N among them) under one camera
model, each stop's burst decoded once as the study reaches it.

The paper's frame-averaging table is not a second study: it is the mean×N rows of this one
(`vantage.core.filters.averaging_of`: the same images, the same criterion, each row with its ±σ), so the
averaging table and the filter table can never disagree and the one recommendation names the filter and
its N together.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from vantage.core import filters as filt
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.location_analysis import BurstStudy
from vantage.core.registration import Method
from vantage.services.analysis import filter_study


def study(board: Board, model: CameraModel, bursts: Mapping[str, Sequence[Path]],
          tracker: Mapping[str, np.ndarray] | None, candidates: Sequence[filt.FilterSpec] = filt.DEFAULT_FILTERS,
          method: Method = "svd", workers: int = 1) -> BurstStudy:
    """The frame-processing study of one location's `bursts` (stop → its frame files, in frame order) under
    `model` (px), registered by `method` against `tracker` (stop → tracker frame, mm; None: the pose scatter
    criterion); `workers` threads detect each stop's filtered images. Its `averaging` is the mean×N family
    of the same study (`filt.averaging_of`)."""
    filters = filter_study(board, model, bursts, dict(tracker) if tracker else None, candidates,
                           method=method, workers=workers)
    return BurstStudy(filt.averaging_of(filters), filters)
