"""A whole synthetic experiment in memory: every pose, tracker reading and vibration walk, and its images.

`build_scene(scenario, seed)` fixes all geometry and randomness (seeded, order-independent: each
image draws its noise from its own `SeedSequence(seed, spawn_key=(tag, location, stop, frame))`, so a
process pool renders the same bytes as a loop). `render_view` / `render_burst_frame` make images;
`ground_truth(scene)` is the truth behind them (written as ground_truth.json).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board, location_displacement
from vantage.core.camera_model import CameraModel
from vantage.core.simulate import bursts, geometry, render, tracker
from vantage.core.simulate.geometry import Mat4
from vantage.core.simulate.scenario import Scenario
from vantage.core.targets import kind_of
from vantage.errors import InvalidInputError

TAG_GEOMETRY, TAG_PARTIAL, TAG_TRACKER, TAG_VIBRATION, TAG_IMAGE, TAG_BURST, TAG_NOISE_MC, TAG_SPIKE = range(1, 9)


def rng_for(seed: int, *key: int) -> np.random.Generator:
    """The generator of one random quantity: independent of every other key and of evaluation order."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(key)))


@dataclass
class View:
    """One image: location `k`, stop `i`; `cam_from_board` is the pose actually rendered (4×4, mm)."""

    k: int
    i: int
    cam_from_board: Mat4
    partial: bool
    corners_in_frame: int
    clearance_px: float
    burst_shifts_px: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass
class Scene:
    """Everything fixed by a scenario and a seed, before any image is rendered."""

    scenario: Scenario
    seed: int
    model: CameraModel
    board: Board
    labels: list[str]
    d_mm: NDArray[np.float64]
    world_from_cam: list[Mat4]
    stop_ids: list[str]
    tilts_rad: NDArray[np.float64]
    world_from_board: list[Mat4]
    views: list[list[View]]
    tracker_from_world: Mat4
    smr_world: NDArray[np.float64]
    smr_tracker_true: NDArray[np.float64]
    smr_tracker: NDArray[np.float64]

    def frame_ids(self) -> list[str]:
        """Burst frame file stems, zero-padded (000, 001, …)."""
        n = self.scenario.burst.frames
        width = max(3, len(str(max(n - 1, 0))))
        return [f"{f:0{width}d}" for f in range(n)]

    def square_px(self) -> float:
        """Rough square size in px at the work area (for sub-pixel windows)."""
        depth = float(np.median([v.cam_from_board[2, 3] for row in self.views for v in row]))
        return self.model.fx * self.board.square_mm / depth


