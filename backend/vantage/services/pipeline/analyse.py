"""`analyse`: calibrate → measure → study for the locations a use case recomputes, one `LocationAnalysis`
each. The use cases (import, extension, re-solve, added calibration) decide only which locations to
recompute and where the result goes; this module decides nothing about the database or where it runs."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vantage.core.board import Board
from vantage.core.location_analysis import LocationAnalysis
from vantage.core.result import LocationResult
from vantage.services.analysis_options import AnalysisOptions
from vantage.services.intrinsics import SharedModel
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
            on_location: Callable[[LocationAnalysis], None] | None = None,
            keep_study: Callable[[LocationAnalysis], str | None] | None = None,
            keep_handeye: Callable[[LocationResult], str | None] | None = None) -> Analysis:
    """Calibrate `solved` (each location's own solve, session order) under the session's intrinsics mode, then
    measure and study each location in `recompute` (labels; None: all) — its bursts from `bursts` (label →
    stop → frame files). `file_model`: the model of `file` mode. `progress(fraction, step)` runs over `span`;
    `on_location(analysis)` is told each finished location (the live stream). `keep_study(measured)`, when
    given, may return why the location's stored study still holds (its frames are then neither decoded nor
    studied, and its `study` is None, so the stored one stays); None runs the study. A study that runs
    records the intrinsics it used (`study_intrinsics`: fx, fy, cx, cy px, dist, their σ) in the result's
    uncertainty, which is what `keep_study` compares a later model with. `keep_handeye(calibrated)` likewise
    for the hand-eye (`handeye_intrinsics`; the location's `handeye` is then None and the stored one stays;
    not with `analysis.adjustment: joint`, which adjusts every location's hand-eye together)."""
    report = progress or (lambda fraction, step: None)
    lo, hi = span
    opts = inputs.options
    report(lo, f"intrinsics: {opts.intrinsics}")
    calibrated = calibrate(opts.intrinsics, inputs.board, solved, opts.options, opts.resample, file_model,
                           inputs.workers)
    chosen = [r for r in calibrated if recompute is None or r.label in recompute]
    measured: list[LocationAnalysis] = []
    joint = opts.adjustment == "joint" and bool(inputs.robot)
    for i, result in enumerate(chosen):
        kept = keep_handeye(result) if keep_handeye is not None and inputs.robot and not joint else None
        report(lo + (hi - lo) * i / len(chosen), f"registering {result.label}"
               + (f"; its hand-eye kept: {kept}" if kept else ""))
        located = measure(inputs.board, result, inputs.tracker, opts.registration, {} if kept else inputs.robot)
        if inputs.robot and not kept:
            located = dataclasses.replace(located, result=located.result.with_uncertainty(
                handeye_intrinsics=study_intrinsics(located.result)))
        measured.append(located)
    if joint:
        measured = _adjusted(inputs, measured)
    out: dict[str, LocationAnalysis] = {}
    for i, located in enumerate(measured):
        at = lo + (hi - lo) * i / len(chosen)
        step = (hi - lo) / len(chosen)
        frames = (bursts or {}).get(located.label)
        kept = keep_study(located) if frames and keep_study is not None else None
        if kept is not None:
            report(at + 0.2 * step, f"frame-processing study at {located.label} kept: {kept}")
        elif frames:
            report(at + 0.2 * step, f"frame-processing study at {located.label} (filters, mean×N among them)")
            located = dataclasses.replace(
                located, study=study(inputs.board, located.result.model, frames, inputs.tracker or None, opts.filters,
                                     method=opts.registration, workers=inputs.workers),
                result=located.result.with_uncertainty(study_intrinsics=study_intrinsics(located.result)))
        out[located.label] = located
        if on_location is not None:
            on_location(located)
    return Analysis({r.label: r for r in calibrated}, out)


def study_intrinsics(result: LocationResult) -> dict[str, Any]:
    """The camera model a burst study (or a hand-eye) of `result` uses: fx, fy, cx, cy (px), the distortion
    (OpenCV order) and the σ of each (px; fx…cy the larger of the covariance and the resampled σ, as the report
    prints them)."""
    m = result.model
    resampled = result.uncertainty.get("std_resampled") or {}
    std: dict[str, float | None] = {}
    for key, value in result.std.items():
        extra = resampled.get(key) if key in ("fx", "fy", "cx", "cy") else None
        std[key] = None if value is None else max(float(value), float(extra)) if extra is not None else float(value)
    return {"fx": m.fx, "fy": m.fy, "cx": m.cx, "cy": m.cy, "dist": [float(x) for x in m.dist],
            "dist_model": m.dist_model, "std": std}


def _adjusted(inputs: Inputs, measured: list[LocationAnalysis]) -> list[LocationAnalysis]:
    """`analysis.adjustment: joint`: the hand-eye numbers (eye-to-hand or eye-in-hand, the dual chain) from one
    adjustment over every corner (`services.joint_stage`; the sequential numbers are its start and fallback), with
    the tracker's readings (tracker_from_base and the SMR point as unknowns) when the session has them."""
    # here: the joint adjustment's scipy.sparse and scipy.spatial cost every importer ≈ 40 MB; a session
    # without a robot never needs them
    from vantage.services.joint_stage import adjust_measured

    adjusted = adjust_measured(inputs.board, [(m.result, m.registration, m.handeye) for m in measured],
                                           dict(inputs.robot), shared=inputs.options.intrinsics != "per_location",
                                           skew=inputs.options.skew,
                                           repeatability=getattr(inputs.robot, "repeatability", None),
                                           tracker=dict(inputs.tracker),
                                           tracker_sigma_mm=getattr(inputs.tracker, "sigma_mm", None))
    return [dataclasses.replace(m, handeye=h) for m, (_, _, h) in zip(measured, adjusted, strict=True)]
