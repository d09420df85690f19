"""The projection-uncertainty map of the joint adjustment (`vantage.core.joint_uncertainty`) against the scatter
it predicts: repeated corner-noise draws of one simulated eye-to-hand location, each adjusted, and a point fixed
in the robot base frame projected through every solution."""

from __future__ import annotations

import numpy as np
import pytest

from vantage.core.joint_adjustment import JointResult, LocationData, adjust
from vantage.core.joint_uncertainty import projection_uncertainty, unproject_cam
from vantage.core.projection import intrinsic_vector, project_cam
from vantage.core.simulate import build_scene, geometry, scenario_from_dict
from vantage.core.simulate.robot import robot_truth
from vantage.errors import InvalidInputError

SIGMA_PX = 0.2
DRAWS = 24


def _adjusted(seed: int) -> tuple:
    sc = build_scene(scenario_from_dict({"path": {"stops": 6}, "rail": {"locations": 1},
                                         "robot": {"enabled": True, "position_noise_mm": 0.0,
                                                   "rotation_noise_deg": 0.0}}), 11)
    truth = robot_truth(sc)
    P = sc.board.object_points()
    m = sc.model
    intr = intrinsic_vector(m.fx, m.fy, m.cx, m.cy, 0.0, m.dist)
    rng = np.random.default_rng(seed)
    views = sc.views[0]
    img = [geometry.project(m, v.cam_from_board, P) + rng.normal(0, SIGMA_PX, (len(P), 2)) for v in views]
    loc = LocationData("LOC1", tuple(sc.stop_ids[v.i] for v in views), img, [np.arange(len(P))] * len(views),
                       np.array([v.cam_from_board for v in views]), base_from_flange=truth.base_from_flange_reported,
                       base_from_cam=truth.base_from_cam[0])
    return sc, truth, intr, adjust([loc], P, [intr], m.dist_model, flange_from_board0=truth.flange_from_board)


@pytest.mark.slow
def test_map_predicts_the_scatter_of_a_base_frame_point() -> None:
    """σ of the map at the image centre and near a corner against the spread of the same base-frame point's
    projection over 24 independent noise draws (each its own adjustment): within the sampling error of a
    standard deviation from 24 draws (±35 % is about 2.4 times its 15 % sampling error; seen: centre 0.176
    against 0.175 px, corner 2.83 against 2.13 px, the corner's distortion extrapolation being the less linear)."""
    sc, truth, intr, first = _adjusted(0)
    w, h = sc.model.image_size
    z = float(np.median([v.cam_from_board[2, 3] for v in sc.views[0]]))
    umap = projection_uncertainty(first, 0, sc.model.image_size, z, columns=8)
    rows, cols = umap.grid_shape
    picks = [rows // 2 * cols + cols // 2, cols + 1]  # centre; one cell in from the top-left corner
    q = umap.grid_px[picks]
    B = truth.base_from_cam[0]
    p_base = unproject_cam(q, intr, z) @ B[:3, :3].T + B[:3, 3]
    seen = []
    for seed in range(1, DRAWS + 1):
        res = _adjusted(seed)[3]
        assert res.source == "joint", res.warnings
        Bk = res.locations[0].base_from_cam
        assert Bk is not None
        seen.append(project_cam((p_base - Bk[:3, 3]) @ Bk[:3, :3], res.locations[0].intrinsics))
    S = np.asarray(seen)  # (draws, points, 2)
    empirical = np.sqrt(np.sum(np.var(S, axis=0, ddof=1), axis=1))
    predicted = umap.sigma_px[picks]
    print(f"σ predicted {np.round(predicted, 4).tolist()} px, scatter over {DRAWS} draws "
          f"{np.round(empirical, 4).tolist()} px (image {w}×{h}, {z:.0f} mm)")
    assert np.all(np.abs(empirical / predicted - 1) < 0.35), (predicted, empirical)
    assert predicted[1] > predicted[0]  # the corner, covered by fewer views, is the less certain


def test_no_covariance_no_map() -> None:
    """A result without the joint covariance (a sequential fallback) is refused by name, and so is a distance
    that is not positive."""
    sc, _, _, res = _adjusted(0)
    with pytest.raises(InvalidInputError, match="working distance"):
        projection_uncertainty(res, 0, sc.model.image_size, 0.0)
    fallback = JointResult(res.locations, "sequential", res.rms_px, res.sigma_px)
    with pytest.raises(InvalidInputError, match="covariance"):
        projection_uncertainty(fallback, 0, sc.model.image_size, 1000.0)
