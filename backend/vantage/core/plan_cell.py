"""A planner's cell file (CELL.json): a simulator scenario plus the candidates and the noise to assume.

CELL.json is a scenario file (any subset of the fields of `vantage.core.simulate.scenario`, defaults
as there; `vantage simulate --scenario CELL.json` reads the same file and ignores the keys below) plus:

    "candidates": {"rail": {"start_mm": [x, y, z], "direction": [1, 0, 0], "length_mm": 1330, "step_mm": 50}}
               or {"grid": {"x_mm": [from, to, step], "y_mm": [from, to, step], "z_mm": [from, to, step]}},
    "corner_noise_px": 0.02, "averaging_n": 1,
    "intrinsics": "shared" | "per_location" | "known",
    "visibility": {"margin_px": …, "max_obliquity_deg": …, "min_square_px": 8, "min_stops": 4}

Candidates are optical-centre positions in the scenario's world frame (mm), each aimed by the
scenario's `rail.aim` rule (`point`: looks at `rail.aim_point_mm`; `fixed`: `rail.fixed_rzyx_deg`).
Without `candidates` the scenario's own rail locations are the candidates. `corner_noise_px` (σ per
image axis, px) defaults to `DEFAULT_CORNER_NOISE_PX`; `visibility.margin_px` and `max_obliquity_deg`
default to the scenario's `render.frame_margin_px` and `path.max_obliquity_deg`. The robot's stops
are the scenario's for a seed (the tilts are drawn as `vantage simulate --seed` draws them). Unknown
fields and out-of-range values raise `InvalidInputError` naming the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vantage.core import planner
from vantage.core.rotation import matrix_from_zyx
from vantage.core.simulate import geometry, tracker
from vantage.core.simulate.scenario import PLANNER_KEYS, Scenario, scenario_from_dict
from vantage.core.simulate.scene import TAG_GEOMETRY, rng_for
from vantage.errors import DegenerateGeometryError, InvalidInputError, quoted

#: σ per image axis, px: Vantage's detector on the simulator's default rendering (reprojection RMS
#: 0.030 px over both axes at the default scene's six locations, i.e. ≈ 0.021 px per axis after the
#: solver's degrees of freedom). Real cameras: take it from a session (`vantage plan --session`).
DEFAULT_CORNER_NOISE_PX = 0.021


@dataclass(frozen=True)
class CellFile:
    """A parsed cell: the scenario and the planner's own settings (module docstring)."""

    scenario: Scenario
    candidates: dict[str, Any] | None
    noise: planner.NoiseModel
    limits: planner.VisibilityLimits


