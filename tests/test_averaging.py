"""Frame averaging: exact float32 means, disjoint groups, and the study on rendered noisy bursts."""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np
import pytest

from vantage.core.averaging import averaged_burst, averaging_study, group_burst, mean_frames
from vantage.core.board import Board
from vantage.core.rotation import matrix_from_zyx
from vantage.errors import InvalidInputError

BOARD = Board(cols=9, rows=6, square_mm=25.0)
K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
DIST = np.zeros(5)
SIZE = (640, 480)
TEXTURE_PX_PER_MM = 8.0
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-6)
NOISE_GREY = 8.0
POSES = [  # cam_from_board rvec (rad), tvec (mm): squares of ≈ 22–25 px
    ([0.2, -0.3, 0.05], [-100.0, -60.0, 600.0]),
    ([-0.1, 0.25, 0.0], [-80.0, -50.0, 650.0]),
    ([0.15, 0.1, -0.1], [-150.0, -80.0, 700.0]),
    ([-0.2, -0.15, 0.1], [-60.0, -20.0, 620.0]),
    ([0.05, 0.3, 0.0], [-120.0, -90.0, 680.0]),
]


@lru_cache(maxsize=1)
def _texture() -> np.ndarray:
    """Checkerboard in the board plane, 1 = white, one white square of margin; pixel (u, v) is at
    X = (u + 0.5)/ppm − 2s, Y = (v + 0.5)/ppm − 2s (mm, board frame)."""
    s = BOARD.square_mm
    u = (np.arange(int((BOARD.cols + 3) * s * TEXTURE_PX_PER_MM)) + 0.5) / TEXTURE_PX_PER_MM - 2 * s
    v = (np.arange(int((BOARD.rows + 3) * s * TEXTURE_PX_PER_MM)) + 0.5) / TEXTURE_PX_PER_MM - 2 * s
    X, Y = np.meshgrid(u, v)
    inside = (X > -s) & (X < BOARD.cols * s) & (Y > -s) & (Y < BOARD.rows * s)
    black = inside & ((np.floor(X / s) + np.floor(Y / s)) % 2 == 0)
    return np.where(black, 0.0, 1.0).astype(np.float32)


def render(rvec: list[float], tvec: list[float], supersample: int = 4) -> np.ndarray:
    """Noise-free float32 grey image (50 black, 205 white) of the board at cam_from_board (rvec, tvec):
    warpPerspective of the texture through K·[r1 r2 t] at 4× resolution, area-averaged down, σ 0.7 px blur."""
    R = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    s, ppm, ss = BOARD.square_mm, TEXTURE_PX_PER_MM, supersample
    board_from_tex = np.array([[1 / ppm, 0, 0.5 / ppm - 2 * s], [0, 1 / ppm, 0.5 / ppm - 2 * s], [0, 0, 1]])
    image_from_tex = K @ np.column_stack([R[:, 0], R[:, 1], tvec]) @ board_from_tex
    big_from_image = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1]])
    big = cv2.warpPerspective(_texture(), big_from_image @ image_from_tex, (SIZE[0] * ss, SIZE[1] * ss),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=1.0)
    img = cv2.GaussianBlur(cv2.resize(big, SIZE, interpolation=cv2.INTER_AREA), (0, 0), 0.7)
    return (50.0 + 155.0 * img).astype(np.float32)


def noisy_burst(clean: np.ndarray, k: int, seed: int) -> list[np.ndarray]:
    """k uint8 frames: the static image plus independent Gaussian noise (σ = 8 grey levels) per frame."""
    rng = np.random.default_rng(seed)
    return [np.clip(np.rint(clean + rng.normal(0.0, NOISE_GREY, clean.shape)), 0, 255).astype(np.uint8)
            for _ in range(k)]


def detect(frame_u8: np.ndarray, frame_f32: np.ndarray) -> np.ndarray | None:
    """The test's own detector: classic findChessboardCorners on uint8, cornerSubPix on float32."""
    ok, corners = cv2.findChessboardCorners(frame_u8, BOARD.pattern_size,
                                            flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    corners = cv2.cornerSubPix(frame_f32, corners.astype(np.float32), (5, 5), (-1, -1), SUBPIX)
    return corners.reshape(-1, 2).astype(np.float64)


def test_mean_of_32_saturated_uint8_frames_is_exactly_255() -> None:
    frames = [np.full((960, 1280), 255, dtype=np.uint8)] * 32
    mean = mean_frames(frames)
    assert mean.dtype == np.float32 and mean.shape == (960, 1280)
    assert np.all(mean == 255.0)
    assert np.all(mean_frames(frames[:3]) == 255.0)  # N not a power of two: divide, not × 1/N


def test_mean_matches_float64_mean_and_keeps_colour() -> None:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(7)]
    expected = np.mean(np.stack(frames).astype(np.float64), axis=0)
    assert np.max(np.abs(mean_frames(frames) - expected)) < 1e-4


def test_mean_rejects_bad_frames() -> None:
    a = np.zeros((4, 5), np.uint8)
    with pytest.raises(InvalidInputError, match="at least one frame"):
        mean_frames([])
    with pytest.raises(InvalidInputError, match="frame 1 is uint8 \\(4, 6\\)"):
        mean_frames([a, np.zeros((4, 6), np.uint8)])
    with pytest.raises(InvalidInputError, match="int64"):
        mean_frames([a.astype(np.int64)])


