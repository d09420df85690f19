"""Eye-in-hand hand-eye accuracy on renders, two cells: `python -m bench.eye_in_hand_cell [--seeds 6] [--first-seed 0]
[--cells default close]`.

`default`: the simulator's eye-in-hand scene as `tests/test_joint_import.py` renders it (pick-and-place path, 8
stops, a 150 × 105 mm board about 1.6 m from a 1280×960 camera); `close`: `vantage.core.simulate.cells.
EYE_IN_HAND_CLOSE` (a 24×17 board of 15 mm about 420 mm from a 1920×1200 camera, a real eye-in-hand cell's
geometry), 8 stops. Per cell and seed: the 8 images rendered, the corners detected (`detection.detect_corners`,
as the import does), one shared calibration and the sequential hand-eye, then the joint adjustment
(`joint_handeye.hand_eye_joint`, intrinsics estimated, the robot's repeatability at the simulator's σ). Printed:
flange_from_cam and base_from_board against the truth (mm, deg) beside the norms of their per-axis σ from the
joint covariance, the sequential path's flange_from_cam, the corners' detection error (detected − true
projection, RMS per axis px) and the cell's geometry (board centre distance mm, the board normal's angle to
the optical axis deg, the board's image width px). Accuracy, not time: no figure here is timed.

`--coverage N`: instead, N seeds of the close cell with corners projected with 0.03 px Gaussian noise per axis,
and the share of seeds whose true flange_from_cam and base_from_board (rotation and translation apart) lie inside
the 95 % ellipsoid of the joint covariance (χ² with 3 degrees of freedom), with the mean χ² (3 expected).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np


def _scenario(cell: str) -> Any:
    from vantage.core.simulate import Scenario, with_overrides
    from vantage.core.simulate.cells import eye_in_hand_close

    if cell == "close":
        return eye_in_hand_close(stops=8)
    return with_overrides(Scenario(), locations=1, stops=8, path="pickplace", robot=True, mount="eye_in_hand")


def _geometry(sc: Any) -> dict[str, list[float]]:
    """Ranges over the views of the board centre's distance (mm), its normal's angle to the optical axis (deg)
    and the board's image width (px)."""
    from vantage.core.simulate import geometry

    centre = np.append(sc.board.centre_board(), 1.0)
    obj = sc.board.object_points()
    dist, angle, width = [], [], []
    for v in sc.views[0]:
        dist.append(float(np.linalg.norm((v.cam_from_board @ centre)[:3])))
        angle.append(float(np.degrees(np.arccos(abs(v.cam_from_board[2, 2])))))
        p = geometry.project(sc.model, v.cam_from_board, obj)
        width.append(float(np.ptp(p[:, 0])))
    return {k: [round(min(x), 1), round(max(x), 1)] for k, x in
            (("centre_distance_mm", dist), ("normal_to_axis_deg", angle), ("image_width_px", width))}


def run_seed(cell: str, seed: int) -> dict[str, Any]:
    """One cell and seed (module docstring): errors, σ norms, detection error, geometry."""
    from vantage.core.calibration import ViewCorrespondence
    from vantage.core.detection import detect_corners
    from vantage.core.handeye import rotation_angle_deg
    from vantage.core.joint_handeye import hand_eye_joint
    from vantage.core.simulate import build_scene, geometry, render_view
    from vantage.core.simulate.robot import robot_truth

    sc = build_scene(_scenario(cell), seed)
    truth = robot_truth(sc)
    assert truth.flange_from_cam is not None and truth.base_from_board is not None
    obj = sc.board.object_points()
    views, err = [], []
    for v in sc.views[0]:
        det = detect_corners(render_view(sc, 0, v.i), sc.board)
        if det.corners_px is None:
            raise RuntimeError(f"{cell} seed {seed} stop {sc.stop_ids[v.i]}: {det.message}")
        err.append(det.corners_px - geometry.project(sc.model, v.cam_from_board, obj))
        views.append(ViewCorrespondence(sc.stop_ids[v.i], det.corners_px, obj))
    spec = sc.scenario.robot
    res = hand_eye_joint({sc.labels[0]: views}, {sc.labels[0]: truth.base_from_flange_reported}, sc.board,
                         sc.model.image_size, mount="eye_in_hand",
                         robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg))
    j = res.joint
    loc = j.locations[0]
    assert loc.base_from_cam is not None and j.flange_from_board is not None

    def dist(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
        return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), rotation_angle_deg(A[:3, :3], B[:3, :3])

    Y, Z, S = dist(loc.base_from_cam, truth.flange_from_cam), dist(j.flange_from_board, truth.base_from_board), \
        dist(res.sequential_base_from_cam[0], truth.flange_from_cam)

    def norm(v: np.ndarray | None) -> float:
        return float(np.linalg.norm(v)) if v is not None else float("nan")

    row = {"cell": cell, "seed": seed, "source": j.source,
           "flange_from_cam_mm": Y[0], "flange_from_cam_deg": Y[1],
           "flange_from_cam_sd_mm": norm(loc.sd_base_from_cam_translation_mm),
           "flange_from_cam_sd_deg": norm(loc.sd_base_from_cam_rotation_deg),
           "base_from_board_mm": Z[0], "base_from_board_deg": Z[1],
           "base_from_board_sd_mm": norm(j.sd_flange_from_board_translation_mm),
           "base_from_board_sd_deg": norm(j.sd_flange_from_board_rotation_deg),
           "sequential_flange_from_cam_mm": S[0], "sequential_flange_from_cam_deg": S[1],
           "rms_px": j.rms_px, "detection_rms_px_per_axis": float(np.sqrt(np.mean(np.concatenate(err) ** 2)))}
    return {k: round(v, 5) if isinstance(v, float) else v for k, v in row.items()} | {"geometry": _geometry(sc)}


