"""X-junctions of a chessboard image: whether a grid's points are chessboard corners, and whether the
printed grid continues past a detected one's edges (a board declared smaller than it is).

Pixel coordinates are OpenCV's (the centre of the top-left pixel is (0, 0)); a grid is a (rows, cols, 2)
px array whose rows run along its second board axis. Images are (h, w) grey, uint8 or float32 on 0…255.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from cv2.typing import MatLike  # OpenCV's own name for the arrays it takes and returns

from vantage.core.board import Board


def square_px(grid: NDArray[np.float64]) -> float:
    """Shortest distance between grid neighbours, px, of a (rows, cols, 2) grid."""
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    return float(min(dx.min(), dy.min()))


def sample(img: MatLike, pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bilinear samples (m,) of a float32 image at `pts` (m, 2) px (the border replicated outside)."""
    p = np.ascontiguousarray(pts.reshape(-1, 1, 2), dtype=np.float32)
    vals = cv2.remap(img, p[..., 0], p[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return vals.reshape(-1).astype(np.float64)


#: A corner predicted past the grid's edge is taken for a printed one when its four quadrants alternate
#: dark/light by at least this fraction of the contrast the detected corners show, with the grid's parity.
EXTENSION_CONTRAST = 0.4
#: An edge continues when this share of its predicted corners that lie inside the image pass, and at
#: least EXTENSION_INSIDE of them lie inside.
EXTENSION_SHARE = 0.75
EXTENSION_INSIDE = 0.6
#: Rows (or columns) looked for past each edge.
MAX_EXTENSION = 3


def junctions(img: MatLike, quads: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(strength, sign) of the X-junctions whose four quadrant centres are `quads` (4, m, 2) px, in the
    cyclic order (+x+y, +x−y, −x−y, −x+y): strength = the least difference between neighbouring quadrants
    (0 at a board's outer edge, where the two outer quadrants are both paper), sign = which diagonal is dark."""
    q = np.array([sample(img, quads[k]) for k in range(4)])
    strength = np.abs(q - np.roll(q, -1, axis=0)).min(axis=0)
    return strength, np.sign((q[0] + q[2]) - (q[1] + q[3]))


def _rows_past_last(grid: NDArray[np.float64], img: MatLike, size: tuple[int, int],
                    most: int = MAX_EXTENSION) -> int:
    """How many further rows of corners continue past the last row of a (rows, cols, 2) px grid (≤ MAX_EXTENSION).

    Each further row is predicted by a homography fitted to the last three rows (lens distortion bends
    a row by far less than a square over that span) and tested as X-junctions against the detected ones.
    """
    rows, cols = grid.shape[:2]
    r, c = np.mgrid[0:rows, 0:cols]
    ex, ey = np.gradient(grid, axis=1), np.gradient(grid, axis=0)
    # 0.3 of a square from the corner: inside the narrower outer squares many printed boards have
    offs = np.array([(1, 1), (1, -1), (-1, -1), (-1, 1)], dtype=np.float64) * 0.3
    quads = np.array([grid + sx * ex + sy * ey for sx, sy in offs]).reshape(4, -1, 2)
    strength, sign = junctions(img, quads)
    parity = np.where((r + c).ravel() % 2 == 0, 1.0, -1.0)
    ref = float(np.median(strength.reshape(rows, cols)[-1]))  # lighting changes across a board
    sigma = float(np.sign(np.median(sign * parity)))
    if ref <= 0 or sigma == 0:
        return 0
    w, h = size
    pts = grid.reshape(-1, 2)
    board_rc = np.column_stack([c.ravel(), r.ravel()]).astype(np.float64)
    found = 0
    while found < most:
        n = len(pts) // cols
        keep = slice((n - 3) * cols, None)
        H, _ = cv2.findHomography(board_rc[keep], pts[keep], 0)
        if H is None:
            return found
        cc = np.arange(cols, dtype=np.float64)

        def at(u: NDArray[np.float64], v: float, H: MatLike = H) -> MatLike:
            uv = np.column_stack([u, np.full_like(u, v)]).reshape(-1, 1, 2)
            return cv2.perspectiveTransform(uv, H).reshape(-1, 2)

        quads = np.array([at(cc + sx, n + sy) for sx, sy in offs])
        inside = np.all((quads[..., 0] >= 0) & (quads[..., 0] <= w - 1) & (quads[..., 1] >= 0)
                        & (quads[..., 1] <= h - 1), axis=0)
        if inside.sum() < max(2, EXTENSION_INSIDE * cols):
            return found
        st, sg = junctions(img, quads)
        par = np.where((n + cc.astype(int)) % 2 == 0, 1.0, -1.0)
        ok = (st >= EXTENSION_CONTRAST * ref) & (sg * par == sigma)  # ref: the last row's contrast
        if ok[inside].mean() < EXTENSION_SHARE:
            return found
        found += 1
        pts = np.vstack([pts, at(cc, float(n))])
        board_rc = np.vstack([board_rc, np.column_stack([cc, np.full(cols, float(n))])])
    return found


#: A grid is made of real corners when its points are X-junctions of at least CLEAN_CONTRAST × the grid's
#: median contrast — every point of a detection, CLEAN_PROBE_SHARE of the probe's: on blurred views, and on
#: boards larger than declared, SB may string a "grid" with points that are not corners (contrast ≈ 0).
CLEAN_CONTRAST = 0.2
CLEAN_PROBE_SHARE = 0.9


def junction_blur_px(grid: NDArray[np.float64]) -> float:
    """Gaussian σ, px, of the blur before the X-junction tests of a (rows, cols, 2) px grid: 0.12 of a square."""
    return max(0.8, 0.12 * square_px(grid))


def clean_grid(grid: NDArray[np.float64], image: NDArray[np.generic], share: float = 1.0,
               blurred: NDArray[np.float32] | None = None) -> bool:
    """Whether at least `share` of the points of a (rows, cols, 2) px grid are X-junctions of the image
    (`blurred`: the image already blurred by `junction_blur_px(grid)`, to share one blur between tests)."""
    if blurred is None:
        blurred = np.asarray(cv2.GaussianBlur(np.asarray(image, dtype=np.float32), (0, 0), junction_blur_px(grid)),
                             dtype=np.float32)
    ex, ey = np.gradient(grid, axis=1), np.gradient(grid, axis=0)
    quads = np.array([grid + 0.3 * (sx * ex + sy * ey) for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
    strength, _ = junctions(blurred, quads.reshape(4, -1, 2))
    ref = float(np.median(strength))
    return ref > 0 and float(np.mean(strength >= CLEAN_CONTRAST * ref)) >= share


def grid_extension(corners_px: NDArray[np.floating], board: Board, image: NDArray[np.generic]) -> tuple[int, int]:
    """(columns, rows) of further corners that continue the printed grid past the edges of the detected
    cols×rows one — (0, 0) for a board declared with its true size; e.g. (0, 1) when it has one more row.

    `corners_px` (cols·rows, 2) px in object-point order; `image` (h, w) grey (uint8, or float32 on 0…255).
    Only edges whose predicted corners lie (mostly) inside the image are judged; a board cut by the image
    border may hide further rows, which this cannot see.
    """
    grid = np.asarray(corners_px, dtype=np.float64).reshape(board.rows, board.cols, 2)
    return extension(grid, image)


def extension(grid: NDArray[np.float64], image: NDArray[np.generic], most: int = MAX_EXTENSION) -> tuple[int, int]:
    """(columns, rows) of further corners past the edges of a (rows, cols, 2) px grid (`grid_extension`)."""
    if grid.shape[0] < 3 or grid.shape[1] < 3:
        return 0, 0
    img = np.asarray(image, dtype=np.float32)
    blurred = cv2.GaussianBlur(img, (0, 0), max(0.8, 0.12 * square_px(grid)))
    size = (img.shape[1], img.shape[0])
    t = grid.transpose(1, 0, 2)
    rows = _rows_past_last(grid, blurred, size, most) + _rows_past_last(grid[::-1], blurred, size, most)
    cols = _rows_past_last(t, blurred, size, most) + _rows_past_last(t[::-1], blurred, size, most)
    return cols, rows