def test_groups_are_disjoint_consecutive_and_drop_the_remainder() -> None:
    frames = [np.full((2, 2), i, np.uint8) for i in range(70)]
    groups = group_burst(frames, 16)
    assert [[int(f[0, 0]) for f in g] for g in groups] == [list(range(i, i + 16)) for i in (0, 16, 32, 48)]
    means = averaged_burst(frames, 16)
    assert [float(m[0, 0]) for m in means] == [7.5, 23.5, 39.5, 55.5]
    with pytest.raises(InvalidInputError, match="positive integer"):
        group_burst(frames, 0)
    with pytest.raises(InvalidInputError, match="70 frames cannot make a group of 71"):
        group_burst(frames, 71)


def test_averaging_reduces_corner_scatter_as_one_over_root_n() -> None:
    """N = 1 vs N = 16 on static bursts of 64 frames (2 stops): the ratio of corner scatters is √16 = 4.

    Tolerance: a pooled RMS over ν scalar degrees of freedom has a relative sd of 1/√(2ν); here
    ν = 2 axes · 54 corners · Σ(k − 1) over stops, k = 64/N groups. The ratio's sd combines both; 4 sd.
    (The detector's bias is the same in every group of a static scene, so it does not enter the scatter.)"""
    bursts = {f"{i:02d}": noisy_burst(render(*POSES[i]), 64, seed=i) for i in range(2)}
    study = averaging_study(bursts, detect, K, DIST, BOARD, levels=(1, 16))
    by_n = {lv.n_frames: lv for lv in study.levels}
    assert by_n[1].detected == 128 and by_n[16].detected == 8
    assert (by_n[1].scatter_dof, by_n[16].scatter_dof) == (2 * 63, 2 * 3)
    ratio = by_n[1].corner_scatter_px / by_n[16].corner_scatter_px
    nu = {n: 2 * BOARD.n_corners * sum(64 // n - 1 for _ in bursts) for n in (1, 16)}
    rel_sd = math.sqrt(1 / (2 * nu[1]) + 1 / (2 * nu[16]))
    assert abs(ratio / 4.0 - 1.0) < 4 * rel_sd, (ratio, rel_sd)
    assert by_n[16].pose_scatter_mm < by_n[1].pose_scatter_mm
    assert study.best_n == 16 and "pose scatter" in study.criterion


def test_study_with_a_tracker_registers_each_level() -> None:
    """Tracker readings = a known tracker_from_cam applied to the true board centres (no tracker noise):
    the error at N = 16 is below N = 1, a level longer than the burst is skipped with a note."""
    R, t = matrix_from_zyx(1.0, 0.3, -2.0), np.array([1500.0, 200.0, -300.0])
    bursts, tracker = {}, {}
    for i, (rvec, tvec) in enumerate(POSES):
        stop = f"{i:02d}"
        bursts[stop] = noisy_burst(render(rvec, tvec), 16, seed=10 + i)
        centre_cam = cv2.Rodrigues(np.array(rvec))[0] @ BOARD.centre_board() + np.array(tvec)
        tracker[stop] = R @ centre_cam + t
    study = averaging_study(bursts, detect, K, DIST, BOARD, p_tracker_mm=tracker, levels=(1, 16, 32))
    by_n = {lv.n_frames: lv for lv in study.levels}
    assert by_n[32].registration is None and "no burst has 32 frames" in by_n[32].note
    reg1, reg16 = by_n[1].registration, by_n[16].registration
    assert reg1 is not None and reg16 is not None and reg1.stops == tuple(bursts)
    assert reg16.overall_mm < reg1.overall_mm
    assert min(reg1.ex_mm, reg1.ey_mm, reg1.ez_mm) > 0.0
    assert study.best_n == 16 and "overall detection error" in study.criterion


def test_study_rejects_a_detector_with_the_wrong_corner_count() -> None:
    burst = noisy_burst(render(*POSES[0]), 2, seed=3)
    with pytest.raises(InvalidInputError, match="returned 10 corners, board 9x6 needs 54"):
        averaging_study({"01": burst}, lambda u8, f32: np.zeros((10, 2)), K, DIST, BOARD, levels=(1,))


def test_study_in_threads_gives_the_same_figures_and_reads_each_burst_once() -> None:
    """workers=2 detects a stop's N-averages in threads: every figure equals the serial study's exactly,
    and a lazy mapping is read once per stop (the import reads a stop's files on access)."""
    from collections.abc import Mapping

    bursts = {f"{i:02d}": noisy_burst(render(*POSES[i]), 8, seed=20 + i) for i in range(2)}
    reads: list[str] = []

    class Lazy(Mapping):
        def __getitem__(self, stop):
            reads.append(stop)
            return bursts[stop]

        def __iter__(self):
            return iter(bursts)

        def __len__(self) -> int:
            return len(bursts)

    serial = averaging_study(bursts, detect, K, DIST, BOARD, levels=(1, 2, 4))
    threaded = averaging_study(Lazy(), detect, K, DIST, BOARD, levels=(1, 2, 4), workers=2)
    assert sorted(reads) == sorted(bursts)
    for a, b in zip(serial.levels, threaded.levels, strict=True):
        assert (a.n_frames, a.groups_per_stop, a.detected) == (b.n_frames, b.groups_per_stop, b.detected)
        assert (a.corner_scatter_px, a.pose_scatter_mm, a.reproj_rms_px) == (
            b.corner_scatter_px, b.pose_scatter_mm, b.reproj_rms_px)
    assert serial.best_n == threaded.best_n
