"""The compiled kernels (`vantage.core.native`): built by `make setup` and loaded, the same bits as their numpy
references (`ReplicateSolver._jacobian_rows` on real and partial views under every distortion model it takes; the
views' costs as numpy's pairwise `reduceat`; the hand-eye refinement's rows, `handeye_replicates._handeye_rows`,
skewed or not, the rational branch included), the same jackknife and joint solve to the bit with and without them,
and a build that fails leaves the library it had.
Units: px, mm, rad."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bench import corner_sim

from tests.conftest import shared_path
from tests.test_handeye_replicates import _problem as _handeye_base
from tests.test_replicate_blocks import _moved, _solver
from vantage.core import handeye_replicates, native, planner, resampling
from vantage.core import plan_propagation as prop
from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions, calibrate, correspondences_from_detections
from vantage.core.calibration_replicates import ReplicateSolver
from vantage.core.camera_model import CameraModel
from vantage.core.detection import detect_file
from vantage.core.native import build

REPO = Path(__file__).resolve().parents[1]


def test_the_library_is_built_and_loaded() -> None:
    assert native.LIBRARY.exists(), f"{native.LIBRARY} is missing: `make setup` (python -m vantage.core.native.build)"
    assert native.available(), "the library exists but was not loaded (another ABI, or VANTAGE_NATIVE=0)"


def _rows_both_ways(s: ReplicateSolver, theta: np.ndarray, R: np.ndarray,
                    t: np.ndarray) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(the kernel's J and residuals, the numpy reference's) under models theta (g, 4 + m), poses R, t (mm)."""
    g = len(theta)
    K = np.zeros((g, 3, 3))
    K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2] = theta[:, 0], theta[:, 1], theta[:, 2], theta[:, 3]
    K[:, 2, 2] = 1.0
    pts = np.einsum("gmij,mj->gmi", R[:, s.owner], s.obj)
    p = pts + t[:, s.owner]
    k = theta.shape[1] + 6
    J, res = np.full((g, len(s.obj), 2, k), np.nan), np.full((g, len(s.obj), 2), np.nan)
    assert native.jacobian_rows(theta, p, pts, s.img, J, res)
    J_ref = np.full_like(J, np.nan)
    res_ref = s._jacobian_rows(K, np.ascontiguousarray(theta[:, 4:]), p, pts, J_ref)
    return (J, res), (J_ref, res_ref)


def _assert_same_bits(s: ReplicateSolver, seed: int) -> None:
    for theta, R, t in [(s.theta0[None], s.R0[None], s.tvecs[None]), _moved(s, 5, seed)]:
        (J, res), (J_ref, res_ref) = _rows_both_ways(s, theta, R, t)
        assert np.isfinite(J).all() and np.isfinite(res).all()  # every entry written
        assert J.tobytes() == J_ref.tobytes() and res.tobytes() == res_ref.tobytes()


MODELS = ["k1k2", "k1k2p1p2", "k1k2p1p2k3", "rational"]


@pytest.mark.parametrize("dist_model", MODELS)
def test_the_kernel_equals_its_numpy_reference_on_real_views(dist_model: str) -> None:
    board = Board(9, 6, 25.0)
    found = [d for d in (detect_file(p, board) for p in sorted(shared_path("datasets", "opencv-left")
                                                                  .glob("left*.jpg"))) if d.found]
    views = correspondences_from_detections(found, board)
    result = calibrate(views, found[0].image_size, CalibrationOptions(dist_model=dist_model))
    by_name = {c.name: c for c in result.correspondences}
    s = ReplicateSolver([by_name[v.name] for v in result.views], result.options, result.K, result.dist,
                        np.array([v.rvec for v in result.views]), np.array([v.tvec_mm for v in result.views]))
    assert s.dist.size == (8 if dist_model == "rational" else 5)  # k3 kept at 0 where the model leaves it out
    _assert_same_bits(s, 3)
    if dist_model != "rational":  # four coefficients, as a caller without k3 passes them
        theta, R, t = _moved(s, 2, 5)
        (J, res), (J_ref, res_ref) = _rows_both_ways(s, np.ascontiguousarray(theta[:, :8]), R, t)
        assert J.shape[-1] == 14 and J.tobytes() == J_ref.tobytes() and res.tobytes() == res_ref.tobytes()


