"""`analyse`: calibrate → measure → study for the locations a use case recomputes, one `LocationAnalysis`
each. The use cases (import, extension, re-solve, added calibration) decide only which locations to
recompute and where the result goes; this module decides nothing about the database or where it runs."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vantage.core.board import Board
from vantage.core.location_analysis import LocationAnalysis
from vantage.core.result import LocationResult
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.intrinsics import SharedModel
from vantage.services.joint_stage import adjust_measured
from vantage.services.pipeline.calibrate import calibrate
from vantage.services.pipeline.measure import measure
from vantage.services.pipeline.study import study

Report = Callable[[float, str], None]


@dataclass(frozen=True)
class Inputs:
    """What the stages after detection share for one session: the board (mm), the analysis options, the
    tracker readings (stop → point in the tracker frame, mm), the robot's flange poses (stop →
    base_from_flange 4×4, mm) and the threads a study may use."""

    board: Board
    options: AnalysisOptions
    tracker: Mapping[str, np.ndarray] = field(default_factory=dict)
    robot: Mapping[str, np.ndarray] = field(default_factory=dict)
    workers: int = 1


@dataclass(frozen=True)
class Analysis:
    """The output of `analyse`: every location's result under the session's intrinsics mode (`calibrated`,
    label → result, session order), and the full analysis of the recomputed ones (`locations`)."""

    calibrated: Mapping[str, LocationResult]
    locations: Mapping[str, LocationAnalysis]


def analyse(inputs: Inputs, solved: Sequence[LocationResult],
            bursts: Mapping[str, Mapping[str, Sequence[Path]]] | None = None, *,
            recompute: Collection[str] | None = None, file_model: SharedModel | None = None,
            progress: Report | None = None, span: tuple[float, float] = (0.0, 1.0),
            on_location: Callable[[LocationAnalysis], None] | None = None) -> Analysis:
    """Calibrate `solved` (each location's own solve, session order) under the session's intrinsics mode, then
    measure and study each location in `recompute` (labels; None: all) — its bursts from `bursts` (label →
    stop → frame files). `file_model`: the model of `file` mode. `progress(fraction, step)` runs over `span`;
    `on_location(analysis)` is told each finished location (the live stream)."""
    report = progress or (lambda fraction, step: None)
    lo, hi = span
    opts = inputs.options
    report(lo, f"intrinsics: {opts.intrinsics}")
    calibrated = calibrate(opts.intrinsics, inputs.board, solved, opts.options, opts.resample, file_model)
    chosen = [r for r in calibrated if recompute is None or r.label in recompute]
    measured: list[LocationAnalysis] = []
    for i, result in enumerate(chosen):
        report(lo + (hi - lo) * i / len(chosen), f"registering {result.label}")
        measured.append(measure(inputs.board, result, inputs.tracker, opts.registration, inputs.robot))
    if opts.adjustment == "joint" and inputs.robot:
        measured = _adjusted(inputs, measured)
    out: dict[str, LocationAnalysis] = {}
    for i, located in enumerate(measured):
        at = lo + (hi - lo) * i / len(chosen)
        step = (hi - lo) / len(chosen)
        frames = (bursts or {}).get(located.label)
        if frames:
            report(at + 0.2 * step, f"averaging study at {located.label}")
            filter_step = functools.partial(report, at + 0.6 * step, f"filter study at {located.label}")
            located = dataclasses.replace(located, study=study(
                inputs.board, located.result.model, frames, inputs.tracker or None, opts.filters,
                method=opts.registration, workers=inputs.workers, on_step=filter_step))
        out[located.label] = located
        if on_location is not None:
            on_location(located)
    return Analysis({r.label: r for r in calibrated}, out)


def _adjusted(inputs: Inputs, measured: list[LocationAnalysis]) -> list[LocationAnalysis]:
    """`analysis.adjustment: joint`: the hand-eye numbers (eye-to-hand or eye-in-hand, the dual chain) from one
    adjustment over every corner (`services.joint_stage`; the sequential numbers are its start and fallback)."""
    adjusted = adjust_measured(inputs.board, [(m.result, m.registration, m.handeye) for m in measured],
                                           dict(inputs.robot), shared=inputs.options.intrinsics != "per_location",
                                           skew=inputs.options.skew)
    return [dataclasses.replace(m, handeye=h) for m, (_, _, h) in zip(measured, adjusted, strict=True)]
