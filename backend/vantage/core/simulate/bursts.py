"""Frame bursts: the board's slow vibration and the true best averaging level N under the model.

Vibration: frame k of a burst sees the board shifted in the image by w_k = s_1 + … + s_k px
(w_0 = 0, the pose the tracker reads), with steps s_j ~ N(0, σ_w² I₂). Averaging frames 0…N−1
blurs the board along the walk; to first order in the (sub-pixel) shifts the averaged image is the
board shifted by the mean of w_0…w_{N−1}, and its pixel noise falls as 1/√N.

Expected corner error of the N-average, per image axis (px²):
    e²(N) = σ_c²/N + σ_w² · (N−1)(2N−1) / (6N)
where σ_c is the per-frame corner noise, measured by Monte Carlo (`corner_noise_px`) and the
second term is Var(mean of w_0…w_{N−1}) of the random walk, exact. The 2-D RMS error is √2·e(N).

Spikes (optional): each frame after the first is, with probability `spike_rate`, an outlier — the board
jumps by `spike_px` in a uniformly random direction for that frame only (a knock on the cell, a vibration
peak), on top of the walk. The temporal mean moves by 1/N of every spike in its group; the per-pixel
median of a monotone edge moves by the median of the shifts, which ignores a minority of outliers.
`expected_filter_errors_px` compares the two by Monte Carlo of that first-order model (corner noise:
σ_c/√N for the mean, √(π/2)·σ_c/√N for the median, the asymptotic efficiency of a sample median);
spatial filters are not in the model (their effect on corners is measured by the filter study).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import NDArray


def random_walk_px(frames: int, step_px: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """(frames, 2) image shifts w_k of the board per frame, px; w_0 = 0."""
    steps = step_px * rng.standard_normal((max(frames - 1, 0), 2))
    return np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])[:frames]


def spikes_px(frames: int, rate: float, size_px: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """(frames, 2) outlier shifts, px: zero except, with probability `rate`, a jump of `size_px` in a random
    direction at each frame k ≥ 1 (frame 0 is the pose the tracker reads)."""
    hit = rng.random(frames) < rate
    angle = rng.uniform(0.0, 2.0 * math.pi, frames)
    out = size_px * np.column_stack([np.cos(angle), np.sin(angle)]) * hit[:, None]
    if frames:
        out[0] = 0.0
    return out


def expected_filter_errors_px(levels: list[int], corner_sigma_px: float, step_px: float, spike_rate: float,
                              spike_px: float, draws: int = 4000, seed: int = 0) -> dict[str, float]:
    """2-D RMS corner error (px) of the temporal mean and median of the first N frames against the frame-0
    pose, under the module's first-order model, by Monte Carlo (`draws`, seeded): keys ``mean×N``,
    ``median×N``."""
    rng = np.random.default_rng(seed)
    out: dict[str, float] = {}
    for n in sorted(set(levels)):
        w = np.stack([random_walk_px(n, step_px, rng) + spikes_px(n, spike_rate, spike_px, rng)
                      for _ in range(draws)])  # (draws, n, 2)
        noise = rng.standard_normal((draws, 2))
        mean_err = w.mean(axis=1) + noise * corner_sigma_px / math.sqrt(n)
        med_sigma = corner_sigma_px / math.sqrt(n) * (math.sqrt(math.pi / 2) if n > 2 else 1.0)
        med_err = np.median(w, axis=1) + noise * med_sigma
        out[f"mean×{n}"] = float(np.sqrt(np.mean(np.sum(mean_err**2, axis=1))))
        out[f"median×{n}"] = float(np.sqrt(np.mean(np.sum(med_err**2, axis=1))))
    return out


def expected_error_px(n: int, corner_sigma_px: float, step_px: float) -> float:
    """2-D RMS error (px) of a corner detected in the average of the first `n` frames (module docstring)."""
    var = corner_sigma_px**2 / n + step_px**2 * (n - 1) * (2 * n - 1) / (6 * n)
    return math.sqrt(2 * var)


def best_n(corner_sigma_px: float, step_px: float, candidates: list[int]) -> int:
    """The N among `candidates` with the smallest expected error (ties: the smaller N)."""
    return min(sorted(candidates), key=lambda n: expected_error_px(n, corner_sigma_px, step_px))


def subpix_window(square_px: float) -> int:
    """cornerSubPix half-window, px: about a third of a square (docs/opencv-notes.md: too big a window fails)."""
    return int(min(10, max(2, round(0.35 * square_px))))


def corner_noise_px(signal: NDArray[np.float32], corners_uv: NDArray[np.float64], square_px: float,
                    add_noise: Callable[[NDArray[np.float32], int], NDArray[np.uint8]], trials: int) -> float:
    """Per-axis RMS scatter (px) of cornerSubPix corners over `trials` noise realisations of `signal`.

    `signal` (h, w) float32 DN is the noise-free image, `corners_uv` (n, 2) the true corner pixels
    (the refinement starts there), `add_noise(signal, trial) -> uint8 image`.
    """
    win = subpix_window(square_px)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    found = []
    for k in range(trials):
        image = add_noise(signal, k)
        start = corners_uv.reshape(-1, 1, 2).astype(np.float32)
        found.append(cv2.cornerSubPix(image, start, (win, win), (-1, -1), criteria).reshape(-1, 2))
    stack = np.array(found, dtype=np.float64)
    return float(np.sqrt(np.mean(stack.var(axis=0, ddof=1))))