@pytest.mark.parametrize("dist_model", ["k1k2p1p2", "k1k2p1p2k3"])
def test_the_kernel_equals_its_numpy_reference_on_partial_views(dist_model: str) -> None:
    sc = corner_sim.scene(4)
    s = _solver(corner_sim.joint_views(sc, 11, partial=True), sc.model.image_size,
                CalibrationOptions(dist_model=dist_model))
    assert not s.equal
    _assert_same_bits(s, 11)


def test_view_costs_equal_numpys_pairwise_reduceat_to_the_bit() -> None:
    rng = np.random.default_rng(2)
    # runs of 1 corner, below and at numpy's 8-wide unrolling, at its 128 block and past it (its recursion)
    for counts in ([1, 7, 8, 9, 15, 16, 17], [127, 128, 129, 1], [300, 88, 513], [88] * 47):
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        res = rng.standard_normal((3, sum(counts), 2)) * 10.0 ** rng.uniform(-4, 3, size=(3, sum(counts), 2))
        got = native.view_costs(res, starts)
        assert got is not None
        assert got.tobytes() == np.add.reduceat(np.sum(res * res, axis=2), starts, axis=1).tobytes()
    with pytest.raises(ValueError, match="do not agree"):
        native.view_costs(np.zeros((1, 4, 2)), np.array([0, 4]))  # a run starting past the last corner


def test_a_jackknife_and_a_joint_solve_are_the_same_to_the_bit_without_the_library(
        monkeypatch: pytest.MonkeyPatch) -> None:
    sc = corner_sim.scene(4)
    views = corner_sim.joint_views(sc, 11, partial=True)
    options = CalibrationOptions(drop_undetermined_k3=True)

    def solved() -> tuple[bytes, ...]:
        result = calibrate(views, sc.model.image_size, options, sparse=True)
        reps = resampling.resample_calibration(result, 20)
        assert reps is not None and reps.R is not None
        return result.K.tobytes(), result.dist.tobytes(), reps.K.tobytes(), reps.dist.tobytes(), reps.R.tobytes()

    with_kernel = solved()
    monkeypatch.setattr(native, "_LIB", None)
    assert not native.available()
    assert solved() == with_kernel


def _handeye_problem(n_dist: int, skewed: bool) -> Any:
    """The hand-eye tests' refinement problem (10 stops, a partial view) with `n_dist` coefficients, γ ≠ 0 if
    `skewed`."""
    problem = _handeye_base()
    K = problem.K.copy()
    if skewed:
        K[0, 1] = 0.8
    dist = np.array([-0.21, 0.09, 1e-3, -5e-4, 0.01, 0.002, -0.001, 0.0005])[:n_dist]
    return dataclasses.replace(problem, K=K, dist=dist)


