"""Frame bursts: the board's slow vibration and the true best averaging level N under the model.

Vibration: frame k of a burst sees the board shifted in the image by w_k = s_1 + … + s_k px
(w_0 = 0, the pose the tracker reads), with steps s_j ~ N(0, σ_w² I₂). Averaging frames 0…N−1
blurs the board along the walk; to first order in the (sub-pixel) shifts the averaged image is the
board shifted by the mean of w_0…w_{N−1}, and its pixel noise falls as 1/√N.

Expected corner error of the N-average, per image axis (px²):
    e²(N) = σ_c²/N + σ_w² · (N−1)(2N−1) / (6N)
where σ_c is the per-frame corner noise, measured by Monte Carlo (`corner_noise_px`) and the
second term is Var(mean of w_0…w_{N−1}) of the random walk, exact. The 2-D RMS error is √2·e(N).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray


def random_walk_px(frames: int, step_px: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """(frames, 2) image shifts w_k of the board per frame, px; w_0 = 0."""
    steps = step_px * rng.standard_normal((max(frames - 1, 0), 2))
    return np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])[:frames]


def expected_error_px(n: int, corner_sigma_px: float, step_px: float) -> float:
    """2-D RMS error (px) of a corner detected in the average of the first `n` frames (module docstring)."""
    var = corner_sigma_px**2 / n + step_px**2 * (n - 1) * (2 * n - 1) / (6 * n)
    return math.sqrt(2 * var)


def best_n(corner_sigma_px: float, step_px: float, candidates: list[int]) -> int:
    """The N among `candidates` with the smallest expected error (ties: the smaller N)."""
    return min(sorted(candidates), key=lambda n: expected_error_px(n, corner_sigma_px, step_px))


def subpix_window(square_px: float) -> int:
    """cornerSubPix half-window, px: about a third of a square (STACK.md §5: too big a window fails)."""
    return int(min(10, max(2, round(0.35 * square_px))))


def corner_noise_px(signal: NDArray[np.float32], corners_uv: NDArray[np.float64], square_px: float,
                    add_noise, trials: int) -> float:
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
