"""Corner-level simulated sessions: the simulator's true poses projected, plus Gaussian corner noise.

Statistical tests need dozens of independent noise draws of a whole session; rendering and detecting
images for each would take minutes, so these draws add noise to the projected corners instead: 0.08 px
per axis by default, about twice what cornerSubPix leaves on the simulator's images (RMS ≈ 0.04 px).
"""

from __future__ import annotations

import numpy as np

from vantage.core.calibration import ViewCorrespondence
from vantage.core.simulate import Scene, build_scene, geometry, scenario_from_dict

CORNER_SIGMA_PX = 0.08


def scene(seed: int, **overrides: dict) -> Scene:
    """The default scenario (6 locations × 8 stops, linear path) with nested `overrides`, for `seed`."""
    return build_scene(scenario_from_dict(overrides), seed)


def draw_views(sc: Scene, k: int, noise_seed: int, sigma_px: float = CORNER_SIGMA_PX,
               fx_scale: float = 1.0) -> list[ViewCorrespondence]:
    """The views of location `k` with one draw of corner noise; `fx_scale` changes the focal length there
    (a zoom or focus change at that location)."""
    rng = np.random.default_rng([noise_seed, k])
    model = sc.model
    if fx_scale != 1.0:
        from dataclasses import replace

        model = replace(model, fx=model.fx * fx_scale, fy=model.fy * fx_scale)
    obj = sc.board.object_points()
    return [ViewCorrespondence(sc.stop_ids[v.i],
                               geometry.project(model, v.cam_from_board, obj) + rng.normal(0, sigma_px, (len(obj), 2)),
                               obj) for v in sc.views[k]]


def joint_views(sc: Scene, noise_seed: int, partial: bool = False) -> list[ViewCorrespondence]:
    """Every location's views (corners px, board mm) with one draw of corner noise each, named "k/stop" for
    one joint calibration; `partial`: every other view of the third location without its first 20 corners
    (views of unequal corner counts)."""
    from dataclasses import replace

    views = [replace(v, name=f"{k}/{v.name}") for k in range(len(sc.labels)) for v in draw_views(sc, k, noise_seed)]
    if partial:
        views = [replace(v, object_points_mm=v.object_points_mm[20:], image_points_px=v.image_points_px[20:])
                 if v.name.startswith("2/") and i % 2 else v for i, v in enumerate(views)]
    return views


def true_delta_y_mean(sc: Scene, k: int) -> float:
    """True ΔY (mean over the stops, mm) of location `k`."""
    return float(np.mean(geometry.location_delta_y(sc.board, geometry.invert(sc.world_from_cam[k]),
                                                   sc.world_from_board)))


def true_balanced_d(sc: Scene) -> float:
    """d (mm along the rail) where the true ΔY crosses zero between the first and last location."""
    roots = geometry.balanced_positions(sc.board, sc.scenario.rail, sc.world_from_board,
                                        float(sc.d_mm[0]), float(sc.d_mm[-1]))
    centre = (sc.d_mm[0] + sc.d_mm[-1]) / 2
    return float(min(roots, key=lambda d: abs(d - centre)))
