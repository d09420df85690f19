"""The session's intrinsics decision (`analysis.intrinsics` of session.json) applied to solved locations.

* `per_location`: each location keeps its own calibration (the paper's method).
* `shared`: one joint calibration over the views of every image-based location; every location's poses,
  Δy and ΔY come from that one camera model.
* `file`: the model of `intrinsics.yml` (any supported format) or of the `intrinsics/` image set, with
  every view posed by solvePnP + LM under it.

In every mode each image-based location's own intrinsics are compared with the shared ones (the joint
solve, or the file's model) in units of their combined σ (`vantage.core.intrinsics.consistency`). The
results go into `LocationResult.uncertainty` (stored as `camera_location.uncertainty`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import BrokenExecutor, Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vantage.core import intrinsics as intr
from vantage.core import resampling, targets
from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions, CalibrationResult, ViewCorrespondence, calibrate
from vantage.core.camera_model import CameraModel
from vantage.core.detection import Detection
from vantage.core.result import LocationResult
from vantage.errors import CalibrationError, InvalidInputError
from vantage.services.analysis import MIN_VIEWS, verdict_dict, with_displacement
from vantage.store.results import poses as poses_of

DEFAULT_MODE = "shared"
#: Key prefix of the intrinsics image set in `detect_many` (no location label can contain "/").
INTRINSICS_KEY = "/intrinsics"


@dataclass
class SharedModel:
    """The camera model every location shares in `shared` / `file` mode, with σ (px) and its jackknife."""

    model: CameraModel
    std: dict[str, float | None]
    replicates: resampling.IntrinsicsReplicates | None
    source: str  # "joint solve over N views of K locations", "intrinsics.yml", "intrinsics/ (N images)"
    result: CalibrationResult | None = None
    #: The import's idle detection workers (a process pool), lent to the σ(ΔY) of the locations under this model
    #: when `apply_mode` runs on more than one worker; None: its threads (the figures are the same to the bit).
    tail_pool: Executor | None = field(default=None, repr=False, compare=False)
    _assessed: dict[str, Any] | None = field(default=None, init=False, repr=False, compare=False)

    def assessed(self) -> dict[str, Any]:
        """The quality verdict of the solve this model is (`verdict_dict` without notes; its σ checks with the
        resampled σ), computed once: every location under the model shares it (`_shared_verdict`)."""
        if self._assessed is None:
            assert self.result is not None  # a model calibrated from images, which the verdict is of
            self._assessed = verdict_dict(self.result, (),
                                          std_resampled=self.replicates.std if self.replicates else None)
        return self._assessed

    def as_dict(self) -> dict[str, Any]:
        """JSON-able; with the replicates' K and dist, so a stored session can be re-solved (`from_dict`)."""
        m = self.model
        r = self.replicates
        return {"fx": m.fx, "fy": m.fy, "cx": m.cx, "cy": m.cy, "skew": m.skew, "dist": m.dist.tolist(),
                "dist_model": m.dist_model, "image_size": list(m.image_size), "std": self.std,
                "std_resampled": r.as_dict() if r else None, "source": self.source,
                "replicates": None if r is None else {"K": r.K.tolist(), "dist": r.dist.tolist()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SharedModel:
        """The model `as_dict` stored (without the joint solve's views)."""
        model = CameraModel(fx=d["fx"], fy=d["fy"], cx=d["cx"], cy=d["cy"], skew=d.get("skew", 0.0),
                            dist=np.asarray(d["dist"]), dist_model=d["dist_model"], image_size=tuple(d["image_size"]))
        reps = None
        if d.get("replicates") and d.get("std_resampled"):
            sr = d["std_resampled"]
            reps = resampling.IntrinsicsReplicates(
                K=np.asarray(d["replicates"]["K"]), dist=np.asarray(d["replicates"]["dist"]),
                std={k: sr.get(k) for k in ("fx", "fy", "cx", "cy")}, n=int(sr["n"]), n_views=int(sr["n_views"]))
        return cls(model, dict(d["std"]), reps, d["source"])


def used_views(board: Board, outcome: LocationResult) -> list[ViewCorrespondence]:
    """The correspondences of the views `outcome` calibrated with (detected, not excluded), by stop."""
    return [ViewCorrespondence(v.stop, *targets.view_points(board, v.corners_px))
            for v in outcome.views if v.detected and not v.excluded and v.corners_px is not None]


def _image_based(outcomes: list[LocationResult]) -> list[LocationResult]:
    return [o for o in outcomes if o.source == "images"]


def _max_std(std: dict[str, Any], resampled: dict[str, Any] | None) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for k in ("fx", "fy", "cx", "cy"):
        a, b = std.get(k), (resampled or {}).get(k)
        out[k] = None if a is None else max(float(a), float(b)) if b is not None else float(a)
    return out


def joint_model(board: Board, outcomes: list[LocationResult], options: CalibrationOptions,
                resample: int, workers: int = 1) -> SharedModel | None:
    """The joint calibration over every image-based location's used views (None with fewer than 2 such
    locations' views in one image size — then there is nothing to share); its jackknife's replicates on
    `workers` threads (the same figures to the bit)."""
    located = _image_based(outcomes)
    sizes = {o.image_size for o in located}
    if len(sizes) > 1:
        raise InvalidInputError(f"analysis.intrinsics 'shared': locations have different image sizes "
                                f"({', '.join(f'{o.label} {o.image_size[0]}×{o.image_size[1]}' for o in located)}); "
                                "one camera gives one size")
    if not located:
        return None
    return joint_model_of(board, {o.label: used_views(board, o) for o in located}, located[0].image_size, options,
                          resample, workers)


def joint_model_of(board: Board, views: Mapping[str, Sequence[ViewCorrespondence]], image_size: tuple[int, int],
                   options: CalibrationOptions, resample: int, workers: int = 1,
                   executor: Executor | None = None) -> SharedModel:
    """`joint_model` of the used views (label → its views' corners px and board points mm, session order) of
    images of `image_size` (w, h) px: what a caller that has the views before the locations' own solves (the
    import, from its detections) can start at once; the same figures as `joint_model` of those solves.
    `executor`: a process pool whose processes take the jackknife's `workers` batches instead of threads (the
    import's idle detection workers); the same figures to the bit."""
    result = intr.joint_calibrate(views, image_size, options, board=board, workers=workers)
    reps = resampling.resample_calibration(result, resample, workers, executor) if resample else None
    n = sum(len(v) for v in views.values())
    return SharedModel(result.camera_model(), dict(result.std), reps,
                       f"joint solve over {n} views of {len(views)} location(s)", result)


def file_model(path: Path, image_size: tuple[int, int], name: str) -> SharedModel:
    """The model of an intrinsics file; its image size must equal the session's images'."""
    from vantage.core.formats import detect_format, read_model

    try:
        model = read_model(path, detect_format(path.read_bytes(), path.name))
    except InvalidInputError as exc:
        raise InvalidInputError(f"{name}: {exc}") from None
    if tuple(model.image_size) != tuple(image_size):
        raise InvalidInputError(f"{name}: the model is for {model.image_size[0]}×{model.image_size[1]} px images, "
                                f"the session's images are {image_size[0]}×{image_size[1]} px")
    return SharedModel(model, {k: None for k in ("fx", "fy", "cx", "cy")}, None, name)


def image_set_model(board: Board, detections: dict[str, Detection], image_size: tuple[int, int],
                    options: CalibrationOptions, resample: int, name: str = "intrinsics/") -> SharedModel:
    """The model of the dedicated intrinsics image set (stop → detection), with its jackknife σ."""
    sizes = {d.image_size for d in detections.values() if d.found}
    if sizes and sizes != {tuple(image_size)}:
        got = ", ".join(f"{w}×{h}" for w, h in sorted(sizes))
        raise InvalidInputError(f"{name}: images are {got} px, the session's images are "
                                f"{image_size[0]}×{image_size[1]} px")
    found = {s: d for s, d in detections.items() if d.found}
    if len(found) < MIN_VIEWS:
        raise InvalidInputError(f"{name}: the board was found in {len(found)} of {len(detections)} image(s), "
                                f"at least {MIN_VIEWS} usable views are needed (10–20 that fill the frame are best)")
    views = [ViewCorrespondence(s, *targets.view_points(board, d.corners_px)) for s, d in sorted(found.items())
             if d.corners_px is not None]
    return correspondence_set_model(board, views, image_size, options, resample, name)


def correspondence_set_model(board: Board, views: list[ViewCorrespondence], image_size: tuple[int, int],
                             options: CalibrationOptions, resample: int, name: str) -> SharedModel:
    """The model of a dedicated intrinsics set of views (corners px, board frame mm) with its jackknife."""
    try:
        result = calibrate(views, image_size, options, board=board)
    except CalibrationError as exc:
        raise InvalidInputError(f"{name}: {exc}") from None
    reps = resampling.resample_calibration(result, resample) if resample else None
    return SharedModel(result.camera_model(), dict(result.std), reps, f"{name} ({len(views)} images)", result)


def _repose(board: Board, result: LocationResult, shared: SharedModel,
            poses: dict[str, tuple[np.ndarray, np.ndarray, float, np.ndarray]]) -> LocationResult:
    """`result` under the shared model with `poses` (stop → (rvec rad, tvec mm, rms px, residuals px)),
    its Δy and ΔY recomputed."""
    m = shared.model
    views = tuple(replace(v, rvec=np.asarray(poses[v.stop][0], dtype=np.float64).reshape(3),
                          tvec_mm=np.asarray(poses[v.stop][1], dtype=np.float64).reshape(3),
                          rms_px=float(poses[v.stop][2]),
                          residuals_px=poses[v.stop][3] if v.corners_px is None
                          else targets.on_grid(v.corners_px, poses[v.stop][3]))  # NaN rows: corners not seen
                  if v.stop in poses else v for v in result.views)
    used = [v for v in views if v.stop in poses]
    rms = float(np.sqrt(np.mean([float(np.nanmean(np.sum(np.asarray(v.residuals_px) ** 2, axis=1))) for v in used])))
    model = CameraModel(fx=m.fx, fy=m.fy, cx=m.cx, cy=m.cy, dist=m.dist.copy(), dist_model=m.dist_model,
                        image_size=m.image_size, skew=m.skew, rms_px=rms, views=poses_of(used))
    return with_displacement(board, replace(result, views=views, model=model, std=dict(shared.std)))


def _delta_y_sigma(board: Board, outcome: LocationResult, shared: SharedModel | None) -> dict[str, Any]:
    return resampling.delta_y_uncertainty(*_delta_y_args(board, outcome, shared)).as_dict()


def _delta_y_args(board: Board, outcome: LocationResult, shared: SharedModel | None) -> tuple[Any, ...]:
    """The arguments of `resampling.delta_y_uncertainty` for `outcome` under `shared` (None: its own model); the
    shared jackknife's poses cut to the location's views (the rows it reads), so they travel light to a worker."""
    views = used_views(board, outcome)
    by = {v.stop: v for v in outcome.views}
    rv = np.array([by[v.name].rvec for v in views])
    tv = np.array([by[v.name].tvec_mm for v in views])
    if shared is None:  # the location's own model and its own jackknife
        reps = outcome.replicates
        K, dist = outcome.model.K, outcome.model.dist
        names = None
    else:  # the joint solve names its views label/stop (`core.intrinsics.joint_calibrate`)
        reps, K, dist = shared.replicates, shared.model.K, shared.model.dist
        names = [f"{outcome.label}{intr.SEP}{v.name}" for v in views]
        reps = _replicates_of(reps, names)
    return board, views, rv, tv, K, dist, reps, names


def _replicates_of(reps: resampling.IntrinsicsReplicates | None,
                   names: list[str]) -> resampling.IntrinsicsReplicates | None:
    """`reps` with its poses (R, t) only for the views `names` (those rows, in that order: what
    `resampling.replicate_delta_y_means` takes of them), or `reps` as it is when it lacks poses or one of them."""
    if reps is None or reps.R is None or reps.t is None or not names:
        return reps
    index = {name: i for i, name in enumerate(reps.view_names)}
    if any(name not in index for name in names):
        return reps
    rows = [index[name] for name in names]
    return replace(reps, R=reps.R[:, rows], t=reps.t[:, rows], view_names=tuple(names))


def _shared_verdict(o: LocationResult, shared: SharedModel) -> dict[str, Any]:
    """The shared model's verdict for location `o`, keeping the location's own detection notes: the joint
    solve assessed once (`SharedModel.assessed`), each location's notes added among its warnings, as
    `verdict_dict(shared.result, notes, …)` makes it."""
    base = shared.assessed()
    notes = list((o.verdict or {}).get("notes", ()))
    return {**_copied(base), "notes": notes, "warnings": [*base["warnings"], *notes]}


def _copied(value: Any) -> Any:
    """A copy of a JSON-shaped `value` (dicts and lists copied, numbers and strings shared): each location's
    verdict its own objects, at a fraction of `copy.deepcopy`'s cost."""
    if isinstance(value, dict):
        return {k: _copied(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copied(v) for v in value]
    return value


def joint_wanted(mode: str, image_based: int) -> bool:
    """Whether `apply_mode` solves the joint model in `mode` for a session with `image_based` locations solved
    from images: always in `shared`, in `per_location` as the consistency check's reference when there are at
    least two, never in `file`."""
    return mode == "shared" or (mode == "per_location" and image_based >= 2)


def apply_mode(mode: str, board: Board, outcomes: list[LocationResult], options: CalibrationOptions,
               resample: int, file_shared: SharedModel | None = None, workers: int = 1) -> list[LocationResult]:
    """`outcomes` (each from `solve_location`, its own calibration) under `mode`, in the same order.

    Every image-based result's `uncertainty` gets σ(ΔY), the mode, its own intrinsics and the consistency
    check against the shared model (the joint solve, or `file_shared`, the file's model in `file` mode);
    in `shared` and `file` mode its views are posed again under the shared model. In the other modes a
    `file_shared` is the joint solve the caller made ahead (`joint_model_of` the same used views, with
    `resample` in `shared` mode and 0 in `per_location`), used instead of solving it again.
    With `workers` > 1 the joint model's jackknife and the locations (each independent of the others once
    the shared model is known) run on that many threads; every figure is the same to the bit.
    """
    if mode not in intr.MODES:
        raise InvalidInputError(f"analysis.intrinsics must be one of {', '.join(intr.MODES)}, got {mode!r}")
    if mode == "file":
        if file_shared is None:
            raise InvalidInputError("analysis.intrinsics is 'file' but neither intrinsics.yml nor "
                                    "intrinsics/ was given")
        shared: SharedModel | None = file_shared
    else:
        # The joint solve is the reference of the consistency check in per_location mode too (no resampling
        # there: the check's σ is dominated by the location's own).
        shared = None
        if joint_wanted(mode, len(_image_based(outcomes))):
            shared = file_shared if file_shared is not None else joint_model(
                board, outcomes, options, resample if mode == "shared" else 0, workers)

    def one(o: LocationResult) -> LocationResult:
        return _under_mode(mode, board, o, shared) if o.source == "images" else o

    if workers > 1 and len(outcomes) >= 2 and shared is not None and shared.tail_pool is not None:
        return _on_pool(mode, board, outcomes, shared, shared.tail_pool)
    if workers <= 1 or len(outcomes) < 2:
        return [one(o) for o in outcomes]
    with ThreadPoolExecutor(max_workers=min(workers, len(outcomes)), thread_name_prefix="vantage-modes") as pool:
        return list(pool.map(one, outcomes))  # in order; the first failing location's error is raised


def _on_pool(mode: str, board: Board, outcomes: list[LocationResult], shared: SharedModel,
             executor: Executor) -> list[LocationResult]:
    """`apply_mode`'s locations under `shared` with each one's σ(ΔY) on `executor`'s processes, the rest here: each
    posed and its σ(ΔY) sent before the next is posed; the results in order, the first failing location's error
    raised (as `_under_mode` on threads). A pool that broke or was shut down meanwhile: σ(ΔY) computed here. So is a
    σ(ΔY) that only reads its replicates' poses (`_reads_poses`: ≈ 0.3 ms for 8 views, less than its trip to a
    worker and back); one that poses its views again under every replicate goes to the pool."""
    staged: list[Any] = []
    for o in outcomes:
        if o.source != "images":
            staged.append(o)
            continue
        try:
            posed, entries, under = _staged(mode, board, o, shared)
            args = _delta_y_args(board, posed, under)
        except Exception as exc:  # raised in the location's place below
            staged.append(exc)
            continue
        future: Future[resampling.DeltaYUncertainty] | None = None
        if not _reads_poses(args):
            try:
                future = executor.submit(resampling.delta_y_uncertainty, *args)
            except (BrokenExecutor, RuntimeError):  # broken, or shut down: here instead
                future = None
        staged.append((posed, entries, args, future))
    out: list[LocationResult] = []
    for s in staged:
        if isinstance(s, Exception):
            raise s
        if isinstance(s, LocationResult):
            out.append(s)
            continue
        posed, entries, args, future = s
        try:
            dy = future.result().as_dict() if future is not None else None
        except BrokenExecutor:
            dy = None
        out.append(posed.with_uncertainty(**{**(dy if dy is not None else
                                                resampling.delta_y_uncertainty(*args).as_dict()), **entries}))
    return out


def _reads_poses(args: tuple[Any, ...]) -> bool:
    """Whether `resampling.delta_y_uncertainty(*args)` (`_delta_y_args`) takes every view's pose under each
    replicate from the replicates (their R and t, all finite: `resampling.replicate_delta_y_means`), or has no
    replicates, rather than posing the views again under each of them."""
    _, views, _, _, _, _, reps, names = args
    if reps is None:
        return True
    if reps.R is None or reps.t is None:
        return False
    index = {name: i for i, name in enumerate(reps.view_names)}
    wanted = [v.name for v in views] if names is None else list(names)
    if not wanted or any(name not in index for name in wanted):
        return False
    rows = [index[name] for name in wanted]
    return bool(np.all(np.isfinite(reps.R[:, rows])) and np.all(np.isfinite(reps.t[:, rows])))


def _under_mode(mode: str, board: Board, o: LocationResult, shared: SharedModel | None) -> LocationResult:
    """One image-based result under `mode` and the `shared` model (`apply_mode`)."""
    posed, entries, under = _staged(mode, board, o, shared)
    return posed.with_uncertainty(**{**_delta_y_sigma(board, posed, under), **entries})


def _staged(mode: str, board: Board, o: LocationResult, shared: SharedModel | None) -> tuple[
        LocationResult, dict[str, Any], SharedModel | None]:
    """`_under_mode` but σ(ΔY): the result posed under `mode`, its other uncertainty entries (in their order, after
    σ(ΔY)'s) and the model its σ(ΔY) is under (`_delta_y_sigma`: None for its own)."""
    own: dict[str, Any] = {"fx": o.model.fx, "fy": o.model.fy, "cx": o.model.cx, "cy": o.model.cy,
           "std": dict(o.std), "std_resampled": o.uncertainty.get("std_resampled"),
           "rms_px": o.model.rms_px, "verdict": dict(o.verdict)}
    own_std = _max_std(dict(o.std), o.uncertainty.get("std_resampled"))
    check = None
    if shared is not None:
        check = intr.consistency(o.label, own, own_std, vars(shared.model),
                                 _max_std(shared.std, shared.replicates.as_dict() if shared.replicates else None))
    if mode == "shared" and shared is not None and shared.result is not None:
        poses = {stop: (r, t, vr.rms_px, vr.residuals_px) for (stop, r, t), vr in zip(
            intr.split_views(shared.result, o.label),
            [v for v in shared.result.views if v.name.startswith(o.label + intr.SEP)], strict=True)}
        o = replace(_repose(board, o, shared, poses), verdict=_shared_verdict(o, shared))
    elif mode == "file" and shared is not None:
        posed = intr.poses_under_model(used_views(board, o), shared.model.K, shared.model.dist)
        o = _repose(board, o, shared, {p.name: (p.rvec, p.tvec_mm, p.rms_px, p.residuals_px) for p in posed})
        o = replace(o, verdict=_shared_verdict(o, shared) if shared.result is not None else {})
    entries: dict[str, Any] = {
        "intrinsics_mode": mode, "intrinsics_source": "own calibration" if mode == "per_location"
        else shared.source if shared else None,
        "own_intrinsics": own, "consistency": check.as_dict() if check else None,
        "shared_intrinsics": shared.as_dict() if shared else None,
    }
    if mode != "per_location" and shared is not None:
        entries["std_resampled"] = shared.replicates.as_dict() if shared.replicates else None
    return o, entries, None if mode == "per_location" else shared