def build_scene(scenario: Scenario, seed: int) -> Scene:
    """All poses and readings of `scenario` for `seed`; raises `InvalidInputError` for a board out of frame.

    A view must keep its whole board (squares and white border) `render.frame_margin_px` inside the
    frame; views chosen by `render.partial_fraction` are instead pushed partly out (see geometry).
    """
    s = scenario
    model = geometry.camera_model(s.camera)
    board = geometry.board_of(s.board)
    d_mm = geometry.rail_distances(s.rail)
    labels = [f"LOC{k + 1}" for k in range(len(d_mm))]
    world_from_cam = [geometry.world_from_cam_at(s.rail, float(d)) for d in d_mm]
    width = max(2, len(str(s.path.stops)))
    stop_ids = [f"{i + 1:0{width}d}" for i in range(s.path.stops)]
    cam_from_world = [geometry.invert(T) for T in world_from_cam]
    limit = np.radians(s.path.max_obliquity_deg)

    def acceptable(i: int, tilt: NDArray[np.float64]) -> bool:
        T_wb = geometry.world_from_board_at(board, s.path, i, tilt)
        return all(geometry.obliquity_rad(T_cw @ T_wb, board) <= limit for T_cw in cam_from_world)

    tilts = geometry.stop_tilts(s.path, rng_for(seed, TAG_GEOMETRY), acceptable)
    world_from_board = geometry.world_from_boards(board, s.path, tilts)

    n_partial = int(round(s.render.partial_fraction * s.path.stops))
    views: list[list[View]] = []
    for k in range(len(world_from_cam)):
        partial = set(rng_for(seed, TAG_PARTIAL, k).permutation(s.path.stops)[:n_partial].tolist())
        row = []
        for i, T_wb in enumerate(world_from_board):
            cam_from_board = cam_from_world[k] @ T_wb
            clearance = geometry.frame_clearance_px(model, cam_from_board, s.board)
            if i not in partial and clearance < s.render.frame_margin_px:
                raise InvalidInputError(
                    f"{labels[k]} stop '{stop_ids[i]}': the board comes {clearance:.1f} px from the image border, "
                    f"the scenario needs {s.render.frame_margin_px:g} px (move the rail or path, or allow "
                    f"partial views with render.partial_fraction)")
            if i in partial:
                cam_from_board = geometry.push_partly_out(model, cam_from_board, s.board,
                                                          rng_for(seed, TAG_PARTIAL, k, i))
                clearance = geometry.frame_clearance_px(model, cam_from_board, s.board)
            shifts = bursts.random_walk_px(s.burst.frames, s.burst.vibration_step_px,
                                           rng_for(seed, TAG_VIBRATION, k, i))
            if s.burst.spike_rate > 0:  # its own stream: scenes without spikes render as before
                shifts = shifts + bursts.spikes_px(s.burst.frames, s.burst.spike_rate, s.burst.spike_px,
                                                   rng_for(seed, TAG_SPIKE, k, i))
            row.append(View(k, i, cam_from_board, i in partial,
                            geometry.corners_in_frame(model, cam_from_board, board), clearance, shifts))
        views.append(row)

    T_tw = tracker.tracker_from_world(s.tracker)
    p_world = tracker.smr_world(board, world_from_board, s.tracker)
    p_true, p_meas = tracker.tracker_readings(T_tw, p_world, s.tracker.noise_mm, rng_for(seed, TAG_TRACKER))
    return Scene(s, seed, model, board, labels, d_mm, world_from_cam, stop_ids, tilts, world_from_board,
                 views, T_tw, p_world, p_true, p_meas)


def measured_stops(scene: Scene) -> list[int]:
    """The stops whose tracker reading and robot pose are written. A partial view's board is shifted in its
    camera's image (a rendering device), so for a target whose partial views are used (not the chessboard,
    whose cut views the detector refuses) its stop's reading would not be of the board rendered: those
    stops get none."""
    if kind_of(scene.board) == "chessboard":
        return list(range(len(scene.stop_ids)))
    shifted = {v.i for row in scene.views for v in row if v.partial}
    return [i for i in range(len(scene.stop_ids)) if i not in shifted]


def burst_pose(scene: Scene, view: View, frame: int) -> Mat4:
    """cam_from_board of burst frame `frame` of `view`: the view's pose moved by the vibration walk."""
    return geometry.shift_in_image(scene.model, view.cam_from_board, view.burst_shifts_px[frame], scene.board)


def render_view(scene: Scene, k: int, i: int) -> NDArray[np.uint8]:
    """The (h, w) uint8 image of location `k` (0-based) at stop `i` (0-based)."""
    view = scene.views[k][i]
    s = scene.scenario
    return render.render_image(scene.model, view.cam_from_board, s.board, s.render,
                               rng_for(scene.seed, TAG_IMAGE, k, i))


def render_burst_frame(scene: Scene, k: int, i: int, frame: int) -> NDArray[np.uint8]:
    """Frame `frame` (0-based) of the burst at location `k`, stop `i`: independent noise, vibrated pose."""
    s = scene.scenario
    return render.render_image(scene.model, burst_pose(scene, scene.views[k][i], frame), s.board, s.render,
                               rng_for(scene.seed, TAG_BURST, k, i, frame))


def _pose_json(T: Mat4) -> dict[str, Any]:
    rvec, tvec = geometry.rvec_tvec(T)
    return {"matrix": T.tolist(), "rvec": rvec.tolist(), "tvec_mm": tvec.tolist()}


