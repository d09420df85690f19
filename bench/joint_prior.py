"""The joint adjustment under a declared robot repeatability that is not the simulator's truth:
`python -m bench.joint_prior [--root DIR] [--scales 0.5 1 2]`.

Renders the robot cells the import tests use (tests/test_joint_import.py: pick-and-place path, eye-to-hand 3
locations × 8 stops, eye-in-hand the camera on the flange, 8 stops; seed 4, the simulator's repeatability σ 0.01
mm / 0.002° per axis), runs the import's analysis on them once (detection, shared calibration, the sequential
hand-eye: `import_run.analyse_plan` with `analysis.adjustment: sequential`), then the joint stage
(`services.joint_stage.adjust_measured`) on those same measurements with the repeatability declared at each scale
× the truth. Prints per mount and scale the camera transform's distance to the truth (base_from_cam eye-to-hand,
flange_from_cam eye-in-hand: mm and deg, per location) against its own σ (the norm of the per-axis σ), and the
sequential path's. Accuracy, not time: no figure here is timed.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np


def _render(root: Path, mount: str) -> Path:
    from vantage.core.simulate import Scenario, simulate_session, with_overrides

    folder = root / f"joint-prior-pickplace-{mount}"
    if not (folder / "ground_truth.json").exists():
        scenario = with_overrides(Scenario(), locations=3 if mount == "eye_to_hand" else 1, stops=8,
                                  path="pickplace", robot=True, mount=None if mount == "eye_to_hand" else mount)
        simulate_session(scenario, folder, 4, zip_output=False, workers=1)
    return folder


def _sequential(folder: Path) -> tuple[Any, list[Any], dict[str, np.ndarray]]:
    """(board, the locations' analyses under analysis.adjustment: sequential, the robot's poses)."""
    from vantage.services.analysis import board_from_manifest
    from vantage.services.analysis_options import AnalysisOptions
    from vantage.services.import_plan import plan_import
    from vantage.services.import_run import analyse_plan
    from vantage.services.manifest import parse_manifest
    from vantage.settings import Settings

    manifest = parse_manifest((folder / "session.json").read_bytes())
    names = [PurePosixPath(p.relative_to(folder).as_posix()) for p in folder.rglob("*") if p.is_file()]
    plan = plan_import(names, manifest)
    opts = AnalysisOptions.of_stored(manifest.analysis.model_dump() | {"adjustment": "sequential"}, resample=0)
    board = board_from_manifest(manifest.board)
    with tempfile.TemporaryDirectory() as d:
        settings = Settings(data_dir=Path(d), workers=1)
        res = analyse_plan(plan, folder, board, opts, None, settings, lambda f, s: None)
    assert res.robot is not None
    return board, [res.locations[loc.label] for loc in plan.locations], res.robot.by_stop()


def _errors(mount: str, adjusted: list[tuple[Any, Any, dict[str, Any] | None]], truth: dict[str, Any],
            key: str) -> list[dict[str, float]]:
    from vantage.core.handeye import FRAMES, rotation_angle_deg

    cam = FRAMES[mount][0]
    out = []
    for (_, _, he), loc_true in zip(adjusted, truth["locations"], strict=True):
        assert he is not None
        T = np.asarray(loc_true[cam]["matrix"])
        B = np.asarray(he[cam] if key == "joint" else he["adjustment"]["sequential"][cam])
        row = {"mm": float(np.linalg.norm(B[:3, 3] - T[:3, 3])), "deg": rotation_angle_deg(B[:3, :3], T[:3, :3])}
        sd = he["adjustment"].get(f"{cam}_sd")
        if key == "joint" and sd:
            row |= {"sd_mm": float(np.linalg.norm(sd["translation_mm"])),
                    "sd_deg": float(np.linalg.norm(sd["rotation_deg"]))}
        out.append({k: round(v, 4) for k, v in row.items()})
    return out


def main() -> None:
    from vantage.services.joint_stage import ROBOT_REPEATABILITY, adjust_measured

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--root", type=Path, default=Path(tempfile.gettempdir()) / "vantage-bench-joint-prior")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    args = ap.parse_args()
    args.root.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"truth_sigma": {"translation_mm": ROBOT_REPEATABILITY[0],
                                              "rotation_deg": ROBOT_REPEATABILITY[1]}}
    for mount in ("eye_to_hand", "eye_in_hand"):
        folder = _render(args.root, mount)
        truth = json.loads((folder / "ground_truth.json").read_text())
        board, las, robot = _sequential(folder)
        measured = [(la.result, la.registration, la.handeye) for la in las]
        rows: dict[str, Any] = {}
        for scale in args.scales:
            rep = (scale * ROBOT_REPEATABILITY[0], scale * ROBOT_REPEATABILITY[1])
            adjusted = adjust_measured(board, measured, dict(robot), shared=True, repeatability=rep)
            he0 = adjusted[0][2]
            assert he0 is not None
            rows[f"{scale:g}x"] = {"source": he0["adjustment"]["source"],
                                   "declared": he0["adjustment"]["robot_repeatability"],
                                   "joint": _errors(mount, adjusted, truth, "joint")}
            rows.setdefault("sequential", _errors(mount, adjusted, truth, "sequential"))
            print(mount, f"{scale:g}x", json.dumps(rows[f"{scale:g}x"]["joint"]), flush=True)
        report[mount] = rows
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
