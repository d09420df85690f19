"""One recommendation from all the evidence: where to mount the camera, how sure, which N, what disagrees.

Input is plain per-location data (`LocationInput`: d, ΔY ± σ, a measured error ± σ with the name of
its source — "tracker" today, any other source such as a hand-eye error later — flags), so every source of
evidence plugs in the same way. Output (`Recommendation.as_dict`) is the report's `recommendation`:

* the position d0 (mm from the reference) with its interval, from the first estimate that exists of
  `bracket` (the zero crossing between the two locations where ΔY changes sign, σ(ΔY) of both propagated
  by Fieller, plus a curvature term from the nearest third location), `weighted_lsq` (the line weighted
  by 1/σ(ΔY)², Fieller interval) and `two_point` (the paper's reference + nearest location);
* `averaging`: the frame processing for that position, one filter and its N together (`recommend_frames`);
* `conflicts`: one sentence per disagreement in the evidence, each saying what it means for the decision
  — never empty when the evidence disagrees.

Lengths mm (d from the reference location unless a name says otherwise); σ one standard deviation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from vantage.core import prediction as pred
from vantage.core.prediction_crossing import (
    LocationSigma,
    bracket_crossing,
    fit_line_weighted,
    normal_quantile,
    two_point_crossing,
)
from vantage.errors import VantageError

BASES = ("bracket", "weighted_lsq", "two_point")
#: The stated 1σ of a measured d (mm) when the session states none: a tape or rail scale read to the
#: millimetre at the same point of the mount (README "Candidate locations": an error in d is the same error
#: in the answer), so the headline interval includes it.
D_SIGMA_MM = 1.0
#: Two measured errors closer than this many combined σ are "within the noise".
NOISE_SIGMAS = 2.0


@dataclass(frozen=True)
class FrameChoice:
    """A location's frame-processing study, decided (`vantage.core.filters.choose`): the recommended `filter`
    (its name, kind and parameters) with its `n_frames` frames per image, the candidates `within_noise` of
    the best criterion (the leader among them), whether the choice is `decisive`, and the sentence why;
    `leader`: the candidate with the least criterion (None: a study stored without it)."""

    filter: str
    kind: str
    params: tuple[tuple[str, float], ...]
    n_frames: int
    within_noise: tuple[str, ...]
    decisive: bool
    basis: str
    leader: str | None = None


@dataclass(frozen=True)
class LocationInput:
    """Everything the recommendation uses of one location.

    `d_mm`: along the rail (any origin, mm); `delta_y_mm` ± `delta_y_sigma_mm` (None: unknown); `error_mm` ±
    `error_sigma_mm` the measured detection error (None: not measured) from `error_source` ("tracker", …);
    `degenerate_registration`: the error's registration could not fix all rotations; `intrinsics_message`:
    set when the location's own intrinsics disagree with the shared model (the sentence to show);
    `frames`: its frame-processing study's choice (None: no bursts).
    """

    label: str
    d_mm: float
    delta_y_mm: float
    delta_y_sigma_mm: float | None = None
    error_mm: float | None = None
    error_sigma_mm: float | None = None
    error_source: str | None = None
    is_reference: bool = False
    degenerate_registration: bool = False
    intrinsics_message: str | None = None
    frames: FrameChoice | None = None


@dataclass
class Recommendation:
    """The decision (see the module docstring); `estimates` holds every basis that could be computed."""

    d_mm: float | None
    interval_mm: tuple[float, float] | None
    confidence: float
    basis: str | None
    nearest_location: str | None
    move_mm: float | None
    from_location: str
    averaging: dict[str, Any] | None
    conflicts: list[str]
    summary: str
    estimates: dict[str, dict[str, Any]] = field(default_factory=dict)
    d_sigma_mm: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"d_sigma_mm": self.d_sigma_mm,
            "d_mm": self.d_mm, "interval_mm": list(self.interval_mm) if self.interval_mm else None,
            "confidence": self.confidence, "basis": self.basis, "nearest_location": self.nearest_location,
            "move_mm": self.move_mm, "from_location": self.from_location, "averaging": self.averaging,
            "conflicts": list(self.conflicts), "summary": self.summary, "estimates": self.estimates,
        }


def _cm(mm: float) -> str:
    return f"{mm / 10:.1f} cm"


def _interval_text(iv: tuple[float, float] | None) -> str:
    return "unbounded" if iv is None else f"{iv[0] / 10:.1f} … {iv[1] / 10:.1f} cm"


def _estimates(locs: list[LocationInput], ref: LocationInput, confidence: float,
               notes: list[str]) -> dict[str, dict[str, Any]]:
    """Every basis that can be computed, d in mm from the reference."""
    rows = [LocationSigma(x.label, x.d_mm - ref.d_mm, x.delta_y_mm, x.delta_y_sigma_mm) for x in locs]
    out: dict[str, dict[str, Any]] = {}
    try:
        c = bracket_crossing(rows, confidence)
        if c is not None:
            out["bracket"] = {"d_mm": c.d0_mm, "interval_mm": c.interval_mm, "between": list(c.labels),
                              "model_mm": c.model_mm, "third": c.third, "noise_interval_mm": c.noise_interval_mm}
    except VantageError as exc:
        notes.append(f"bracket: {exc}")
    if len(rows) >= 3:
        sig = [r.sigma_mm for r in rows if r.sigma_mm is not None]
        try:
            if len(sig) == len(rows) and all(s > 0 for s in sig):
                w = fit_line_weighted([r.d_mm for r in rows], [r.delta_y_mm for r in rows], sig, confidence)
                out["weighted_lsq"] = {"d_mm": w.d0_mm, "interval_mm": w.d0_interval_mm(), "weighted": True,
                                       "f_mm_per_mm": w.f_mm_per_mm, "chi2": w.chi2, "dof": w.dof, "scale": w.scale}
            else:  # no σ(ΔY) stored: the ordinary line, its interval from the scatter
                f = pred.fit_line([r.d_mm for r in rows], [r.delta_y_mm for r in rows], confidence)
                out["weighted_lsq"] = {"d_mm": f.d0_mm, "interval_mm": f.d0_interval_mm(), "weighted": False,
                                       "f_mm_per_mm": f.f_mm_per_mm}
        except VantageError as exc:
            notes.append(f"least squares: {exc}")
    others = sorted((r for r in rows if r.label != ref.label), key=lambda r: abs(r.d_mm))
    if others:
        try:
            c = two_point_crossing(rows, ref.label, others[0].label, confidence)
            out["two_point"] = {"d_mm": c.d0_mm, "interval_mm": c.interval_mm, "between": list(c.labels),
                                "model_mm": c.model_mm, "third": c.third, "noise_interval_mm": c.noise_interval_mm}
        except VantageError as exc:
            notes.append(f"two-point: {exc}")
    return out


def _error_text(x: LocationInput) -> str:
    s = f" ± {x.error_sigma_mm:.3f}" if x.error_sigma_mm is not None else ""
    return f"{x.error_mm:.3f}{s} mm"


def conflicts_of(locs: list[LocationInput], ref: LocationInput, est: dict[str, dict[str, Any]], basis: str | None,
                 d_mm: float | None, interval: tuple[float, float] | None, confidence: float = 0.95) -> list[str]:
    """One sentence per disagreement in the evidence (module docstring); `d_mm` from the reference."""
    out: list[str] = []
    if len(locs) < 3:
        where = f" near {_cm(d_mm)}" if d_mm is not None else ""
        out.append(f"Only {len(locs)} location(s) measured: the straight-line model of ΔY cannot be checked and "
                   "the position rests on two points (between them the interval is all it can say: their span); "
                   f"measure a third location{where}.")
    if basis is not None and d_mm is not None:
        if interval is None:
            out.append(f"The data do not bound the optimum at {100 * confidence:.0f} %: ΔY changes too little against "
                       "its σ, or the estimate extrapolates with no third location to gauge the curvature; treat "
                       "the position as a rough guide and measure locations on both sides of it.")
        lo = min(x.d_mm for x in locs) - ref.d_mm
        hi = max(x.d_mm for x in locs) - ref.d_mm
        if d_mm < lo or d_mm > hi:
            end = min(locs, key=lambda x: x.d_mm) if d_mm < lo else max(locs, key=lambda x: x.d_mm)
            out.append(f"The optimum ({_cm(d_mm)}) lies {_cm(abs(d_mm - (end.d_mm - ref.d_mm)))} beyond {end.label}, "
                       "outside the measured rail: it is an extrapolation; measure a location near it before "
                       "mounting.")
    tp, ls = est.get("two_point"), est.get("weighted_lsq")
    if tp is not None and ls is not None and tp.get("interval_mm") and ls.get("interval_mm"):
        # The intervals compared are the ones printed with the estimates: they disagree only when they do not
        # overlap (each already holds its σ(ΔY) and, for the two-point, the curvature it cannot see).
        a, b = tp["interval_mm"], ls["interval_mm"]
        if a[1] < b[0] or b[1] < a[0]:
            pct = f"{100 * confidence:.0f} %"
            out.append(f"The paper's two-point estimate ({'–'.join(tp['between'])}: {_cm(tp['d_mm'])}, {pct} "
                       f"interval {_interval_text(tuple(a))}) and the least-squares line ({_cm(ls['d_mm'])}, "
                       f"{pct} interval {_interval_text(tuple(b))}) do not overlap: ΔY is not linear over the rail, "
                       f"so the {(basis or 'weighted_lsq').replace('_', ' ')} estimate is used.")
    measured = [x for x in locs if x.error_mm is not None]
    if len(measured) >= 2:
        best = min(measured, key=lambda x: math.inf if x.error_mm is None else x.error_mm)
        least_delta_y = min(measured, key=lambda x: abs(x.delta_y_mm))
        if best.label != least_delta_y.label:
            diff = float((least_delta_y.error_mm or 0.0) - (best.error_mm or 0.0))  # both measured
            s = [x.error_sigma_mm for x in (best, least_delta_y) if x.error_sigma_mm is not None]
            if len(s) == 2:
                comb = math.hypot(*s)
                noise = ("the difference is within the noise" if diff <= NOISE_SIGMAS * comb else
                         f"the difference is {diff / comb:.1f}σ, larger than the noise: the ΔY rule does not hold "
                         "here; check the measured errors before mounting")
            else:
                noise = "no σ is known for the errors, so it cannot be said whether the difference is noise"
            out.append(f"The measured errors ({best.error_source or 'measured'}) favour {best.label} "
                       f"({_error_text(best)}) over the ΔY optimum near {least_delta_y.label} "
                       f"({_error_text(least_delta_y)}); "
                       f"{noise}.")
    degenerate = [x.label for x in locs if x.degenerate_registration]
    if degenerate:
        out.append(f"The registration is degenerate at {', '.join(degenerate)} (the robot stops are nearly "
                   "collinear): the rotation about their line is not observable, so those measured errors "
                   "understate the real ones and the error evidence is weak.")
    for x in locs:
        if x.intrinsics_message:
            out.append(f"{x.intrinsics_message}: the intrinsics at {x.label} disagree with the shared camera "
                       "model by more than 3σ, so its ΔY may rest on the wrong camera model.")
    missing = [x.label for x in locs if x.delta_y_sigma_mm is None]
    if missing and basis is not None:
        out.append(f"No σ(ΔY) is known at {', '.join(missing)} (analysed without resampling): the interval comes "
                   "from the locations' scatter about the line only.")
    return out


def recommend_frames(locs: list[LocationInput], d_abs_mm: float) -> dict[str, Any] | None:
    """The frame processing for a camera at `d_abs_mm` (same origin as `LocationInput.d_mm`): one filter and
    its N together, from the frame-processing studies (`FrameChoice`) of the locations nearest the spot.

    The nearest studied location's choice; when the two studied locations either side of the spot choose
    differently, both are named (`from_locations`) and the choice is not decisive; when they choose the same,
    only the nearest is named and `decisive` is its own study's (its indecision is within the noise of its
    candidates, not a disagreement between the sides). None without any study."""
    studied = [x for x in locs if x.frames is not None]
    if not studied:
        return None
    first = min(studied, key=lambda x: (abs(x.d_mm - d_abs_mm), x.d_mm))
    fc = first.frames
    assert fc is not None
    out: dict[str, Any] = {
        "filter": fc.filter, "kind": fc.kind, "params": dict(fc.params), "n_frames": fc.n_frames,
        "within_noise": list(fc.within_noise), "leader": fc.leader, "from_locations": [first.label],
        "decisive": fc.decisive,
        "basis": f"at {first.label}, the studied location nearest the spot: {fc.basis}",
    }
    below = [x for x in studied if x.d_mm <= d_abs_mm]
    above = [x for x in studied if x.d_mm > d_abs_mm]
    if below and above:
        lo, hi = max(below, key=lambda x: x.d_mm), min(above, key=lambda x: x.d_mm)
        other = hi if lo is first else lo
        if other is not first and other.frames is not None:
            if other.frames.filter != fc.filter:
                out["from_locations"].append(other.label)
                out["decisive"] = False
                out["basis"] += (f"; {other.label}, on the other side of the spot, recommends {other.frames.filter} "
                                 f"({other.frames.n_frames} frame{'s' if other.frames.n_frames != 1 else ''} per "
                                 "image) instead, so the choice is not settled")
            else:
                out["basis"] += f"; {other.label}, on the other side of the spot, recommends the same"
    return out


def frames_sentence(frames: dict[str, Any]) -> str:
    """The headline's sentence of `recommend_frames`: the filter and N together, the leader by name when the
    recommendation is a cheaper candidate within its noise, what else is within the noise, and "not settled"
    only where the studied locations either side of the spot choose different filters."""
    n = frames["n_frames"]
    chosen, leader = frames["filter"], frames.get("leader")
    text = f"Process the frames with {chosen} ({n} frame{'s' if n != 1 else ''} per image"
    if leader is None:  # a study stored without its leader's name
        others = [w for w in frames.get("within_noise", []) if w != chosen]
        if others:
            text += f"; {', '.join(others)} within the leader's noise"
    else:
        others = [w for w in frames.get("within_noise", []) if w not in (chosen, leader)]
        if leader != chosen:
            text += f"; the cheapest within the noise of {leader}, the least error"
            text += f", as {', '.join(others)} {'is' if len(others) == 1 else 'are'}" if others else ""
        elif others:
            text += f"; the least error, {', '.join(others)} within its noise"
    text += ")"
    if len(frames["from_locations"]) > 1:  # two names only where the sides choose differently
        text += f", not settled between {' and '.join(frames['from_locations'])}"
    return text + "."


def with_d_sigma(d_mm: float, interval: tuple[float, float], d_sigma_mm: float,
                 confidence: float) -> tuple[float, float]:
    """`interval` (mm) around `d_mm` widened by the stated 1σ `d_sigma_mm` (mm) of the measured d: each side's
    half-width combined in quadrature with its quantile times σ_d (an error in d is the same error in d0)."""
    q = normal_quantile(confidence) * d_sigma_mm
    return (d_mm - math.hypot(d_mm - interval[0], q), d_mm + math.hypot(interval[1] - d_mm, q))


def recommend(locations: list[LocationInput], confidence: float = 0.95,
              caveats: tuple[str, ...] = (), d_sigma_mm: float = D_SIGMA_MM) -> Recommendation | None:
    """The recommendation over `locations` (module docstring), or None without a reference and one other.
    `caveats`: sentences the caller's data preparation adds (e.g. the stops some locations miss), listed first.
    `d_sigma_mm`: the stated 1σ of a measured d (mm); the headline interval includes it (`with_d_sigma`)."""
    locs = [x for x in locations if math.isfinite(x.delta_y_mm) and math.isfinite(x.d_mm)]
    ref = next((x for x in locs if x.is_reference), None)
    if ref is None or len(locs) < 2:
        return None
    notes: list[str] = []
    est = _estimates(locs, ref, confidence, notes)
    basis = next((b for b in BASES if b in est), None)
    d_mm = est[basis]["d_mm"] if basis else None
    interval = tuple(est[basis]["interval_mm"]) if basis and est[basis]["interval_mm"] else None
    if interval is not None and d_mm is not None and d_sigma_mm > 0:
        interval = with_d_sigma(d_mm, (interval[0], interval[1]), d_sigma_mm, confidence)
    conflicts = list(caveats) + conflicts_of(locs, ref, est, basis, d_mm, interval, confidence)
    if basis is None or d_mm is None:
        return Recommendation(None, None, confidence, None, None, None, ref.label, None,
                              conflicts + [f"No position can be predicted: {'; '.join(notes)}."],
                              "No recommendation: ΔY gives no zero crossing on these locations.", est)
    d_abs = ref.d_mm + d_mm
    nearest = min(locs, key=lambda x: abs(x.d_mm - d_abs))
    averaging = recommend_frames(locs, d_abs)
    words = {"bracket": f"between {' and '.join(est['bracket']['between'])} where ΔY changes sign"
             if "bracket" in est else "", "weighted_lsq": f"least-squares line over {len(locs)} locations",
             "two_point": "two-point f, the paper's way"}[basis]
    direction = "along the rail" if d_mm >= 0 else "back along the rail (before the reference)"
    with_d = f", with ± {d_sigma_mm:g} mm (1σ) for the measured d" if interval is not None and d_sigma_mm > 0 else ""
    summary = (f"Mount the camera {_cm(abs(d_mm))} from {ref.label} {direction} "
               f"({100 * confidence:.0f} % interval {_interval_text(interval)}{with_d}; {words}); "
               f"nearest measured location {nearest.label}.")
    if averaging:
        summary += f" {frames_sentence(averaging)}"
    if conflicts:
        summary += f" {len(conflicts)} caveat{'s' if len(conflicts) > 1 else ''} below."
    for e in est.values():
        if e.get("interval_mm") is not None:
            e["interval_mm"] = list(e["interval_mm"])
        if e.get("noise_interval_mm") is not None:
            e["noise_interval_mm"] = list(e["noise_interval_mm"])
    return Recommendation(d_mm=float(d_mm), interval_mm=interval, confidence=confidence, basis=basis,
                          nearest_location=nearest.label, move_mm=float(d_mm), from_location=ref.label,
                          averaging=averaging, conflicts=conflicts, summary=summary, estimates=est,
                          d_sigma_mm=d_sigma_mm)