def _number(value: Any, name: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidInputError(f"cell field {name} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise InvalidInputError(f"cell field {name} must be positive, got {value!r}")
    if nonneg and not value >= 0:
        raise InvalidInputError(f"cell field {name} must not be negative, got {value!r}")
    return float(value)


def _vector(value: Any, name: str, n: int) -> list[float]:
    if not isinstance(value, list) or len(value) != n:
        raise InvalidInputError(f"cell field {name} must be a list of {n} numbers, got {value!r}")
    return [_number(v, f"{name}[{i}]") for i, v in enumerate(value)]


def _unknown(where: str, key: str, known: tuple[str, ...]) -> InvalidInputError:
    """The error for an unknown key `key` at `where` (dotted; '' at the top level): the keys known there,
    and the closest of them when the key looks like a typo of one (difflib's ratio ≥ 0.6)."""
    field = f"{where}.{key}" if where else key
    close = difflib.get_close_matches(key, known, n=1) if isinstance(key, str) else []
    hint = f"did you mean {close[0]}? " if close else ""
    return InvalidInputError(f"unknown cell field {quoted(field)} ({hint}known here: {', '.join(known)})")


def _object(value: Any, name: str, known: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise InvalidInputError(f"cell field {name} must be an object, got {value!r}")
    for key in value:
        if key not in known:
            raise _unknown(name, key, known)
    return value


#: The top-level keys of a cell file: the planner's own first, then the scenario's sections.
CELL_KEYS = PLANNER_KEYS + tuple(f.name for f in dataclasses.fields(Scenario))


def _candidates(value: Any) -> dict[str, Any]:
    c = _object(value, "candidates", ("rail", "grid"))
    if len(c) != 1:
        raise InvalidInputError("cell field candidates needs exactly one of 'rail' or 'grid'")
    if "rail" in c:
        r = _object(c["rail"], "candidates.rail", ("start_mm", "direction", "length_mm", "step_mm"))
        for key in ("start_mm", "direction", "length_mm", "step_mm"):
            if key not in r:
                raise InvalidInputError(f"cell field candidates.rail.{key} is required")
        rail: dict[str, Any] = {"start_mm": _vector(r["start_mm"], "candidates.rail.start_mm", 3),
                "direction": _vector(r["direction"], "candidates.rail.direction", 3),
                "length_mm": _number(r["length_mm"], "candidates.rail.length_mm", nonneg=True),
                "step_mm": _number(r["step_mm"], "candidates.rail.step_mm", positive=True)}
        if np.linalg.norm(rail["direction"]) < 1e-9:
            raise InvalidInputError("cell field candidates.rail.direction must not be the zero vector")
        return {"rail": rail}
    g = _object(c["grid"], "candidates.grid", ("x_mm", "y_mm", "z_mm"))
    grid = {}
    for key in ("x_mm", "y_mm", "z_mm"):
        if key not in g:
            raise InvalidInputError(f"cell field candidates.grid.{key} is required ([from, to, step], mm)")
        lo, hi, step = _vector(g[key], f"candidates.grid.{key}", 3)
        if hi < lo:
            raise InvalidInputError(f"cell field candidates.grid.{key}: 'to' ({hi}) is below 'from' ({lo})")
        if not step > 0:
            raise InvalidInputError(f"cell field candidates.grid.{key}: step must be positive, got {step}")
        grid[key] = [lo, hi, step]
    return {"grid": grid}


def _steps(span: float, step: float) -> float:
    """Samples from 0 to `span` every `step` (both ends included), as a float: it may be astronomically large."""
    ratio = span / step
    return float(math.floor(ratio + 1e-9) + 1) if math.isfinite(ratio) else math.inf


def candidate_count(cell_file: CellFile) -> float:
    """How many candidates the cell's `candidates` make (a float: a hostile grid may make 1e300), before any
    is built: the scenario's rail locations, the rail's samples, or the grid's product of samples."""
    spec = cell_file.candidates
    if spec is None:
        return float(cell_file.scenario.rail.locations)
    if "rail" in spec:
        return _steps(spec["rail"]["length_mm"], spec["rail"]["step_mm"])
    count = 1.0
    for lo, hi, step in spec["grid"].values():
        count *= _steps(hi - lo, step)
    return count


#: Largest σ the planner takes, px and mm: its variances (σ²) must stay far from overflowing a float.
MAX_NOISE = 1e3
#: Most frames averaged per stop (as `vantage plan --averaging-n`).
MAX_AVERAGING_N = 1024


def _valid_text(value: Any, where: str, depth: int = 0) -> None:
    """Refuse a lone surrogate (a JSON "\\ud800" escape: no UTF-8 exists for it) in any key or string."""
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError as exc:
            raise InvalidInputError(f"cell field {where or '(top level)'} holds a lone surrogate "
                                    f"(U+{ord(value[exc.start]):04X}); send valid Unicode") from None
    elif isinstance(value, dict) and depth < 20:
        for key, item in value.items():
            _valid_text(key, where, depth + 1)
            _valid_text(item, f"{where}.{key}" if where else str(key), depth + 1)
    elif isinstance(value, list) and depth < 20:
        for i, item in enumerate(value):
            _valid_text(item, f"{where}[{i}]", depth + 1)


def cell_from_dict(data: Any) -> CellFile:
    """A validated `CellFile` from a CELL.json document; raises `InvalidInputError` naming the field."""
    if not isinstance(data, dict):
        raise InvalidInputError(f"a cell file must be a JSON object, got {type(data).__name__}")
    _valid_text(data, "")
    for key in data:
        if key not in CELL_KEYS:
            raise _unknown("", key, CELL_KEYS)
    scenario = scenario_from_dict({k: v for k, v in data.items() if k not in PLANNER_KEYS})
    if not scenario.tracker.noise_mm <= MAX_NOISE:
        raise InvalidInputError(f"cell field tracker.noise_mm must be at most {MAX_NOISE:g} mm for a plan, got "
                                f"{scenario.tracker.noise_mm!r}")
    candidates = _candidates(data["candidates"]) if "candidates" in data else None
    sigma = _number(data.get("corner_noise_px", DEFAULT_CORNER_NOISE_PX), "corner_noise_px", positive=True)
    if sigma > MAX_NOISE:
        raise InvalidInputError(f"cell field corner_noise_px must be at most {MAX_NOISE:g} px, got {sigma!r}")
    n = data.get("averaging_n", 1)
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_AVERAGING_N:
        raise InvalidInputError(f"cell field averaging_n must be an integer from 1 to {MAX_AVERAGING_N}, "
                                f"got {quoted(n)}")
    mode = data.get("intrinsics", planner.INTRINSICS_MODES[0])
    if mode not in planner.INTRINSICS_MODES:
        raise InvalidInputError(f"cell field intrinsics must be one of {', '.join(map(repr, planner.INTRINSICS_MODES))}"
                                f", got {quoted(mode)}")
    v = _object(data.get("visibility", {}), "visibility", ("margin_px", "max_obliquity_deg", "min_square_px",
                                                          "min_stops"))
    min_stops = v.get("min_stops", 4)
    if isinstance(min_stops, bool) or not isinstance(min_stops, int) or min_stops < 3:
        raise InvalidInputError(f"cell field visibility.min_stops must be an integer ≥ 3 (a registration "
                                f"needs 3 stops), got {min_stops!r}")
    limits = planner.VisibilityLimits(
        margin_px=_number(v.get("margin_px", scenario.render.frame_margin_px), "visibility.margin_px", nonneg=True),
        max_obliquity_deg=_number(v.get("max_obliquity_deg", scenario.path.max_obliquity_deg),
                                  "visibility.max_obliquity_deg", positive=True),
        min_square_px=_number(v.get("min_square_px", 8.0), "visibility.min_square_px", nonneg=True),
        min_stops=min_stops)
    noise = planner.NoiseModel(corner_noise_px=sigma, averaging_n=n, tracker_noise_mm=scenario.tracker.noise_mm,
                               intrinsics=mode)
    return CellFile(scenario, candidates, noise, limits)


def load_cell(path: str | Path) -> CellFile:
    """Read CELL.json (module docstring); a parse error names the file and line."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InvalidInputError(f"cannot read cell file {p}: {exc.strerror}") from exc
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"cell file {p} is not JSON: {exc.msg} at line {exc.lineno}") from exc
    except UnicodeDecodeError as exc:
        raise InvalidInputError(f"cell file {p} is not UTF-8 text") from exc
    except ValueError as exc:  # Python refuses integers of more than 4300 digits
        raise InvalidInputError(f"cell file {p}: a number has more than 4300 digits") from exc
    return cell_from_dict(data)


def scenario_cell(scenario: Scenario, seed: int) -> planner.Cell:
    """The planner's `Cell` of a scenario: true intrinsics, the stops as `vantage simulate --seed` draws them.

    The stops' tilts are redrawn while one of the scenario's own rail locations would see a board too
    obliquely (as the simulator does), so the stops equal those of a simulated session of this scenario.
    """
    model = geometry.camera_model(scenario.camera)
    board = geometry.board_of(scenario.board)
    cam_from_world = [geometry.invert(_world_from_cam_at(scenario, float(d)))
                      for d in geometry.rail_distances(scenario.rail)]
    limit = math.radians(scenario.path.max_obliquity_deg)
    accepted: dict[int, np.ndarray] = {}  # each stop's world_from_board at the tilt it kept (`world_from_boards`')
    cams = np.array(cam_from_world)
    centre_board = board.centre_board()

    def acceptable(i: int, tilt: np.ndarray) -> bool:
        # `geometry.obliquity_rad` of every location at once: per location the same products, so the same bits
        T_wb = geometry.world_from_board_at(board, scenario.path, i, tilt)
        T = cams @ T_wb
        centre = T[:, :3, :3] @ centre_board + T[:, :3, 3]
        facing = np.abs((T[:, None, :3, 2] @ centre[:, :, None])[:, 0, 0])
        length = np.sqrt((centre[:, None, :] @ centre[:, :, None])[:, 0, 0])
        ok = all(float(np.arccos(min(1.0, float(f / n)))) <= limit for f, n in zip(facing, length, strict=True))
        if ok:
            accepted[i] = T_wb
        return ok

    tilts = geometry.stop_tilts(scenario.path, rng_for(seed, TAG_GEOMETRY), acceptable)
    world_from_board = np.array([accepted[i] for i in range(len(tilts))])
    width = max(2, len(str(scenario.path.stops)))
    stop_ids = tuple(f"{i + 1:0{width}d}" for i in range(scenario.path.stops))
    return planner.Cell(model, board, world_from_board, stop_ids,
                        ref_from_world=tracker.tracker_from_world(scenario.tracker),
                        board_margin_mm=scenario.board.margin_mm)


def _cross(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a × b of two 3-vectors as Python floats: `numpy.cross`'s products and differences (a1·b2 − a2·b1, …),
    each one IEEE operation as there, so the same bits without its per-call cost (≈ 20 µs)."""
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def look_at(position_world: np.ndarray, target_world: Any) -> np.ndarray:
    """`geometry.look_at` (world_from_cam (4, 4), mm, of a camera at `position_world` (3,) looking at `target_world`
    (3,), image x horizontal) to the bit: the same norms (√ of the vector's dot product with itself, as
    `numpy.linalg.norm`), divisions and cross products, at a fifth of its cost (the plan's ΔY zero and the cell's
    rail locations call it once per evaluation); `DegenerateGeometryError` where it raises it."""
    c = np.asarray(position_world, dtype=np.float64)
    z = np.asarray(target_world, dtype=np.float64) - c
    length = np.sqrt(z.dot(z))
    if length < 1e-9:
        raise DegenerateGeometryError("camera position equals its aim point")
    z /= length
    zt = tuple(z.tolist())
    x = np.array(_cross(zt, (0.0, 0.0, 1.0)))
    width = np.sqrt(x.dot(x))
    if width < 1e-9:
        raise DegenerateGeometryError("camera looks straight up or down; its image x axis is undefined")
    x /= width
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, _cross(zt, tuple(x.tolist())), z, c
    return T


def _world_from_cam_at(scenario: Scenario, d_mm: float) -> np.ndarray:
    """`geometry.world_from_cam_at` of the scenario's rail to the bit (the same position, then `_aimed`)."""
    direction = np.asarray(scenario.rail.direction, dtype=np.float64)
    position = np.asarray(scenario.rail.start_mm, dtype=np.float64) + d_mm * direction / np.linalg.norm(direction)
    return _aimed(scenario, position)


def _aimed(scenario: Scenario, position: np.ndarray) -> np.ndarray:
    rail = scenario.rail
    if rail.aim == "point":
        return look_at(position, rail.aim_point_mm)
    assert rail.fixed_rzyx_deg is not None  # required with aim 'fixed' (scenario validation)
    a, b, g = np.radians(rail.fixed_rzyx_deg)
    return geometry.rigid(matrix_from_zyx(a, b, g), position)


def _aimed_many(scenario: Scenario, positions: np.ndarray) -> tuple[np.ndarray, list[tuple[int, str]]]:
    """world_from_cam (K, 4, 4) of cameras at `positions` (K, 3) mm aimed per `rail.aim` (as
    `geometry.look_at`, vectorised), and (index, reason) of those no pose can be aimed from."""
    rail = scenario.rail
    T = np.tile(np.eye(4), (len(positions), 1, 1))
    T[:, :3, 3] = positions
    if rail.aim != "point":
        assert rail.fixed_rzyx_deg is not None  # required with aim 'fixed' (scenario validation)
        a, b, g = np.radians(rail.fixed_rzyx_deg)
        T[:, :3, :3] = matrix_from_zyx(a, b, g)
        return T, []
    z = np.asarray(rail.aim_point_mm, dtype=np.float64) - positions
    dist = np.linalg.norm(z, axis=1)
    at_aim = dist < 1e-9
    z = z / np.where(at_aim, 1.0, dist)[:, None]
    x = np.cross(z, [0.0, 0.0, 1.0])
    xn = np.linalg.norm(x, axis=1)
    vertical = ~at_aim & (xn < 1e-9)
    x = x / np.where(xn < 1e-9, 1.0, xn)[:, None]
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, np.cross(z, x), z
    bad = [(int(k), "camera position equals its aim point") for k in np.flatnonzero(at_aim)]
    bad += [(int(k), "camera looks straight up or down; its image x axis is undefined")
            for k in np.flatnonzero(vertical)]
    for k, _ in bad:
        T[k, :3, :3] = np.eye(3)
    return T, sorted(bad)


def candidate_poses(cell_file: CellFile) -> tuple[str, list[planner.Candidate], list[tuple[int, str]],
                                                  tuple[np.ndarray, np.ndarray] | None]:
    """(kind, candidates, unplaceable, rail): the candidates' poses in the world frame.

    `kind` is "rail" (the candidates' rail), "grid" or "locations" (the scenario's own rail);
    `unplaceable` lists (index, reason) of positions no camera pose can be aimed from (at the aim
    point, or looking straight up or down); `rail` is (start (3,) mm, unit direction (3,)) of the
    candidates' line, None on a grid.
    """
    s = cell_file.scenario
    spec = cell_file.candidates
    rows: list[np.ndarray] = []
    d_values: list[float | None] = []
    if spec is None:
        kind = "locations"
        direction = np.asarray(s.rail.direction) / np.linalg.norm(s.rail.direction)
        start = np.asarray(s.rail.start_mm, dtype=np.float64)
        for d in geometry.rail_distances(s.rail):
            rows.append(start + d * direction)
            d_values.append(float(d))
        positions = np.array(rows, dtype=np.float64).reshape(-1, 3)
    elif "rail" in spec:
        kind = "rail"
        r = spec["rail"]
        direction = np.asarray(r["direction"]) / np.linalg.norm(r["direction"])
        start = np.asarray(r["start_mm"], dtype=np.float64)
        count = int(math.floor(r["length_mm"] / r["step_mm"] + 1e-9)) + 1
        # every candidate at once: per element the same product and sum as j·step and start + d·direction
        d_rail = np.arange(count) * float(r["step_mm"])
        positions = start + d_rail[:, None] * direction
        d_values.extend(d_rail.tolist())
    else:
        kind = "grid"
        g = spec["grid"]
        axes = [np.arange(lo, hi + step * 1e-9, step) for lo, hi, step in (g["x_mm"], g["y_mm"], g["z_mm"])]
        for x in axes[0]:
            for y in axes[1]:
                for z in axes[2]:
                    rows.append(np.array([x, y, z], dtype=np.float64))
                    d_values.append(None)
        positions = np.array(rows, dtype=np.float64).reshape(-1, 3)
    poses, unplaceable = _aimed_many(s, positions)
    candidates = [planner.Candidate(T, d, f"LOC{k + 1}" if kind == "locations" else None)
                  for k, (T, d) in enumerate(zip(poses, d_values, strict=True))]
    return kind, candidates, unplaceable, (start, direction) if kind != "grid" else None


def plan_cell(cell_file: CellFile, seed: int = 4, budget: planner.PlanBudget | None = None) -> dict[str, Any]:
    """The whole plan of a cell file for a seed: `planner.plan` plus `kind` and `assumptions`.

    `budget` (default `planner.PlanBudget()`) is checked against the cell's candidates, stops and board
    corners before anything is built (`planner.PlanTooLargeError`), and between batches of candidates."""
    s = cell_file.scenario
    budget = budget or planner.PlanBudget()
    count = candidate_count(cell_file)
    if count > budget.max_candidates:
        raise planner.PlanTooLargeError(
            f"cell field candidates makes {count:.4g} candidates, at most {budget.max_candidates} "
            "(VANTAGE_PLAN_MAX_CANDIDATES)")
    budget.admit(int(count), s.path.stops, s.board.cols * s.board.rows)
    cell = scenario_cell(s, seed)
    kind, candidates, unplaceable, rail = candidate_poses(cell_file)
    delta_y_at = None
    if rail is not None:
        start, direction = rail

        D = planner.delta_y_direction_board(cell.board)
        R_wb = cell.world_from_board[:, :3, :3]

        def delta_y_at(d_mm: float) -> float:
            # `planner.delta_y_closed_form` of the camera there: its r_y (row 1 of cam_from_world) is column 1 of
            # world_from_cam, the same values
            y_axis = _aimed(s, start + d_mm * direction)[:3, 1].copy()
            return float(np.einsum("j,mjk,k->m", y_axis, R_wb, D).mean())

    # the shared solve pools the views of the scenario's own rail locations (the session it simulates)
    own = candidate_poses(dataclasses.replace(cell_file, candidates=None))
    pool = [c for k, c in enumerate(own[1]) if k not in dict(own[2])]
    out = planner.plan(cell, candidates, cell_file.noise, cell_file.limits, delta_y_at=delta_y_at,
                       unplaceable=unplaceable, budget=budget, pool=pool)
    out["kind"] = kind
    out["assumptions"] = assumptions(cell, cell_file.noise, cell_file.limits,
                                     source=f"cell file (scenario '{s.name}'), stops drawn with seed {seed}",
                                     aim=(f"looks at {s.rail.aim_point_mm} mm (rail.aim = 'point')"
                                          if s.rail.aim == "point"
                                          else f"fixed rotation {s.rail.fixed_rzyx_deg} deg (rail.aim = 'fixed')"))
    return out


#: What each intrinsics mode of a prediction assumes the import solves (`assumptions`).
INTRINSICS_NOTES = {
    "shared": "shared: one camera model estimated from every location's views (the import's default), each "
              "location's board poses its own",
    "per_location": "per_location: each location calibrated from its own views",
    "known": "known: the intrinsics taken as exact (an intrinsics file)",
}


def assumptions(cell: planner.Cell, noise: planner.NoiseModel, limits: planner.VisibilityLimits, *,
                source: str, aim: str, sigma_source: str | None = None) -> dict[str, Any]:
    """What a plan assumed, JSON-ready (part of the output contract)."""
    m = cell.model
    return {
        "source": source,
        "frame": "candidates and positions in the cell's world frame (mm); Ex, Ey, Ez in the tracker frame",
        "aim": aim,
        "camera": {"fx_px": m.fx, "fy_px": m.fy, "cx_px": m.cx, "cy_px": m.cy, "dist": m.dist.tolist(),
                   "image_size_px": list(m.image_size)},
        "board": {"cols": cell.board.cols, "rows": cell.board.rows, "square_mm": cell.board.square_mm,
                  "pairing": cell.board.pairing, "margin_mm": cell.board_margin_mm},
        "stops": len(cell.stop_ids),
        "corner_noise_px": noise.corner_noise_px,
        "corner_noise_source": sigma_source or "cell file (σ per image axis; default: the simulator's detector noise)",
        "averaging_n": noise.averaging_n,
        "effective_corner_noise_px": noise.sigma_px,
        "tracker_noise_mm": noise.tracker_noise_mm,
        "intrinsics": noise.intrinsics,
        "intrinsics_note": INTRINSICS_NOTES[noise.intrinsics],
        "dist_model": noise.dist_model,
        "visibility": {"margin_px": limits.margin_px, "max_obliquity_deg": limits.max_obliquity_deg,
                       "min_square_px": limits.min_square_px, "min_stops": limits.min_stops},
        "delta_y_basis": "mean over all stops (closed form, no rendering)",
        "error_model": "first-order propagation: corner noise → (JᵀJ)⁻¹σ² of poses (and intrinsics) → board "
                       "centres → residual of the best-fit rigid transform; detector bias not modelled",
    }
