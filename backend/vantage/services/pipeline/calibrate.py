"""Stage `calibrate`: the per-location solves of a session under its intrinsics mode (one model per location,
one joint model, or the model of the intrinsics file / image set); px, mm, cam_from_board."""

from __future__ import annotations

from collections.abc import Sequence

from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions
from vantage.core.result import LocationResult
from vantage.services.analysis_options import IntrinsicsMode
from vantage.services.intrinsics import SharedModel, apply_mode


def calibrate(mode: IntrinsicsMode, board: Board, solved: Sequence[LocationResult], options: CalibrationOptions,
              resample: int, file_model: SharedModel | None = None, workers: int = 1) -> tuple[LocationResult, ...]:
    """`solved` (each location's own calibration, in session order) under `mode`, in the same order: in
    `shared` and `file` mode the image-based locations' views are posed again under the one model (the joint
    solve of all their views, or `file_model`); every image-based result gets σ(ΔY) and the consistency check
    against that model in its uncertainty. A calibration-file location passes through unchanged. `workers`:
    threads for the joint model's jackknife and the locations (the same figures to the bit)."""
    return tuple(apply_mode(mode, board, list(solved), options, resample, file_model, workers))