def coverage(seeds: int) -> dict[str, Any]:
    """The close cell's 95 % ellipsoids over `seeds` seeds of projected corners (module docstring)."""
    from scipy.spatial.transform import Rotation
    from scipy.stats import chi2

    from vantage.core.calibration import ViewCorrespondence
    from vantage.core.joint_handeye import hand_eye_joint
    from vantage.core.simulate import build_scene, geometry
    from vantage.core.simulate.robot import robot_truth

    names = ("flange_from_cam rotation", "flange_from_cam translation", "base_from_board rotation",
             "base_from_board translation")
    rows = []
    for seed in range(seeds):
        sc = build_scene(_scenario("close"), seed)
        truth = robot_truth(sc)
        rng = np.random.default_rng(seed)
        obj = sc.board.object_points()
        views = [ViewCorrespondence(sc.stop_ids[v.i], geometry.project(sc.model, v.cam_from_board, obj)
                                    + rng.normal(0, 0.03, (len(obj), 2)), obj) for v in sc.views[0]]
        spec = sc.scenario.robot
        j = hand_eye_joint({sc.labels[0]: views}, {sc.labels[0]: truth.base_from_flange_reported}, sc.board,
                           sc.model.image_size, mount="eye_in_hand",
                           robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg)).joint
        assert j.covariance is not None and j.flange_from_board is not None
        row = []
        for key, est, true in (("base_from_cam/0", j.locations[0].base_from_cam, truth.flange_from_cam),
                               ("flange_from_board", j.flange_from_board, truth.base_from_board)):
            assert est is not None and true is not None
            C = j.covariance[j.slices[key], j.slices[key]]
            w = Rotation.from_matrix(est[:3, :3] @ true[:3, :3].T).as_rotvec()  # the perturbation's frame
            t = est[:3, 3] - true[:3, 3]
            row += [float(w @ np.linalg.solve(C[:3, :3], w)), float(t @ np.linalg.solve(C[3:, 3:], t))]
        rows.append(row)
        print(seed, np.round(row, 2).tolist(), flush=True)
    r = np.array(rows)
    limit = float(chi2.ppf(0.95, 3))
    return {"seeds": seeds, "inside_95": dict(zip(names, (r < limit).mean(0).round(3).tolist(), strict=True)),
            "mean_chi2": dict(zip(names, r.mean(0).round(2).tolist(), strict=True))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--cells", nargs="+", choices=["default", "close"], default=["default", "close"])
    ap.add_argument("--coverage", type=int, default=0, metavar="N")
    args = ap.parse_args()
    if args.coverage:
        print(json.dumps(coverage(args.coverage), indent=1))
        return
    summary: dict[str, Any] = {}
    for cell in args.cells:
        rows = []
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            rows.append(run_seed(cell, seed))
            print(json.dumps(rows[-1]), flush=True)
        summary[cell] = {k: [round(min(r[k] for r in rows), 4), round(max(r[k] for r in rows), 4)]
                         for k in rows[0] if k not in ("cell", "seed", "source", "geometry")}
        summary[cell]["sources"] = sorted({r["source"] for r in rows})
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
