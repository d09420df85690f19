"""Named simulated cells: scenarios (`scenario.scenario_from_dict` dicts) of set-ups that tests and studies name, each
with what makes it the cell it claims to be. Frames and units as in `scenario` (world mm, camera px).

`EYE_IN_HAND_CLOSE` is an eye-in-hand cell built as a real one is: the camera on the flange close to a large
board, the board filling about half the image. Its geometry is that of the RWHE-Calib "kuka_2" set (Ali et al.,
Sensors 19(12):2837, 2019; a KUKA arm with a 1920×1200 camera on its flange, 28 views of a 24×17 chessboard of
15 mm squares), as its own views measure it: fx ≈ 1056 px, the board centre 350–475 mm from the camera, the
board's normal 2–32° off the optical axis, the board's image 770–1100 px wide, the centre within ±25 mm of the
optical axis, and the flange turned up to 50° between views. Here: the same image and board, fx ≈ 1058 px (a
6.2 mm lens on 5.86 µm pixels), k1 k2 k3 of that camera's order, per-stop tilts 10–30°, the board centre moving
±25 mm across and ±40 mm along the line of sight; over 8 stops and seeds 0–7 the board centre is 377–465 mm from
the camera, its normal 3–33° off the optical axis, its image 790–1060 px wide. The default eye-in-hand scene
(`scenario.RobotSpec.mount`) is the eye-to-hand scene with the camera moved onto the flange: a 150 × 105 mm board
1.36–1.53 m away, 110–215 px wide in a 1280×960 image, its normal up to 60° off the axis — a camera no
eye-in-hand cell is built with (`python -m bench.eye_in_hand_cell` measures both).
"""

from __future__ import annotations

import copy
from typing import Any

from vantage.core.simulate.scenario import Scenario, scenario_from_dict

EYE_IN_HAND_CLOSE: dict[str, Any] = {
    "name": "eye-in-hand close", "notes": "eye-in-hand cell of a real arm's geometry (vantage.core.simulate.cells)",
    "camera": {"name": "sim-cam 2.3 MP 6.2 mm", "width_px": 1920, "height_px": 1200, "pixel_size_um": 5.86,
               "lens_mm": 6.2, "principal_offset_px": [3.2, -2.7], "dist": [-0.13, 0.095, 0.0, 0.0, -0.045]},
    "board": {"cols": 24, "rows": 17, "square_mm": 15.0},
    "rail": {"locations": 1, "start_mm": [0.0, -390.0, 160.0], "aim_point_mm": [10.0, 0.0, -10.0]},
    "path": {"kind": "pickplace", "stops": 8, "pick_mm": [-25.0, 40.0, -16.0], "place_mm": [25.0, -40.0, 16.0],
             "lift_mm": 20.0, "bulge_mm": 15.0, "tilt_min_deg": 10.0, "tilt_max_deg": 30.0},
    "robot": {"enabled": True, "mount": "eye_in_hand"},
}


def eye_in_hand_close(stops: int = 8, **sections: dict[str, Any]) -> Scenario:
    """`EYE_IN_HAND_CLOSE` with `stops` robot stops; `sections` (e.g. ``render={"blur_sigma_px": 1.0}``) update
    its sections field by field. Raises `InvalidInputError` naming a bad field, as `scenario_from_dict` does."""
    data = copy.deepcopy(EYE_IN_HAND_CLOSE)
    data["path"]["stops"] = stops
    for key, values in sections.items():
        data.setdefault(key, {}).update(values)
    return scenario_from_dict(data)