def burst_model(scene: Scene) -> dict[str, Any]:
    """The burst noise model and the true best N (Monte Carlo σ_c on a middle view, analytic e(N))."""
    s = scene.scenario
    k, i = len(scene.views) // 2, len(scene.stop_ids) // 2
    view = scene.views[k][i]
    signal = render.expose(render.render_reflectance(scene.model, view.cam_from_board, s.board, s.render),
                           scene.model, s.render)
    # the corners inside the image (a partial middle view has some outside, which cornerSubPix refuses)
    uv = geometry.project(scene.model, view.cam_from_board, scene.board.object_points())[
        geometry.visible_corner_ids(scene.model, view.cam_from_board, scene.board)]
    sigma_c = bursts.corner_noise_px(
        signal, uv, scene.square_px(),
        lambda img, t: render.add_noise(img, s.render, rng_for(scene.seed, TAG_NOISE_MC, t)), s.burst.noise_trials)
    step = s.burst.vibration_step_px
    levels = sorted(set(s.burst.levels))
    usable = [n for n in levels if s.burst.frames == 0 or n <= s.burst.frames] or levels
    errors = {str(n): bursts.expected_error_px(n, sigma_c, step) for n in levels}
    n_max = max(64, max(levels))
    best_any = min(range(1, n_max + 1), key=lambda n: bursts.expected_error_px(n, sigma_c, step))
    return {
        "vibration": "random walk of the board in the image, w_0 = 0 (the pose the tracker reads), "
                     "steps N(0, step² I) px per frame",
        "vibration_step_px": step,
        "corner_noise_px": sigma_c,
        "corner_noise_method": f"Monte Carlo: cornerSubPix on {s.burst.noise_trials} noise realisations of "
                               f"{scene.labels[k]} stop '{scene.stop_ids[i]}', per-axis RMS std",
        "error_model": "e2(N) = corner_noise^2/N + step^2 (N-1)(2N-1)/(6N) per axis (analytic); "
                       "expected_error_px = sqrt(2 e2(N)), 2-D RMS corner error vs the frame-0 pose",
        "expected_error_px": errors,
        "best_n": bursts.best_n(sigma_c, step, usable),
        "spike_rate": s.burst.spike_rate,
        "spike_px": s.burst.spike_px,
        **_best_filter(sigma_c, step, usable, s.burst.spike_rate, s.burst.spike_px),
        "best_n_among": usable,
        "best_n_any": best_any,
    }


def _best_filter(sigma_c: float, step: float, levels: list[int], rate: float, size: float) -> dict[str, Any]:
    """The true best temporal filter (mean or median of N) under the burst model, with the spikes."""
    errors = bursts.expected_filter_errors_px(levels, sigma_c, step, rate, size)
    best = min(errors, key=lambda k: (errors[k], k.startswith("median"), int(k.split("×")[1])))
    kind, n = best.split("×")
    return {"filter_model": "Monte Carlo of the first-order model in vantage.core.simulate.bursts (mean and "
                            "median of the first N frames; spatial filters are not modelled)",
            "expected_filter_error_px": errors, "best_filter": {"kind": kind, "n": int(n)}}


