"""The jackknife's normal-equation blocks (`ReplicateSolver.normal_blocks`, also every step of the sparse joint
solve) equal, bit for bit, the arithmetic they were first written with (kept here as the reference): each view's
translation broadcast instead of gathered per corner, the rotation columns of the Jacobian into scratch arrays, the
free-parameter map skipped when it is the identity, and the intrinsics' and δt columns written in place by the
projection from its one normalisation of the points (`project_with_jacobian`'s `out` and `intrinsics_out`) change
no bit. Real views (opencv-left: whole boards) and
the demo scene's joint views with partial boards (unequal corner counts), every option set of the schur tests
(the identity map and the maps of a fixed aspect ratio, a fixed centre, fixed tangential terms); poses and
intrinsics moved off the solution as a replicate's are. Units: px, mm, rad."""

from __future__ import annotations

import numpy as np
import pytest
from bench import corner_sim

from tests.conftest import shared_path
from tests.test_calibration_schur import IDS, OPTIONS
from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions, ViewCorrespondence, calibrate, correspondences_from_detections
from vantage.core.calibration_replicates import ReplicateSolver
from vantage.core.detection import detect_file
from vantage.core.reposing import intrinsics_jacobian, project_with_jacobian, rotations


def _reference_blocks(s: ReplicateSolver, theta: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, ...]:
    """`ReplicateSolver._chunk_blocks` as written before (theta (g, 4 + m), R (g, n, 3, 3), t (g, n, 3) mm)."""
    g, n = len(theta), len(s.views)
    K = np.zeros((g, 3, 3))
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = theta[:, 0], theta[:, 1], theta[:, 2], theta[:, 3]
    K[:, 2, 2] = 1.0
    dist = np.ascontiguousarray(theta[:, 4:])
    if s.equal:
        pts = (s.obj.reshape(n, -1, 3)[None] @ np.swapaxes(R, 2, 3)).reshape(g, -1, 3)
    else:
        pts = np.einsum("gmij,mj->gmi", R[:, s.owner], s.obj)
    p = pts + t[:, s.owner]
    uv, duv = project_with_jacobian(p, K, dist)
    ni = theta.shape[1]
    J = np.empty((g, len(s.obj), 2, ni + 6))
    intrinsics_jacobian(p, K, dist, out=J[..., :ni])
    J[..., ni + 3:] = duv
    qx, qy, qz = (pts[:, :, None, c] for c in range(3))
    J[..., ni] = qy * duv[..., 2] - qz * duv[..., 1]
    J[..., ni + 1] = qz * duv[..., 0] - qx * duv[..., 2]
    J[..., ni + 2] = qx * duv[..., 1] - qy * duv[..., 0]
    res = s.img - uv
    k = ni + 6
    if s.equal:
        Jn = J.reshape(g, n, -1, k)
        JnT = np.swapaxes(Jn, 2, 3)
        H, b = JnT @ Jn, (JnT @ res.reshape(g, n, -1, 1))[..., 0]
    else:
        H, b = np.empty((g, n, k, k)), np.empty((g, n, k))
        for i, (lo, hi) in enumerate(zip(s.starts, s.ends, strict=True)):
            Jv = J[:, lo:hi].reshape(g, -1, k)
            JT = np.swapaxes(Jv, 1, 2)
            H[:, i], b[:, i] = JT @ Jv, (JT @ res[:, lo:hi].reshape(g, -1, 1))[..., 0]
    cost = np.add.reduceat(np.sum(res * res, axis=2), s.starts, axis=1)
    T = s.T
    return (T.T @ H[..., :ni, :ni] @ T, T.T @ H[..., :ni, ni:], H[..., ni:, ni:], b[..., :ni] @ T, b[..., ni:], cost)


def _solver(views: list[ViewCorrespondence], size: tuple[int, int], options: CalibrationOptions) -> ReplicateSolver:
    result = calibrate(views, size, options, sparse=True)
    by_name = {c.name: c for c in result.correspondences}
    return ReplicateSolver([by_name[v.name] for v in result.views], result.options, result.K, result.dist,
                           np.array([v.rvec for v in result.views]), np.array([v.tvec_mm for v in result.views]))


def _moved(s: ReplicateSolver, g: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """g models about a replicate's distance from the solution: intrinsics ×(1 ± 1e-4), poses by ≈ 1 mrad / 0.1 mm."""
    rng = np.random.default_rng(seed)
    n = len(s.views)
    theta = s.theta0[None] * (1 + 1e-4 * rng.standard_normal((g, s.theta0.size)))
    R = rotations(1e-3 * rng.standard_normal((g * n, 3))).reshape(g, n, 3, 3) @ s.R0[None]
    t = s.tvecs[None] + 0.1 * rng.standard_normal((g, n, 3))
    return theta, R, t


def _assert_same_bits(s: ReplicateSolver) -> None:
    for theta, R, t in [(s.theta0[None], s.R0[None], s.tvecs[None]), _moved(s, 3, 7)]:
        got, want = s._chunk_blocks(theta, R, t), _reference_blocks(s, theta, R, t)
        assert len(got) == len(want) == 6
        for name, a, b in zip(("U", "W", "V", "b_intr", "b_pose", "cost"), got, want, strict=True):
            assert a.shape == b.shape and a.tobytes() == b.tobytes(), name


@pytest.mark.parametrize("options", OPTIONS, ids=IDS)
def test_blocks_equal_the_reference_on_real_views(options: CalibrationOptions) -> None:
    board = Board(9, 6, 25.0)
    found = [d for d in (detect_file(p, board) for p in sorted(shared_path("datasets", "opencv-left")
                                                                  .glob("left*.jpg"))) if d.found]
    s = _solver(correspondences_from_detections(found, board), found[0].image_size, options)
    assert s.equal
    assert s.identity == (options.fixed() == set() and not options.fix_aspect_ratio)
    _assert_same_bits(s)


@pytest.mark.parametrize("options", [OPTIONS[0], OPTIONS[2], OPTIONS[3]], ids=[IDS[0], IDS[2], IDS[3]])
def test_blocks_equal_the_reference_on_partial_joint_views(options: CalibrationOptions) -> None:
    sc = corner_sim.scene(4)
    s = _solver(corner_sim.joint_views(sc, 11, partial=True), sc.model.image_size, options)
    assert not s.equal
    _assert_same_bits(s)
