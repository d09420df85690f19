"""Checks of a hand-eye data set before and after solving: direction and units of the robot poses, the
image↔pose pairing, rotation axes, per-stop influence, drift of the residuals and of the intrinsics. Each is a
`Check` (value, limit, action).

Frames and units as in `vantage.core.handeye`: F_i the robot's poses as read (4×4, mm), C_i = cam_from_board_i
(OpenCV camera frame, mm). The solver uses G_i = F_i (eye-to-hand) or G_i = F_i⁻¹ (eye-in-hand, the dual), and
then B·C_i = G_i·X. For two stops i, j the motions A = G_i⁻¹·G_j and M = C_i⁻¹·C_j are conjugate
(A = X·M·X⁻¹), so — the screw congruence theorem — they share the rotation angle θ and the translation
along the screw axis d = t·axis (mm): a check that needs no solve. θ is the same for F and F⁻¹ and any
unit; d is not, so d tells the direction (G = F or F⁻¹) and the units (mm or m), θ the pairing.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.handeye_motions import MIN_MOTION_DEG as MIN_MOTION_DEG  # re-exported, as the names below
from vantage.core.handeye_motions import Motions as Motions
from vantage.core.handeye_motions import Screws as Screws
from vantage.core.handeye_motions import apply_reading, pair_rows, pairs, screw_axis_residual, screw_residuals
from vantage.core.handeye_motions import axis_residual_deg as axis_residual_deg
from vantage.core.handeye_motions import motion_residuals as motion_residuals
from vantage.core.handeye_motions import pair_screws as pair_screws
from vantage.core.handeye_motions import screw as screw
from vantage.core.handeye_refine import invert

#: The declared reading is replaced when another fits this many times better (median |Δd|) …
FLIP_FACTOR = 5.0
#: … and by more than this (mm): noise alone never flips.
FLIP_FLOOR_MM = 0.5
#: Median |Δd| above this (mm) for the best reading: the robot and camera poses do not describe one rig.
MAX_PITCH_RESIDUAL_MM = 5.0
#: A shifted pairing whose median |Δθ| is this many times smaller than the recorded one is flagged …
SHIFT_FACTOR = 3.0
#: … when the recorded pairing's median |Δθ| exceeds this (deg).
SHIFT_FLOOR_DEG = 0.2
#: Relative-rotation axes closer than this (deg, sign-free) count as one axis.
AXIS_CLUSTER_DEG = 10.0
MIN_DISTINCT_AXES = 3
#: A stop whose removal moves the camera by more than this many σ (jackknife) is named as influential.
INFLUENCE_LIMIT_SIGMA = 4.0
#: Last-third mean error over first-third mean error above this: the rig drifted during capture.
DRIFT_LIMIT_RATIO = 2.0
#: Fewest stops for the drift check (three thirds of 3 stops: a third's mean of fewer is one stop's noise).
MIN_DRIFT_STOPS = 9
#: Least growth of the mean error (mm, last third − first third) the drift check warns on: under it a large
#: ratio is a small error doubling, not a rig moving.
DRIFT_MIN_GAP_MM = 0.1


@dataclass(frozen=True)
class Check:
    """One check: `name`, `status` (ok | warn | fail | fixed), `value` and `limit` as text with units, the
    `message` saying what was found and the `action` that would improve it."""

    name: str
    status: str
    value: str
    limit: str
    message: str
    action: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


#: The declared direction is replaced when the other one's axis misfit is this many times smaller …
AXIS_FLIP_FACTOR = 5.0
#: … and smaller by more than this (deg).
AXIS_FLIP_FLOOR_DEG = 0.5
#: The best direction's axis misfit above this (deg): the poses do not describe one rig.
MAX_AXIS_RESIDUAL_DEG = 5.0


@dataclass(frozen=True)
class Reading:
    """One way to read the robot file: `inverted` (G = F⁻¹: eye-in-hand with base_from_flange, or eye-to-hand
    with flange_from_base), `scale` applied to its translations (1: mm, 1000: the file was metres), and its
    misfits: median axis angle (deg, direction) and median screw-translation |Δd| (mm, units)."""

    inverted: bool
    scale: float
    axis_deg: float
    pitch_mm: float


def readings(F: NDArray[np.float64], C: NDArray[np.float64], motions: Motions | None = None) -> list[Reading]:
    """Every reading (direction × mm/m/µm scale) scored on the rotation axes and the screw translation;
    `motions` the pair screws of F and C when computed already."""
    m = motions if motions is not None else Motions(F, C)
    out = []
    for inverted in (False, True):
        axis = screw_axis_residual(m.robot(inverted, 1.0), m.camera)
        for scale in (1.0, 1000.0, 0.001):
            _, dd, _ = screw_residuals(m.robot(inverted, scale), m.camera)
            out.append(Reading(inverted, scale, axis, float(np.median(dd)) if dd.size else math.inf))
    return out


def direction_check(F: NDArray[np.float64], C: NDArray[np.float64], mount: str, mount_declared: bool,
                    units_declared: bool, motions: Motions | None = None) -> tuple[Check, str, float]:
    """(the check, the mount to solve with, the scale to apply to F's translations).

    `F` (n, 4, 4) the robot poses as read (mm as far as the reader knows), `C` (n, 4, 4) cam_from_board mm;
    `mount` as declared or defaulted. The direction comes from the axes (`axis_residual_deg`), the units
    from the screw translation. When the other direction fits `AXIS_FLIP_FACTOR` times better (and by more
    than `AXIS_FLIP_FLOOR_DEG`) it is adopted: the mount flips when it was not declared; when it was, the
    poses are taken as tool→base (the same solve: eye-in-hand on base_from_flange is eye-to-hand on
    flange_from_base). A unit that fits `FLIP_FACTOR` times better (and by > `FLIP_FLOOR_MM`) rescales,
    unless the units were declared: then the check fails. `motions`: `readings`'."""
    scored = readings(F, C, motions)
    name = "pose direction and units"
    declared_inverted = mount == "eye_in_hand"
    as_read = next(r for r in scored if r.inverted == declared_inverted and r.scale == 1.0)
    other = next(r for r in scored if r.inverted != declared_inverted and r.scale == 1.0)
    if not math.isfinite(as_read.axis_deg) and not math.isfinite(other.axis_deg):
        return (Check(name, "warn", "—", f"motions turning > {MIN_MOTION_DEG:g}°", "no two pairs of stops turn the "
                      f"camera by more than {MIN_MOTION_DEG:g}°: direction and units cannot be checked",
                      "turn the flange by 30° or more between stops, about different axes"), mount, 1.0)
    flip = (other.axis_deg * AXIS_FLIP_FACTOR < as_read.axis_deg
            and as_read.axis_deg - other.axis_deg > AXIS_FLIP_FLOOR_DEG)
    inverted = other.inverted if flip else as_read.inverted
    same_dir = [r for r in scored if r.inverted == inverted]
    unit_read = next(r for r in same_dir if r.scale == 1.0)
    unit_best = min(same_dir, key=lambda r: r.pitch_mm)
    rescale = (unit_best.scale != 1.0 and unit_read.pitch_mm > FLIP_FACTOR * unit_best.pitch_mm
               and unit_read.pitch_mm - unit_best.pitch_mm > FLIP_FLOOR_MM)
    scale = unit_best.scale if rescale else 1.0
    final = next(r for r in same_dir if r.scale == scale)
    value = (f"axis misfit {as_read.axis_deg:.3g}° as read, {other.axis_deg:.3g}° inverted; screw translation "
             f"misfit {final.pitch_mm:.3g} mm")
    limit = (f"the other direction ×{AXIS_FLIP_FACTOR:g} and > {AXIS_FLIP_FLOOR_DEG:g}° better to flip; best ≤ "
             f"{MAX_AXIS_RESIDUAL_DEG:g}° and ≤ {MAX_PITCH_RESIDUAL_MM:g} mm")
    if final.axis_deg > MAX_AXIS_RESIDUAL_DEG or final.pitch_mm > MAX_PITCH_RESIDUAL_MM:
        return (Check(name, "fail", value, limit, "no reading of the robot poses (either direction, mm or m) fits "
                      f"the camera's motions: axes off by {final.axis_deg:.3g}°, screw translations by "
                      f"{final.pitch_mm:.3g} mm", "check that each image has its own robot pose (same order, no "
                      "skipped stop) and that the poses are the flange's (or the tool's) in the robot base"),
                mount, 1.0)
    if rescale and units_declared:
        return (Check(name, "fail", value, limit, f"the robot positions fit only multiplied by {scale:g}, but their "
                      "units were declared", "fix the declared units of the pose file"), mount, 1.0)
    if not flip and not rescale:
        return (Check(name, "ok", value, limit, f"the robot poses as read ({mount}, mm) fit the camera's motions",
                      "none"), mount, 1.0)
    sentences = []
    new_mount, action = mount, "declare the pose file's units"
    if flip:
        new_mount = "eye_to_hand" if mount == "eye_in_hand" else "eye_in_hand"
        if mount_declared:
            sentences.append(f"the poses fit only inverted: they are tool→base (flange_from_base), not base→tool; "
                             f"inverted and solved {mount}")
            action = "write base→flange poses, or declare the direction the file uses"
        else:
            sentences.append(f"the poses fit {new_mount.replace('_', '-')} (the camera "
                             f"{'on the flange' if new_mount == 'eye_in_hand' else 'standing still'}), not the "
                             f"default {mount.replace('_', '-')}: solved {new_mount}")
            action = "declare robot.mount in session.json (or --mount)"
    if rescale:
        sentences.append(f"the positions fit only multiplied by {scale:g} ("
                         f"{'metres' if scale == 1000.0 else 'micrometres'} read as mm): converted")
    return Check(name, "fixed", value, limit, "; ".join(sentences), action), new_mount, scale


def pairing_check(G: NDArray[np.float64], C: NDArray[np.float64],
                  unshifted: tuple[Screws, Screws] | None = None) -> tuple[Check, int]:
    """(the check, the best shift s ∈ {−1, 0, +1}): robot pose i paired with image i + s, scored on the
    median |Δθ| (deg) of the motions. Only flagged, never applied: a shift loses a stop and has a cause.
    `unshifted`: the (robot, camera) pair screws of G and C (`pair_screws`) when computed already (the shifted
    pairings' are taken from them: the same numbers)."""
    n = len(G)
    scores: dict[int, float] = {}
    for s in (0, 1, -1):
        if n - abs(s) < 4:
            continue
        if unshifted is not None:  # a shifted set's pairs are a subset of the whole set's, in the same order
            i, j = pairs(n)
            without_first, without_last = i >= 1, j <= n - 2
            robot_rows, camera_rows = {0: (i >= 0, i >= 0), 1: (without_last, without_first),
                                       -1: (without_first, without_last)}[s]
            da, _, _ = screw_residuals(pair_rows(unshifted[0], robot_rows), pair_rows(unshifted[1], camera_rows))
        else:
            g, c = (G[:n - s], C[s:]) if s >= 0 else (G[-s:], C[:n + s])
            da, _, _ = motion_residuals(g, c)
        if da.size:
            scores[s] = float(np.median(da))
    name = "image–pose pairing"
    if 0 not in scores:
        return Check(name, "warn", "—", "—", "too few turning motions to test the pairing", "add stops"), 0
    best = min(scores, key=lambda s: scores[s])
    value = ", ".join(f"shift {s:+d}: {v:.3g}°" for s, v in sorted(scores.items()))
    limit = f"a shift ×{SHIFT_FACTOR:g} better and recorded > {SHIFT_FLOOR_DEG:g}°"
    if best != 0 and scores[0] > SHIFT_FLOOR_DEG and scores[0] > SHIFT_FACTOR * scores[best]:
        return Check(name, "fail", value, limit, f"the images fit the robot poses far better shifted by {best:+d} "
                     f"(median rotation-angle misfit {scores[best]:.3g}° against {scores[0]:.3g}° as recorded): an "
                     "image or a pose is missing or extra", f"pair image i with pose i{best:+d}: find the stop whose "
                     "detection failed or whose pose was recorded twice"), best
    return Check(name, "ok", value, limit, "the recorded pairing fits best", "none"), 0


def distinct_axes(G: NDArray[np.float64]) -> int:
    """How many distinct axes (sign-free, `AXIS_CLUSTER_DEG` apart) the relative rotations G_i⁻¹G_j turning
    more than `MIN_MOTION_DEG` have: a greedy clustering of the axes."""
    i, j = pairs(len(G))
    angle, axis, _ = screw(invert(G[i]) @ G[j])
    axes = axis[np.degrees(angle) > MIN_MOTION_DEG]
    centres: list[NDArray[np.float64]] = []
    cos_limit = math.cos(math.radians(AXIS_CLUSTER_DEG))
    for a in axes:
        if all(abs(float(a @ c)) < cos_limit for c in centres):
            centres.append(a)
            if len(centres) >= MIN_DISTINCT_AXES:
                break
    return len(centres)


#: A stop the others predict this many times worse than the median stop (leave-one-out error) is an outlier.
OUTLIER_LIMIT_RATIO = 4.0


def influence_check(stops: tuple[str, ...], loo_cam: list[NDArray[np.float64]], cam: NDArray[np.float64],
                    sd_translation_mm: NDArray[np.float64], loo_errors_mm: NDArray[np.float64] | None = None) -> Check:
    """Each stop's effect on the result: how far removing it moves the camera transform (mm, from the
    leave-one-out solutions `loo_cam`, 4×4 mm each) against a typical stop's share of the jackknife σ
    (`sd_translation_mm`), and how badly the other stops predict it (`loo_errors_mm` (n,), mm, against the
    median stop); the worst stop named."""
    if loo_errors_mm is not None and len(loo_errors_mm) > 6:
        worst = int(np.argmax(loo_errors_mm))
        med = float(np.median(loo_errors_mm))
        ratio_e = float(loo_errors_mm[worst]) / med if med > 0 else math.inf
        if ratio_e > OUTLIER_LIMIT_RATIO:
            return Check("per-stop influence", "warn", f"stop {stops[worst]}: left-out error "
                         f"{float(loo_errors_mm[worst]):.3g} mm, {ratio_e:.3g} × the median stop's",
                         f"≤ {OUTLIER_LIMIT_RATIO:g} × the median", f"the other stops predict stop {stops[worst]} "
                         "far worse than any other: its image or its robot pose is wrong",
                         f"look at stop {stops[worst]}'s image and pose; re-take it or exclude it")
    moves = np.array([float(np.linalg.norm(T[:3, 3] - cam[:3, 3])) for T in loo_cam])
    k = int(np.argmax(moves))
    # the jackknife σ of one stop's removal is σ/√(n−1) of the full set's spread; compare like with like
    n = len(stops)
    per_stop_sd = float(np.linalg.norm(sd_translation_mm)) / math.sqrt(max(n - 1, 1))
    ratio = moves[k] / per_stop_sd if per_stop_sd > 0 else math.inf
    value = f"stop {stops[k]} moves the camera {moves[k]:.3g} mm ({ratio:.3g} × a typical stop's share)"
    limit = f"≤ {INFLUENCE_LIMIT_SIGMA:g} ×"
    if ratio > INFLUENCE_LIMIT_SIGMA and n > 6:
        return Check("per-stop influence", "warn", value, limit, f"stop {stops[k]} pulls the result far more than "
                     "the others: a bad detection, a wrong pose, or a motion no other stop repeats",
                     f"look at stop {stops[k]}'s image and pose; re-take it or exclude it")
    return Check("per-stop influence", "ok", value, limit, "no stop dominates the result", "none")


def drift_check(stops: tuple[str, ...], errors_mm: NDArray[np.float64]) -> Check:
    """Mean board-centre error (mm) of the last third of the stops (capture order) over the first third's;
    `errors_mm` (n, 3) mm. It warns when the ratio exceeds `DRIFT_LIMIT_RATIO` and the error grew by more than
    `DRIFT_MIN_GAP_MM`, with at least `MIN_DRIFT_STOPS` stops; where it does not warn, its message says which of
    these held it back (a ratio over its limit is never called "no drift" without the reason)."""
    n = len(stops)
    k = max(n // 3, 1)
    norms = np.linalg.norm(errors_mm, axis=1)
    first, last = float(norms[:k].mean()), float(norms[-k:].mean())
    ratio = last / first if first > 0 else math.inf
    value = f"first third {first:.3g} mm, last third {last:.3g} mm (× {ratio:.3g})"
    limit = f"× ≤ {DRIFT_LIMIT_RATIO:g}, or a growth ≤ {DRIFT_MIN_GAP_MM:g} mm, with ≥ {MIN_DRIFT_STOPS} stops"
    if n < MIN_DRIFT_STOPS:
        return Check("drift", "ok", value, limit, f"not tested: {n} stops, needs {MIN_DRIFT_STOPS}", "none")
    if ratio <= DRIFT_LIMIT_RATIO:
        return Check("drift", "ok", value, limit, "no drift between the first and the last third of the stops",
                     "none")
    if last - first <= DRIFT_MIN_GAP_MM:
        return Check("drift", "ok", value, limit,
                     f"× {ratio:.3g} is over {DRIFT_LIMIT_RATIO:g}, but the error grew by {last - first:.3g} mm, "
                     f"under {DRIFT_MIN_GAP_MM:g} mm: not counted as drift", "none")
    return Check("drift", "warn", value, limit, "the error grows during the capture: the camera warming up, the "
                 "board or the camera mount moving", "let the camera warm up before capturing, and tighten the "
                 "mount; or calibrate from the last stops only")


@dataclass(frozen=True)
class Prepared:
    """What the checks before solving decided: the `mount` and the `scale` of the robot translations to
    solve with, the `checks` run, and `refusal` (a sentence) when the data cannot be solved."""

    mount: str
    scale: float
    checks: tuple[Check, ...]
    refusal: str | None


def prepare(F: NDArray[np.float64], C: NDArray[np.float64], mount: str, mount_declared: bool,
            units_declared: bool) -> Prepared:
    """The checks before solving (module docstring) of robot poses `F` (n, 4, 4, mm as read) and camera
    poses `C` (n, 4, 4 cam_from_board, mm): rotation axes (fewer than `MIN_DISTINCT_AXES` refused),
    direction and units (flipped or refused), pairing (flagged)."""
    axes = distinct_axes(F)
    axes_check = Check("rotation axes", "ok" if axes >= MIN_DISTINCT_AXES else "fail",
                       f"{axes}{'+' if axes >= MIN_DISTINCT_AXES else ''} distinct axes",
                       f"≥ {MIN_DISTINCT_AXES} (axes {AXIS_CLUSTER_DEG:g}° apart, motions > {MIN_MOTION_DEG:g}°)",
                       "the flange turns about enough different axes" if axes >= MIN_DISTINCT_AXES else
                       f"the flange turns about {axes} distinct ax{'is' if axes == 1 else 'es'} only (pure "
                       "translations, or a SCARA-like rotation about one axis): the camera's mount is not "
                       "determined", "none" if axes >= MIN_DISTINCT_AXES else
                       "add stops that tilt the flange by 30° or more about two more axes (roll and pitch)")
    if axes < MIN_DISTINCT_AXES:
        return Prepared(mount, 1.0, (axes_check,), axes_check.message)
    motions = Motions(F, C)
    direction, new_mount, scale = direction_check(F, C, mount, mount_declared, units_declared, motions)
    if direction.status == "fail":
        return Prepared(mount, 1.0, (axes_check, direction), direction.message)
    G = apply_reading(F, scale, new_mount == "eye_in_hand")
    pairing, _ = pairing_check(G, C, (motions.robot(new_mount == "eye_in_hand", scale), motions.camera))
    return Prepared(new_mount, scale, (axes_check, direction, pairing), None)


def after_solve(stops: tuple[str, ...], errors_mm: NDArray[np.float64], cam: NDArray[np.float64],
                loo_cam: tuple[NDArray[np.float64], ...] | None,
                sd_translation_mm: NDArray[np.float64] | None,
                loo_errors_mm: NDArray[np.float64] | None = None) -> tuple[Check, ...]:
    """The checks of a solved set: per-stop influence (with leave-one-out) and drift."""
    out = []
    if loo_cam is not None and sd_translation_mm is not None:
        out.append(influence_check(stops, list(loo_cam), cam, sd_translation_mm, loo_errors_mm))
    out.append(drift_check(stops, errors_mm))
    return tuple(out)


#: Above this mean board-centre error (mm) the data are poor whatever the checks say.
POOR_ERROR_MM = 5.0


def verdict(checks: tuple[Check, ...], overall_mm: float | None, rotation_diversity_deg: float | None,
            warnings: tuple[str, ...] = ()) -> dict[str, str]:
    """The banner: `verdict` good | insufficient motion | poor data | inconsistent poses, with `reason`
    and the one `action` that would improve it most."""
    by = {c.name: c for c in checks}

    def out(v: str, c: Check | None, reason: str = "", action: str = "") -> dict[str, str]:
        return {"verdict": v, "reason": reason or (c.message if c else ""), "action": action or (c.action if c else "")}

    for name in ("pose direction and units", "image–pose pairing"):
        if name in by and by[name].status == "fail":
            return out("inconsistent poses", by[name])
    if "rotation axes" in by and by["rotation axes"].status == "fail":
        return out("insufficient motion", by["rotation axes"])
    if rotation_diversity_deg is not None and rotation_diversity_deg < 30.0:
        return out("insufficient motion", None, f"the flange turns at most {rotation_diversity_deg:.3g}° between "
                   "stops", "add stops that tilt the flange by 30° or more")
    if overall_mm is None or not math.isfinite(overall_mm):
        return out("poor data", None, "the solve gave no finite error", "re-check the images and the poses")
    for name in ("per-stop influence", "drift", "intrinsics drift"):
        if name in by and by[name].status == "warn":
            return out("poor data", by[name])
    if overall_mm > POOR_ERROR_MM:
        return out("poor data", None, f"the mean board-centre error is {overall_mm:.3g} mm (> {POOR_ERROR_MM:g} mm)",
                   "check the camera's calibration and the robot's TCP; add stops")
    fixed = [c for c in checks if c.status == "fixed"]
    if fixed:
        return out("good", fixed[0], f"good after a correction: {fixed[0].message}", fixed[0].action)
    return out("good", None, f"mean board-centre error {overall_mm:.3g} mm; every check passed", "none needed")
