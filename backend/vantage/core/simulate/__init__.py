"""Synthetic experiments with ground truth: images, tracker readings and the truth behind them.

    gt = simulate_session(Scenario(), "out/demo", seed=4)        # writes the import layout
    scene = build_scene(Scenario(), seed=4); image = render_view(scene, 0, 0)   # in memory

Modules: `scenario` (dataclasses, JSON loading), `geometry` (rail, aiming, path, poses, ΔY truth),
`render` (image synthesis), `tracker`, `bursts` (vibration, best N), `scene` (one experiment in
memory, ground truth), `writer` (files and zip).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vantage.core.simulate import robot, writer
from vantage.core.simulate.scenario import Scenario, load_scenario, scenario_from_dict, with_overrides
from vantage.core.simulate.scene import Scene, build_scene, ground_truth, render_burst_frame, render_view
from vantage.errors import InvalidInputError

__all__ = ["GroundTruth", "Scenario", "Scene", "build_scene", "ground_truth", "load_scenario",
           "render_burst_frame", "render_view", "scenario_from_dict", "simulate_session", "with_overrides"]


@dataclass
class GroundTruth:
    """The truth of a written session: `data` is ground_truth.json as a dict, `scene` the poses in memory."""

    data: dict[str, Any]
    scene: Scene
    out_dir: Path
    zip_path: Path | None = None

    @property
    def balanced_d_mm(self) -> float | None:
        """d (mm along the rail) where the true ΔY crosses zero, or None if it does not on the rail."""
        d_mm = self.data["balanced_position"]["d_mm"]
        return None if d_mm is None else float(d_mm)

    @property
    def best_n(self) -> int:
        """True best averaging level of the burst model."""
        return int(self.data["bursts"]["best_n"])


def simulate_session(scenario: Scenario, out_dir: str | Path, seed: int, *, zip_output: bool = False,
                     workers: int | None = None) -> GroundTruth:
    """Write a session folder in the import layout to `out_dir` (new or empty) and return its ground truth.

    Same scenario and seed → byte-identical files (and zip). `workers` processes render the images
    (default: see `writer.render_all`; 1 = in this process). Raises `InvalidInputError` for a scenario
    that puts a board out of frame or an `out_dir` that holds files.
    """
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InvalidInputError(f"output folder {out} exists and is not empty; choose a new folder")
    scene = build_scene(scenario, seed)
    out.mkdir(parents=True, exist_ok=True)
    writer.render_all(writer.image_jobs(scene, out), workers)
    manifest = writer.session_json(scene)
    robot_truth = robot.robot_truth(scene) if scenario.robot.enabled else None
    if robot_truth is not None:
        manifest["robot"] = robot.session_block(robot_truth)
        (out / "robot.csv").write_text(robot.robot_csv(scene, robot_truth), encoding="utf-8")
    writer.write_json(out / "session.json", manifest)
    (out / "tracker.csv").write_text(writer.tracker_csv(scene), encoding="utf-8")
    data = ground_truth(scene)
    if robot_truth is not None:
        robot.add_ground_truth(data, scene, robot_truth)
    writer.write_json(out / "ground_truth.json", data)
    zip_path = None
    if zip_output:
        zip_path = out.with_name(out.name + ".zip")
        writer.write_zip(out, zip_path)
    return GroundTruth(data, scene, out, zip_path)