@pytest.mark.parametrize("n_dist", [0, 4, 5, 8])
@pytest.mark.parametrize("skewed", [False, True], ids=["unskewed", "skewed"])
def test_the_handeye_rows_equal_their_numpy_reference(n_dist: int, skewed: bool,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    problem = _handeye_problem(n_dist, skewed)
    rng = np.random.default_rng(n_dist)
    xs = rng.normal(scale=1e-3, size=(4, 12))
    cases = [(xs, np.ones((4, 10), dtype=bool), False), (xs, ~np.eye(10, dtype=bool)[[0, 3, 6, 9]], False),
             (xs[:2], np.array([np.arange(10) % 2 == 0, np.arange(10) % 2 == 1]), False),
             (xs[:1], np.ones((1, 10), dtype=bool), True)]  # every stop; leave-one-out; halves; per stop
    with_kernel = [handeye_replicates._normal_equations(problem, x, keep, per_stop) for x, keep, per_stop in cases]
    monkeypatch.setattr(native, "_LIB", None)
    for (x, keep, per_stop), got in zip(cases, with_kernel, strict=True):
        want = handeye_replicates._normal_equations(problem, x, keep, per_stop)
        assert [a.tobytes() for a in got] == [b.tobytes() for b in want]


def test_the_handeye_rows_take_numpys_branch_for_a_point_on_the_camera_plane() -> None:
    """A camera-frame point with z = 0 (r² not finite) sends numpy's projection down its rational branch for every
    point: the kernel does too (its second pass), every finite value to the bit."""
    problem = _handeye_problem(5, False)
    m, n, N = 2, 3, len(problem.P)
    rng = np.random.default_rng(4)
    R = np.repeat(np.eye(3)[None, None], m * n, axis=0).reshape(m, n, 3, 3)
    t = np.tile([0.0, 0.0, 800.0], (m, n, 1)) + rng.normal(scale=5.0, size=(m, n, 3))
    t[1, 2, 2] = -problem.P[5, 2]  # board point 5 of replicate 1, stop 2 on the camera's plane z = 0
    observed = problem.observed[None, :n]
    seen = np.ones((m, n, N), dtype=bool)
    got = native.handeye_rows(R, t, problem.P, problem.K, problem.dist, observed, seen, 1.0)
    assert got is not None
    with np.errstate(all="ignore"):
        want = handeye_replicates._handeye_rows(R, t, problem.P, problem.K, problem.dist, observed,
                                                seen[:, :, None, :])
    assert not np.isfinite(got[0]).all()  # that point's rows are not finite …
    for a, b in zip(got, want, strict=True):
        b = b.reshape(a.shape)
        same = np.isfinite(a)
        assert np.array_equal(same, np.isfinite(b)) and a[same].tobytes() == b[same].tobytes()
        # … and a NaN is a NaN: where the two differ, only a NaN's sign bit does (numpy's vector loops and the C
        # code propagate different NaN operands); no figure is made of it
        assert np.array_equal(a, b, equal_nan=True)


def _survey_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses R (5, 3, 3, 3), t (5, 3, 3) mm of 5 candidates × 3 stops: candidate 2's stops all behind the camera
    (no normal equations: the batches' rows then skip it), candidate 3's first stop behind (its corners hidden), and
    the `posed` mask (5, 3) of candidate 4's stops."""
    import cv2

    rng = np.random.default_rng(21)
    R = np.array([[cv2.Rodrigues(rng.normal(scale=0.3, size=3))[0] for _ in range(3)] for _ in range(5)])
    t = rng.uniform([-60, -40, 700], [60, 40, 900], size=(5, 3, 3))
    t[2, :, 2] = -800.0
    t[3, 0, 2] = -800.0
    posed = np.zeros((5, 3), dtype=bool)
    posed[4] = True
    return R, t, posed


@pytest.mark.parametrize(("dist", "cols", "tie", "skew"), [
    ([-0.1, 0.05, 0.001, -0.002, 0.01], [0, 1, 2, 3, 4, 5, 6, 7, 8], False, 0.0),
    ([-0.1, 0.05, 0.001, -0.002, 0.01], [0, 2, 3, 4, 5], True, 0.0),                      # fy tied to fx
    ([-0.1, 0.05, 0.0, 0.0, 0.0], [0, 1, 2, 3, 4, 5], False, 0.0),                        # k3 and p zero: skipped
    ([0.0, 0.0, 0.0, 0.0, 0.0], [0, 1, 2, 3], False, 0.0),                                # no distortion
    ([0.2, -0.1, 0.001, 0.002, 0.03, 0.1, -0.05, 0.02], list(range(12)), False, 0.0),     # rational
    ([0.2, -0.1, 0.0, 0.003, 0.0, 0.1, 0.0, 0.0], [0, 1, 2, 3, 4, 5, 7, 9], True, 0.0),    # rational, sparse
    ([-0.1, 0.05, 0.001, -0.002, 0.01], [0, 1, 2, 3, 4, 5, 6, 7, 8], False, 0.8),         # skewed
    ([0.2, -0.1, 0.001, 0.002, 0.03, 0.1, -0.05, 0.02], list(range(12)), True, 0.8),      # rational, skewed
    ([-0.1, 0.05, 0.001, -0.002, 0.01], None, False, 0.8),                                # known intrinsics
], ids=["k1k2p1p2k3", "tied-fy", "zeros-skipped", "undistorted", "rational", "rational-sparse", "skewed",
        "rational-skewed", "known"])
def test_the_survey_kernel_equals_its_numpy_reference(dist: list[float], cols: list[int] | None, tie: bool,
                                                      skew: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every output of `plan_propagation.survey` (the visibility codes and values, the normal equations) the same
    bytes with the kernel as with numpy's `Pinhole` and `write_jacobian`, over batches of 3 candidates: the first a
    gathered (non-contiguous) one around the candidate without normal equations, the last a partial one."""
    model = CameraModel(fx=1650.0, fy=1640.0, cx=641.0, cy=478.0, dist=np.array(dist), skew=skew,
                        dist_model="rational" if len(dist) == 8 else "k1k2p1p2k3", image_size=(1280, 960))
    board = planner.Board(11, 8, 15.0)
    obj = board.object_points()
    R, t, posed = _survey_scene()
    monkeypatch.setattr(prop, "_POINTS_PER_BATCH", 3 * 3 * len(obj))

    def surveyed() -> list[bytes]:
        code, value, normal, has = prop.survey(model, R, t, planner.board_outline_board(board, 0.0), obj,
                                               (board.rows, board.cols), board.centre_board(), (0.0, 89.0, 1.0, 1),
                                               cols, tie, posed)
        assert has.tolist() == [True, True, False, True, True]
        assert (code[3, 0], code[2].tolist()) == (0, [0, 0, 0])   # "behind"
        return [code.tobytes(), value.tobytes(), normal.tobytes(), has.tobytes()]

    with_kernel = surveyed()
    monkeypatch.setattr(native, "_LIB", None)
    assert surveyed() == with_kernel


def test_a_plan_is_the_same_bytes_without_the_library(monkeypatch: pytest.MonkeyPatch) -> None:
    from vantage.core.plan_cell import cell_from_dict, plan_cell

    cell = cell_from_dict({"candidates": {"rail": {"start_mm": [-840.0, -1050.0, 385.0], "direction": [1.0, 0.0, 0.0],
                                                   "length_mm": 1330.0, "step_mm": 1330.0 / 69}}})
    with_kernel = json.dumps(plan_cell(cell, 4))
    monkeypatch.setattr(native, "_LIB", None)
    assert json.dumps(plan_cell(cell, 4)) == with_kernel


def test_vantage_native_0_switches_it_off() -> None:
    code = "from vantage.core import native; print(native.available())"
    env = {**os.environ, "VANTAGE_NATIVE": "0"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_build_writes_a_loadable_library_and_a_failed_one_leaves_it(tmp_path: Path) -> None:
    out = tmp_path / "libvantage_native.so"
    assert build.build(out) == out and out.stat().st_size > 0
    import ctypes

    assert ctypes.CDLL(str(out)).vantage_native_abi() == native.ABI
    before = out.read_bytes()
    with pytest.raises(RuntimeError, match="cannot run the C compiler 'no-such-cc'"):
        build.build(out, cc="no-such-cc")
    with pytest.raises(RuntimeError, match="failed on jacobian.c"):
        build.build(out, cc="cc -fno-such-option-for-vantage")  # the compiler runs and refuses
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == [out.name]  # no temporary file left behind


def test_a_wheel_with_the_library_is_tagged_for_this_platform(tmp_path: Path) -> None:
    """The wheel carries the library, so it names this interpreter and platform (backend/hatch_build.py), not
    py3-none-any: elsewhere the library would not load. Built offline from the project's own build backend."""
    uv = REPO / ".tools" / "bin" / "uv"
    if not uv.exists():
        pytest.skip("no project uv (.tools/bin/uv: `make setup`)")
    assert native.LIBRARY.exists()
    proc = subprocess.run([str(uv), "build", "--wheel", "--offline", "-o", str(tmp_path)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("*.whl")
    tag = f"cp{sys.version_info.major}{sys.version_info.minor}"
    assert wheel.name.split("-")[2:4] == [tag, tag], wheel.name
    assert not wheel.name.endswith("-none-any.whl")
    assert "vantage/core/native/libvantage_native.so" in zipfile.ZipFile(wheel).namelist()
