"""Coverage of the joint adjustment's 95 % intervals over seeds:
`python -m bench.coverage_joint [--seeds N] [--mount eye_to_hand|eye_in_hand]`.

Each seed is a new scene of the default robot cell (eye-to-hand: 6 locations × 8 stops; eye-in-hand: the one
camera on the flange, 8 stops; tilts drawn per seed) with its own corner noise (0.03 px per axis, projected
corners) and the robot's default repeatability (adjusted as a measurement). Per seed and quantity: is the truth
inside estimate ± 1.96σ (fx, cx, cy px and d0 = k1: σ from the covariance), and inside the 95 % ellipsoid of the
camera transform's translation and of its rotation (base_from_cam eye-to-hand, flange_from_cam eye-in-hand;
Mahalanobis² ≤ χ²₃ 0.95 = 7.815, each location), and is the overall error's truth (mean ‖e‖ of the board-centre
error at the true flange poses and board transform, `vantage.core.joint_errors`) inside its 95 % interval (each
location; once per seed, as every location sees the same stops and so the same corrections)? Prints the fraction
of seeds (of locations × seeds for the camera transform); 90–99 % is the target band (too wide is as wrong as too
narrow).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from scipy.spatial.transform import Rotation

from vantage.core.calibration import ViewCorrespondence
from vantage.core.handeye import FRAMES
from vantage.core.joint_adjustment import LocationData
from vantage.core.joint_errors import chain_errors, overall_error
from vantage.core.joint_handeye import hand_eye_joint
from vantage.core.simulate import build_scene, geometry, scenario_from_dict
from vantage.core.simulate.robot import robot_truth

CHI2_3_95 = 7.815
SIGMA_PX = 0.03


def one_seed(seed: int, mount: str = "eye_to_hand") -> dict[str, list[bool]]:
    cell = {"path": {"stops": 8}, "robot": {"enabled": True, "mount": mount}}
    if mount == "eye_in_hand":
        cell["rail"] = {"locations": 1}
    sc = build_scene(scenario_from_dict(cell), seed)
    truth = robot_truth(sc)
    rng = np.random.default_rng([seed, 99])
    obj = sc.board.object_points()
    views = {lab: [ViewCorrespondence(sc.stop_ids[v.i], geometry.project(sc.model, v.cam_from_board, obj)
                                      + rng.normal(0, SIGMA_PX, (len(obj), 2)), obj) for v in sc.views[k]]
             for k, lab in enumerate(sc.labels)}
    spec = sc.scenario.robot
    res = hand_eye_joint(views, {lab: truth.base_from_flange_reported for lab in sc.labels}, sc.board,
                         sc.model.image_size, robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg),
                         mount=mount)
    j = res.joint
    assert j.covariance is not None and j.source == "joint", j.warnings
    names = {n: i for i, n in enumerate(j.parameter_names)}
    intr = j.locations[0].intrinsics
    out: dict[str, list[bool]] = {}
    for key, idx, true in (("fx", 0, sc.model.fx), ("cx", 2, sc.model.cx), ("cy", 3, sc.model.cy),
                           ("k1", 5, float(sc.model.dist[0]))):
        sd = float(np.sqrt(j.covariance[names[key], names[key]]))
        out[key] = [bool(abs(intr[idx] - true) <= 1.96 * sd)]
    # the overall error: the truth is the chain's error at the true flange poses and board transform
    X_true = truth.flange_from_board if mount == "eye_to_hand" else truth.base_from_board
    assert X_true is not None
    F = truth.base_from_flange_reported
    true_overall = float(np.linalg.norm(chain_errors(mount, F, truth.base_from_flange_true, X_true,
                                                     sc.board.centre_board()), axis=1).mean())
    out["overall"] = []
    # one robot pose per stop id: locations that see the same stops share one overall error, counted once
    for k, lab in enumerate(sc.labels[:1]):
        data = LocationData(lab, tuple(sc.stop_ids[v.i] for v in sc.views[k]), [], [], np.zeros((0, 4, 4)),
                            base_from_flange=F[[v.i for v in sc.views[k]]])
        ov = overall_error(j, data, sc.board.centre_board())
        out["overall"].append(ov.interval_mm[0] <= true_overall <= ov.interval_mm[1])
        print(f"  {lab}: overall {ov.overall_mm:.4f} mm, σ {ov.sd_mm:.4f}, 95 % [{ov.interval_mm[0]:.4f}, "
              f"{ov.interval_mm[1]:.4f}], truth {true_overall:.4f} mm", file=sys.stderr)
    cam = FRAMES[mount][0]
    out[f"{cam}_translation"], out[f"{cam}_rotation"] = [], []
    for k, loc in enumerate(j.locations):
        assert loc.base_from_cam is not None  # the camera's transform, either mount
        T = truth.base_from_cam[k] if mount == "eye_to_hand" else truth.flange_from_cam
        for part, axes, err in (
                ("translation", ("x", "y", "z"), loc.base_from_cam[:3, 3] - T[:3, 3]),
                ("rotation", ("ωx", "ωy", "ωz"),
                 Rotation.from_matrix(loc.base_from_cam[:3, :3] @ T[:3, :3].T).as_rotvec())):
            ii = [names[f"{loc.label}.{cam}.{a}"] for a in axes]
            C = j.covariance[np.ix_(ii, ii)]
            out[f"{cam}_{part}"].append(float(err @ np.linalg.solve(C, err)) <= CHI2_3_95)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--mount", choices=tuple(FRAMES), default="eye_to_hand")
    args = ap.parse_args()
    hits: dict[str, list[bool]] = {}
    for seed in range(args.seeds):
        for key, values in one_seed(seed, args.mount).items():
            hits.setdefault(key, []).extend(values)
        running = {k: round(float(np.mean(v)), 3) for k, v in hits.items()}
        print(f"seed {seed}: running coverage {running}", file=sys.stderr, flush=True)
    print(json.dumps({"seeds": args.seeds, "mount": args.mount, "corner_sigma_px": SIGMA_PX, "target": "0.90 … 0.99",
                      "coverage": {k: {"fraction": float(np.mean(v)), "n": len(v)} for k, v in hits.items()}},
                     indent=1))


if __name__ == "__main__":
    main()
