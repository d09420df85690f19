"""The joint adjustment against the sequential path it replaces: `python -m bench.joint_adjustment [--repeats N]`.

A simulated eye-to-hand cell of 6 locations × 30 stops (default scenario with the robot; corners projected with
0.03 px noise per axis, the robot's default repeatability). Baseline: the sequential path — one shared
calibration of the 180 views, then each location's hand-eye (`solve_hand_eye`: 7 closed-form solvers, the
refinement, leave-one-out, order shuffles). Candidate: the joint adjustment (`joint_adjustment.adjust`) from
that start, with each reported flange pose adjusted as a measurement. Both run in the same call, back to back,
each timed inside it; prints the ratio joint / sequential and each one's base_from_cam error.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from bench.common import summary
from vantage.core.calibration import ViewCorrespondence
from vantage.core.handeye import rotation_angle_deg
from vantage.core.joint_handeye import hand_eye_joint
from vantage.core.simulate import build_scene, geometry, scenario_from_dict
from vantage.core.simulate.robot import robot_truth

TARGET_RATIO = 2.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stops", type=int, default=30)
    ap.add_argument("--locations", type=int, default=6)
    args = ap.parse_args()
    sc = build_scene(scenario_from_dict({"path": {"stops": args.stops}, "rail": {"locations": args.locations},
                                         "robot": {"enabled": True}}), 1)
    truth = robot_truth(sc)
    rng = np.random.default_rng(1)
    obj = sc.board.object_points()
    views = {lab: [ViewCorrespondence(sc.stop_ids[v.i], geometry.project(sc.model, v.cam_from_board, obj)
                                      + rng.normal(0, 0.03, (len(obj), 2)), obj) for v in sc.views[k]]
             for k, lab in enumerate(sc.labels)}
    flange = {lab: truth.base_from_flange_reported for lab in sc.labels}
    spec = sc.scenario.robot
    last: list = []

    def run() -> None:
        last[:] = [hand_eye_joint(views, flange, sc.board, sc.model.image_size,
                                  robot_repeatability=(spec.position_noise_mm, spec.rotation_noise_deg))]

    # One call runs both, back to back (the joint part starts from the sequential one): each timed inside it.
    seq, joint = [], []
    for _ in range(args.repeats):
        run()
        seq.append(last[0].sequential_seconds)
        joint.append(last[0].joint.seconds)
    res = last[0]
    ratios = [j / s for j, s in zip(joint, seq, strict=True)]
    errors = {"sequential": [], "joint": []}
    for k, loc in enumerate(res.joint.locations):
        T = truth.base_from_cam[k]
        for name, B in (("sequential", res.sequential_base_from_cam[k]), ("joint", loc.base_from_cam)):
            errors[name].append([float(np.linalg.norm(B[:3, 3] - T[:3, 3])),
                                 rotation_angle_deg(B[:3, :3], T[:3, :3])])
    print(json.dumps({"benchmark": f"joint adjustment, {args.locations} locations × {args.stops} stops",
                      "ratio_joint_over_sequential": summary(ratios), "target": f"<= {TARGET_RATIO}",
                      "meets": summary(ratios)["median"] <= TARGET_RATIO,
                      "sequential_seconds": summary(seq), "joint_seconds": summary(joint),
                      "source": res.joint.source, "iterations": res.joint.nfev,
                      "base_from_cam_error_mm_deg": errors}, indent=1))


if __name__ == "__main__":
    main()