def ground_truth(scene: Scene) -> dict[str, Any]:
    """Everything behind the images, JSON-ready (lengths mm, angles radians, pixels px)."""
    s, m = scene.scenario, scene.model
    locations = []
    for k, label in enumerate(scene.labels):
        cam_from_world = geometry.invert(scene.world_from_cam[k])
        dy = geometry.location_delta_y(scene.board, cam_from_world, scene.world_from_board)
        disp = location_displacement(dy)
        views = []
        for v in scene.views[k]:
            entry = {"stop": scene.stop_ids[v.i], "cam_from_board": _pose_json(v.cam_from_board),
                     "partial": v.partial, "corners_in_frame": v.corners_in_frame,
                     "clearance_px": v.clearance_px}
            if v.partial:
                entry["visible_corner_ids"] = geometry.visible_corner_ids(m, v.cam_from_board, scene.board).tolist()
                entry["world_from_board_rendered"] = _pose_json(scene.world_from_cam[k] @ v.cam_from_board)
            if len(v.burst_shifts_px):
                entry["burst_shifts_px"] = v.burst_shifts_px.tolist()
            views.append(entry)
        locations.append({
            "label": label, "d_mm": float(scene.d_mm[k]), "reference": k == 0,
            "world_from_cam": _pose_json(scene.world_from_cam[k]), "cam_from_world": _pose_json(cam_from_world),
            "delta_y_mm": dict(zip(scene.stop_ids, dy.tolist(), strict=True)),
            "delta_y_sum_mm": disp.sum_mm, "delta_y_mean_mm": disp.mean_mm,
            "views": views,
        })
    lo, hi = float(scene.d_mm[0]), float(scene.d_mm[-1])
    roots = geometry.balanced_positions(scene.board, s.rail, scene.world_from_board, lo, hi) if hi > lo else []
    span = max(hi - lo, s.rail.length_mm)
    outside = [] if roots else geometry.balanced_positions(scene.board, s.rail, scene.world_from_board,
                                                           lo - 2 * span, hi + 2 * span, samples=601)
    centre = (lo + hi) / 2
    balanced = {
        "d_mm": min(roots, key=lambda d: abs(d - centre)) if roots else None,
        "all_d_mm": roots,
        "inside_rail": bool(roots),
        "outside_rail_d_mm": outside,
        "method": "true ΔY(d) (sum, nominal poses) sampled over the rail, zero crossings by Brent's method",
    }
    stops = [{"stop": sid, "world_from_board": _pose_json(T), "tilt_rad": scene.tilts_rad[i].tolist(),
              "smr_world_mm": scene.smr_world[i].tolist(), "smr_tracker_true_mm": scene.smr_tracker_true[i].tolist(),
              "smr_tracker_measured_mm": scene.smr_tracker[i].tolist()}
             for i, (sid, T) in enumerate(zip(scene.stop_ids, scene.world_from_board, strict=True))]
    r = s.render
    return {
        "format": "vantage-ground-truth/1",
        "seed": scene.seed,
        "conventions": "world: origin at the work-area centre, X along the rail, Y towards the work area, Z up; "
                       "camera and board frames as OpenCV; X_a = a_from_b · X_b; mm, radians, px "
                       "(pixel (0,0) = centre of the top-left pixel)",
        "scenario": s.to_dict(),
        "intrinsics": {"fx": m.fx, "fy": m.fy, "cx": m.cx, "cy": m.cy, "K": m.K.tolist(),
                       "dist": m.dist.tolist(), "dist_model": m.dist_model, "image_size": list(m.image_size)},
        "board": {"cols": scene.board.cols, "rows": scene.board.rows, "square_mm": scene.board.square_mm,
                  "width_mm": scene.board.width_mm, "height_mm": scene.board.height_mm,
                  "pairing": scene.board.pairing, "margin_mm": s.board.margin_mm},
        "stops": stops,
        "locations": locations,
        "balanced_position": balanced,
        "tracker": {"tracker_from_world": _pose_json(scene.tracker_from_world),
                    "smr_offset_board_mm": list(s.tracker.smr_offset_mm), "noise_mm": s.tracker.noise_mm},
        "noise_model": {"blur_sigma_px": r.blur_sigma_px, "exposure_dn": r.exposure_dn,
                        "shot_noise": "Gaussian, variance = gain_dn_per_e · signal (DN)",
                        "gain_dn_per_e": r.gain_dn_per_e, "read_noise_dn": r.read_noise_dn,
                        "vignetting": r.vignetting, "gradient": list(r.gradient),
                        "noise_sigma_dn_at_white": render.noise_sigma_dn(r.exposure_dn * s.board.white, r),
                        "noise_sigma_dn_at_black": render.noise_sigma_dn(r.exposure_dn * s.board.black, r)},
        "bursts": {"frames": s.burst.frames, **burst_model(scene)},
    }
