"""Per-location details the session page shows beyond the stored figures: the quality checks judged with
today's wording and limits, what the tracker registration's geometry allows, and which calibration formats
can carry the location's camera model.

Units as in the report: lengths mm, angles degrees, pixel values px.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Any

import numpy as np

from vantage.core import quality
from vantage.core import registration as reg_core
from vantage.core.formats import FORMATS, differences, read_model, write_model
from vantage.errors import InvalidInputError
from vantage.store.models import Calibration, CameraLocation, Registration
from vantage.store.results import stored_model


def calibration_checks(cal: Calibration, n_views: int,
                       std_resampled: Mapping[str, Any] | None = None) -> dict[str, Any] | None:
    """The quality checks of an image calibration judged now from its stored figures (RMS px, fx…cy and
    their σ px, coverage counts, views used), so stored sessions read with the current messages.

    ``{"status": "good" | "advice" | "bad", "checks": [...], "warnings": [...]}``: "bad" when a limit (RMS,
    3σ of f and c) fails, "advice" when only recommendations (coverage, number of views) are not met.
    None for an imported calibration (no figures to judge). `std_resampled` (px, the location's jackknife σ
    of the model in use): the σ checks use the larger of it and the stored analytic σ.
    """
    stored = cal.verdict or {}
    if not stored.get("checks") or cal.rms_px is None:
        return None
    counts = stored.get("coverage_counts")
    params = {"fx": cal.fx, "fy": cal.fy, "cx": cal.cx, "cy": cal.cy}
    checks = quality.judge(cal.rms_px, params, {k: cal.std.get(k) for k in params},
                           None if counts is None else np.asarray(counts, dtype=np.int64), n_views,
                           std_resampled={k: v for k, v in (std_resampled or {}).items() if k in params})
    checks += quality.stored_notices(stored["checks"])
    statuses = {c.status for c in checks}
    status = "bad" if "bad" in statuses else ("advice" if "advice" in statuses else "good")
    return {
        "status": status,
        "checks": [{"name": c.name, "kind": c.kind, "status": c.status, "value": c.value, "threshold": c.threshold,
                    "message": c.message, "action": c.action} for c in checks],
        "warnings": list(stored.get("warnings", [])),
    }


def registration_geometry(reg: Registration) -> dict[str, Any]:
    """What the stops' spread allows: s2/s1 against the collinearity limit with a sentence, and the standard
    deviation (degrees) of the least determined rotation (about the stops' main line; None when degenerate
    or with 3 stops)."""
    sv = reg.singular_values
    if len(sv) != 3:
        return {"collinearity_ratio": None, "collinear_limit": reg_core.COLLINEAR_RATIO, "weak_rotation_sd_deg": None,
                "geometry_note": "The singular values of the stops were not stored with this registration."}
    ratio, note = reg_core.collinearity(sv)
    errors = [[s["ex_mm"], s["ey_mm"], s["ez_mm"]] for s in reg.per_stop]
    sd = None if reg.degenerate or not errors else reg_core.weak_rotation_sd_deg(errors, sv)
    return {"collinearity_ratio": ratio, "collinear_limit": reg_core.COLLINEAR_RATIO, "geometry_note": note,
            "weak_rotation_sd_deg": sd}


def export_formats(location: CameraLocation, board: Any) -> list[dict[str, Any]]:
    """For each calibration format: whether it can carry this location's model (`ok`), why not (`reason`,
    the writer's own refusal), and what a file of it loses on reading back (`loses`, e.g. the per-view
    extrinsics). Empty when the location has no calibration. Computed by writing and reading back each
    format (≈ 10 ms a location), remembered per model and board."""
    if location.calibration is None:
        return []
    model = stored_model(location)
    key = (tuple(FORMATS), repr(board), model.fx, model.fy, model.cx, model.cy, model.skew, tuple(np.ravel(model.dist)),
           model.dist_model, tuple(model.image_size), model.rms_px,
           tuple((v.name, tuple(np.ravel(v.rvec)), tuple(np.ravel(v.tvec_mm)), v.rms_px) for v in model.views))
    with _EXPORT_LOCK:
        found = _EXPORT_CACHE.get(key)
    if found is None:
        found = _export_formats(model, board)
        with _EXPORT_LOCK:  # requests build reports on several threads
            if len(_EXPORT_CACHE) >= _EXPORT_CACHE_SIZE:
                _EXPORT_CACHE.pop(next(iter(_EXPORT_CACHE)))  # the oldest entry
            _EXPORT_CACHE[key] = found
    return [dict(f, loses=list(f["loses"])) for f in found]


#: export_formats' answers by model and board (insertion order: the oldest goes first when it is full).
_EXPORT_CACHE: dict[tuple[object, ...], tuple[dict[str, Any], ...]] = {}
_EXPORT_CACHE_SIZE = 512
_EXPORT_LOCK = threading.Lock()


def _export_formats(model: Any, board: Any) -> tuple[dict[str, Any], ...]:
    out: list[dict[str, Any]] = []
    for fmt in FORMATS:
        try:
            text = write_model(model, fmt, board=board)
        except InvalidInputError as exc:
            out.append({"format": fmt, "ok": False, "reason": str(exc), "loses": ()})
            continue
        try:
            loses = tuple(differences(model, read_model(text.encode(), fmt)))
        except InvalidInputError as exc:  # a writer whose output does not read back is a bug; say so
            loses = (f"the file does not read back: {exc}",)
        out.append({"format": fmt, "ok": True, "reason": None, "loses": loses})
    return tuple(out)
