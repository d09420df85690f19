"""A re-solve's own solve of one stored image-based location: solved again from its stored corners, or, where
its views and exclusions did not change, taken from its rows (`own_solve`: SOLVED, REUSED or CHECKED)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions
from vantage.core.quality import MODEL_CHOICE
from vantage.core.result import LocationResult, ViewResult
from vantage.services import analysis
from vantage.services.solve_digest import own_solve_digest
from vantage.store.models import CameraLocation
from vantage.store.results import location_result

#: The note `analysis.solve_location` adds for excluded stops whose board was not found; it is recomputed
#: for the new exclusions, so a re-solve does not carry the old one forward.
_EXCLUDED_UNDETECTED_NOTE = "excluded, but their board was not found anyway"


@dataclass(frozen=True)
class _StoredInputs:
    """The arguments of `analysis.solve_location` for a stored image-based location: its stored corners
    (stop → (N, 2) px), the stops whose board was not found (stop → reason) and the detection notes."""

    corners: dict[str, np.ndarray]
    failures: dict[str, str]
    notes: list[str]


def _stored_inputs(location: CameraLocation) -> _StoredInputs:
    cal = location.calibration
    assert cal is not None
    corners = {v.stop_id: np.asarray(v.corners_px, dtype=np.float64) for v in location.views
               if v.detected and v.corners_px is not None}
    failures = {v.stop_id: v.failure_reason or "not found" for v in location.views if not v.detected}
    # The detection notes (board size hint, labelling margin) were made from the images at import: kept.
    notes = [n for n in (cal.verdict or {}).get("notes", []) if _EXCLUDED_UNDETECTED_NOTE not in n]
    return _StoredInputs(corners, failures, notes)


def stored_solve(board: Board, location: CameraLocation, exclude: list[str], options: CalibrationOptions,
                 resample: int, delta_y_sigma: bool = True) -> LocationResult:
    """`solve_location` of a stored image-based location from its stored corners."""
    cal = location.calibration
    assert cal is not None
    given = _stored_inputs(location)
    return analysis.solve_location(location.label, board, given.corners, (cal.image_width, cal.image_height),
                                   given.failures, options, exclude=exclude, notes=given.notes, resample=resample,
                                   delta_y_sigma=delta_y_sigma)


#: How `own_solve` came by a location's own solve (the re-solve's progress step names it).
SOLVED, REUSED, CHECKED = "solved again", "unchanged (same inputs: stored solve reused)", "unchanged (same views)"


def own_solve(board: Board, location: CameraLocation, exclude: list[str], options: CalibrationOptions,
              resample: int, changed: bool, mode: str) -> tuple[LocationResult, str]:
    """(the location's own solve, how it was had: SOLVED, REUSED or CHECKED). A location whose views and
    exclusions did not change (`changed` False) has the same own solve as when it was stored:

    * REUSED: the digest of its inputs now (`solve_digest.own_solve_digest`: corners, exclusions, options,
      resampling, code) is the one stored with its calibration: the stored own solve is taken without
      calibrating (`_reused_own_solve`).
    * CHECKED (no digest stored, as in a session stored before digests, or another one): it is solved once
      without the resampling (one calibration: the poses and corners the shared mode needs) and takes its
      stored resampled σ and verdict (`own_intrinsics`) — checked against that solve (fx, fy, cx, cy px and
      their σ must be the stored ones to the bit; otherwise, or when nothing is stored, SOLVED in full). Where
      the stored verdict says the data dropped k3 (`_k3_was_dropped`), that one calibration is the k1k2p1p2
      solve itself: `calibrate`'s second solve, which starts cold from the same corners, so the same bits,
      without the k1k2p1p2k3 solve whose outcome (k3 undetermined) the same views repeat. It has no digest
      (`own_solve_digest` None): the σ and verdict it takes as stored may be another resampling's or code's,
      so it is never reused as though its digest were proved (its rows keep no digest where they are written).

    `mode`: the session's `analysis.intrinsics`; a full solve has σ(ΔY) under the location's own model only in
    `per_location` mode, as the import (the mode's σ(ΔY) replaces it in every mode, `intrinsics.apply_mode`).
    A stored solve is reused in `per_location` mode only from rows stored in that mode (they hold its poses)."""
    own_delta_y_sigma = mode == "per_location"
    own = (location.uncertainty or {}).get("own_intrinsics")
    if changed or not own:
        return stored_solve(board, location, exclude, options, resample, delta_y_sigma=own_delta_y_sigma), SOLVED
    cal = location.calibration
    assert cal is not None
    given = _stored_inputs(location)
    digest = own_solve_digest(board, given.corners, given.failures, (cal.image_width, cal.image_height), options,
                              exclude, given.notes, resample)
    rows_fit = mode != "per_location" or (location.uncertainty or {}).get("intrinsics_mode") == "per_location"
    if digest is not None and digest == cal.own_solve_digest and own.get("verdict") is not None and rows_fit:
        return _reused_own_solve(location, own), REUSED
    if resample == 0:
        return stored_solve(board, location, exclude, options, resample, delta_y_sigma=own_delta_y_sigma), SOLVED
    quick_options = options
    if _k3_was_dropped(own, options):
        quick_options = dataclasses.replace(options, dist_model="k1k2p1p2", drop_undetermined_k3=False)
    quick = stored_solve(board, location, exclude, quick_options, 0, delta_y_sigma=False)
    m = quick.model
    if (own.get("fx"), own.get("fy"), own.get("cx"), own.get("cy")) != (m.fx, m.fy, m.cx, m.cy) or \
            own.get("std") != quick.std or own.get("verdict") is None:
        return stored_solve(board, location, exclude, options, resample, delta_y_sigma=own_delta_y_sigma), SOLVED
    # Proved equal to the stored solve in K and σ, not in what the digest covers besides (the resampled σ and the
    # verdict, taken as stored, were made with the import's resampling and code): no digest, only a full solve
    # earns one, and the next re-solve checks it again.
    return dataclasses.replace(quick, verdict=_without_stale_note(own["verdict"]), own_solve_digest=None,
                               uncertainty={**quick.uncertainty, "std_resampled": own.get("std_resampled")}), CHECKED


def _reused_own_solve(location: CameraLocation, own: dict[str, Any]) -> LocationResult:
    """The own solve of an unchanged location as the re-solve's calibrate stage reads it, from its rows,
    without calibrating: what `own_solve`'s CHECKED path gives, to the bit, for every field that stage
    reads. The own record `own` (`uncertainty.own_intrinsics`) gives fx, fy, cx, cy px, their σ, the
    resampled σ, the RMS px and the verdict; the view rows give the corners (px), the exclusions and
    the stops whose board was not found. The poses: with `intrinsics_mode` per_location the rows hold the
    own solve itself (its cam_from_board, rad and mm, and its distortion); in shared and file mode they hold
    the shared model's, which the stage replaces (it poses every used view again under the mode's model and
    reads of an own solve only its K, σ, RMS, verdict and corners), so they are left out and the distortion
    is the stored row's (the shared model's: the own one is not stored)."""
    per_location = (location.uncertainty or {}).get("intrinsics_mode") == "per_location"
    # without the shared model's poses the view rows give only their stop, state and corners (px)
    stored = location_result(location) if per_location else location_result(location, [
        ViewResult(stop=v.stop_id, detected=v.detected, failure_reason=v.failure_reason, excluded=v.excluded,
                   corners_px=None if v.corners_px is None else np.asarray(v.corners_px, np.float64).reshape(-1, 2))
        for v in location.views])
    views = tuple(v if v.detected else dataclasses.replace(v, failure_reason=v.failure_reason or "not found")
                  for v in stored.views)  # as `_stored_inputs` names a failure
    model = dataclasses.replace(stored.model, fx=own["fx"], fy=own["fy"], cx=own["cx"], cy=own["cy"],
                                rms_px=own.get("rms_px"), views=stored.model.views if per_location else [])
    return dataclasses.replace(stored, model=model, views=views, std=dict(own["std"]),
                               verdict=_without_stale_note(own["verdict"]),
                               uncertainty={"std_resampled": own.get("std_resampled"),
                                            "intrinsics_mode": "per_location", "intrinsics_source": "own calibration"})


def _without_stale_note(verdict: dict[str, Any]) -> dict[str, Any]:
    """A stored own verdict as a full solve of the unchanged location makes it now: without the note on excluded
    stops whose board was not found (`_EXCLUDED_UNDETECTED_NOTE`). Such a stop is never stored as excluded (there is
    nothing to leave out), so the exclusions of a location this re-solve does not change hold none, and its full solve
    would add no such note; every other note and warning stays, in its order."""
    def kept(items: list[Any]) -> list[Any]:
        return [n for n in items if not (isinstance(n, str) and _EXCLUDED_UNDETECTED_NOTE in n)]
    return {**verdict, **{k: kept(verdict[k]) for k in ("notes", "warnings") if k in verdict}}


def _k3_was_dropped(own: dict[str, Any], options: CalibrationOptions) -> bool:
    """Whether the stored own solve `own` (`own_intrinsics`) is the k1k2p1p2 solve `calibrate` chose under
    `options` because the views left k3 undetermined: the options let the data choose, and its verdict
    carries the model-choice notice (`quality.model_choice_check`)."""
    checks = (own.get("verdict") or {}).get("checks") or []
    return options.drop_undetermined_k3 and options.dist_model == "k1k2p1p2k3" and \
        any(c.get("name") == MODEL_CHOICE for c in checks)
