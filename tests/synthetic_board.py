"""Render checkerboard images for detection tests: a synthetic texture warped into a pinhole view.

Not a test module (no `test_` prefix); the test files import it. Pixel convention OpenCV's (centre of the
top-left pixel is (0, 0)); board frame as `vantage.core.board` (origin at the first inner corner, mm).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board


def board_texture(board: Board, px_per_mm: float, margin_squares: float = 1.0) -> tuple[NDArray[np.uint8], NDArray]:
    """(texture, tex_from_board) — a uint8 image of the board and the 3×3 map from board mm to texture px.

    The square outside inner corner 0 (diagonally) is dark; white paper margin of `margin_squares` squares.
    """
    s = board.square_mm * px_per_mm
    n_x, n_y = board.cols + 1, board.rows + 1
    m = margin_squares * s
    w, h = int(round(n_x * s + 2 * m)), int(round(n_y * s + 2 * m))
    u = (np.arange(w) + 0.5 - m) / s
    v = (np.arange(h) + 0.5 - m) / s
    iu, iv = np.floor(u).astype(int), np.floor(v).astype(int)
    inside = (iu[None, :] >= 0) & (iu[None, :] < n_x) & (iv[:, None] >= 0) & (iv[:, None] < n_y)
    dark = ((iu[None, :] + iv[:, None]) % 2 == 0) & inside
    tex = np.where(dark, 20, 235).astype(np.uint8)
    # board (0,0) mm = inner corner 0 = texture point (m + s, m + s) in continuous coordinates, minus 0.5 px centre
    tex_from_board = np.array([[px_per_mm, 0, m + s - 0.5], [0, px_per_mm, m + s - 0.5], [0, 0, 1.0]])
    return tex, tex_from_board


def render_view(board: Board, K: NDArray, rvec: NDArray, tvec_mm: NDArray, image_size: tuple[int, int],
                px_per_mm: float = 4.0, noise_sigma: float = 0.0, blur_sigma: float = 0.6,
                seed: int = 0, background: int = 128) -> NDArray[np.uint8]:
    """A uint8 grey image (h, w) of `board` at pose cam_from_board (rvec rad, tvec mm) through pinhole K."""
    tex, tex_from_board = board_texture(board, px_per_mm)
    R = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
    img_from_board = K @ np.column_stack([R[:, 0], R[:, 1], np.asarray(tvec_mm, dtype=np.float64)])
    H = img_from_board @ np.linalg.inv(tex_from_board)
    # anti-alias: blur the texture by its reduction factor (texture px per image px at the board centre)
    reduction = px_per_mm * float(tvec_mm[2]) / float(K[0, 0])
    if reduction > 1.5:
        tex = cv2.GaussianBlur(tex, (0, 0), 0.5 * reduction)
    w, h = image_size
    img = cv2.warpPerspective(tex, H, (w, h), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    out = img.astype(np.float64)
    if blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma)
    if noise_sigma > 0:
        out += np.random.default_rng(seed).normal(0.0, noise_sigma, out.shape)
    return np.clip(np.round(out), 0, 255).astype(np.uint8)


def true_corners(board: Board, K: NDArray, rvec: NDArray, tvec_mm: NDArray) -> NDArray[np.float64]:
    """(n, 2) projected inner corners, px, in the board's row-major object-point order."""
    pts, _ = cv2.projectPoints(board.object_points(), np.asarray(rvec, float), np.asarray(tvec_mm, float), K, None)
    return pts.reshape(-1, 2)
