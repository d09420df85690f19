"""Honest error bars: over 30 seeds of simulated stops (robot repeatability and 0.05 px corner noise, true
intrinsics, both mounts), the 95 % intervals the jackknife σ of exact leave-one-out re-solves gives hold the
true camera position (per axis, ±1.96 σ) and rotation (angle ≤ 2.80 σ_axis, the χ₃ 95 % point) in 90–99 %
of the cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.test_handeye_mounts import _observed, _scene
from vantage.core import handeye as he

pytestmark = pytest.mark.slow

SEEDS = 30


def test_95_percent_intervals_hold_the_truth_90_to_99_percent() -> None:
    hits_t = hits_r = total_t = total_r = 0
    for seed in range(SEEDS):
        mount = "eye_to_hand" if seed % 2 == 0 else "eye_in_hand"
        scene, truth = _scene(mount, 12, seed=100 + seed)
        C, corners = _observed(scene, 0, 0.05, seed=seed)
        r = he.solve_hand_eye(scene.stop_ids, truth.base_from_flange_reported, C, scene.board.object_points(),
                              scene.model.K, scene.model.dist, scene.board.centre_board(), corners, mount=mount,
                              shuffles=0)
        cam_true = truth.base_from_cam[0] if mount == "eye_to_hand" else truth.flange_from_cam
        assert r.sd_translation_mm is not None and r.sd_rotation_deg is not None
        err = np.abs(r.cam_pose[:3, 3] - cam_true[:3, 3])
        hits_t += int(np.count_nonzero(err <= 1.96 * r.sd_translation_mm))
        total_t += 3
        # sd_rotation_deg is the total over three axes: per axis σ/√3; the angle is χ₃-distributed
        angle = he.rotation_angle_deg(r.cam_pose[:3, :3], cam_true[:3, :3])
        hits_r += int(angle <= 2.796 * r.sd_rotation_deg / math.sqrt(3.0))
        total_r += 1
    cov_t, cov_r = hits_t / total_t, hits_r / total_r
    print(f"coverage over {SEEDS} seeds: position {cov_t:.3f} ({hits_t}/{total_t}), rotation {cov_r:.3f} "
          f"({hits_r}/{total_r})")
    assert 0.90 <= cov_t <= 0.99
    assert 0.90 <= cov_r <= 0.99
