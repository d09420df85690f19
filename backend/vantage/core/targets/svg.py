"""A printable SVG of a calibration target, at its true size in mm, with its size written on it.

The SVG's width and height are in mm and its user unit is 1 mm, so printing it at 100 % (no "fit to
page") gives the declared board; a 100 mm bar lets the user check the print with a ruler. Board frame
as everywhere (origin at the first inner corner, x along the columns, y along the rows): the origin is
marked, so the printed p1 is the one Vantage labels. The layout follows the board's own convention:
chessboard — the square diagonally outside corner 0 is dark (`vantage.core.detection`'s colour rule);
ChArUco — OpenCV's `CharucoBoard` (markers in its white squares, one SVG cell per marker bit); AprilGrid —
Kalibr's (tags of `tag_mm` including their 2-bit black border, a black square of the gap's size at each gap
crossing, tag 0 at the bottom left: Kalibr's target frame has y up); circle grid — circles of a third of
the spacing.
"""

from __future__ import annotations

from xml.sax.saxutils import escape

import cv2
import numpy as np

from vantage.core.board import Board
from vantage.core.targets.types import DICTIONARIES, AprilGrid, Charuco, CircleGrid, april_dictionary, describe

#: Black border of Kalibr's AprilGrid tags, in bits (its tag side `tag_mm` spans 6 + 2·2 bits for tag36h11).
APRILGRID_BORDER_BITS = 2
#: White margin around the pattern, mm, and the height of the text band below it.
MARGIN_MM = 10.0
TEXT_MM = 24.0


def _rect(x: float, y: float, w: float, h: float) -> str:
    return f'<rect x="{x:.4f}" y="{y:.4f}" width="{w:.4f}" height="{h:.4f}"/>'


def _marker_cells(dictionary: str, marker_id: int, border: int = 1) -> np.ndarray:
    """(n, n) bool, True where the marker (with its `border`-cell black border) is black."""
    d = cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary])
    n = int(d.markerSize) + 2 * border
    return np.asarray(cv2.aruco.generateImageMarker(d, marker_id, n, borderBits=border)) < 128


def _marker(cells: np.ndarray, x0: float, y0: float, side: float) -> list[str]:
    cell = side / cells.shape[0]
    return [_rect(x0 + j * cell, y0 + i * cell, cell, cell) for i, j in zip(*np.nonzero(cells), strict=True)]


def _chessboard(board: Board, dark_first: bool) -> tuple[list[str], float, float, float, float]:
    """Squares of a (cols+1)×(rows+1) chessboard; (shapes, x0, y0, width, height) in board mm."""
    s = board.square_mm
    out = [_rect((i - 1) * s, (j - 1) * s, s, s) for j in range(board.rows + 1) for i in range(board.cols + 1)
           if ((i + j) % 2 == 0) == dark_first]
    return out, -s, -s, (board.cols + 1) * s, (board.rows + 1) * s


def _charuco(board: Charuco) -> tuple[list[str], float, float, float, float]:
    s = board.square_mm
    cv_board = board.cv_board()
    marker_sq = set()
    shapes: list[str] = []
    for corners, marker_id in zip(cv_board.getObjPoints(), np.asarray(cv_board.getIds()).ravel(), strict=True):
        c = np.asarray(corners)[:, :2] - s  # OpenCV's origin is the outer corner; the board frame's the first inner
        i, j = (np.floor((c.mean(axis=0) + s) / s)).astype(int)
        marker_sq.add((int(i), int(j)))
        shapes += _marker(_marker_cells(board.dictionary, int(marker_id)), float(c[0, 0]), float(c[0, 1]),
                          board.marker_mm)
    shapes += [_rect((i - 1) * s, (j - 1) * s, s, s) for j in range(board.rows + 1) for i in range(board.cols + 1)
               if (i, j) not in marker_sq]
    return shapes, -s, -s, (board.cols + 1) * s, (board.rows + 1) * s


def _aprilgrid(grid: AprilGrid) -> tuple[list[str], float, float, float, float]:
    """Kalibr's layout: tag r·tag_cols + c in row r counted *upwards* from the bottom (Kalibr's target frame has
    y up, origin at tag 0's bottom-left corner); drawn here in page coordinates (y down), origin at (0, H)."""
    t, g = grid.tag_mm, grid.tag_mm * grid.spacing
    top = grid.height_mm  # page y of Kalibr's y = 0
    shapes: list[str] = []
    dictionary = april_dictionary(grid.family)
    for r in range(grid.tag_rows):
        for c in range(grid.tag_cols):
            shapes += _marker(_marker_cells(dictionary, r * grid.tag_cols + c, APRILGRID_BORDER_BITS), c * (t + g),
                              top - r * (t + g) - t, t)
    shapes += [_rect(c * (t + g) - g, top - r * (t + g), g, g) for r in range(grid.tag_rows + 1)
               for c in range(grid.tag_cols + 1)]
    return shapes, -g, -g, grid.width_mm + 2 * g, grid.height_mm + 2 * g


def _circles(grid: CircleGrid) -> tuple[list[str], float, float, float, float]:
    r = grid.radius_mm
    pts = grid.object_points()
    shapes = [f'<circle cx="{x:.4f}" cy="{y:.4f}" r="{r:.4f}"/>' for x, y, _ in pts]
    return shapes, -2 * r, -2 * r, grid.width_mm + 4 * r, grid.height_mm + 4 * r


def target_svg(target: Board, title: str = "") -> str:
    """The SVG document of `target` at its true size (width/height in mm, 1 user unit = 1 mm)."""
    if isinstance(target, Charuco):
        shapes, x0, y0, w, h = _charuco(target)
    elif isinstance(target, AprilGrid):
        shapes, x0, y0, w, h = _aprilgrid(target)
    elif isinstance(target, CircleGrid):
        shapes, x0, y0, w, h = _circles(target)
    else:
        shapes, x0, y0, w, h = _chessboard(target, dark_first=True)
    page_w = w + 2 * MARGIN_MM
    page_h = h + 2 * MARGIN_MM + TEXT_MM
    ox, oy = MARGIN_MM - x0, MARGIN_MM - y0  # page position of the drawing's (0, 0)
    origin_y = target.height_mm if isinstance(target, AprilGrid) else 0.0  # Kalibr's origin: bottom left
    size = f"pattern {w:g} × {h:g} mm; inner-corner extent W × H = {target.width_mm:g} × {target.height_mm:g} mm"
    lines = [describe(target), size, "print at 100 % (no fit to page); the bar below must measure 100 mm"]
    if title:
        lines.insert(0, title)
    text_y = MARGIN_MM + h + 6.0
    texts = "".join(f'<text x="{MARGIN_MM:.1f}" y="{text_y + 4.0 * k:.1f}" font-size="3">{escape(t)}</text>'
                    for k, t in enumerate(lines))
    bar_y = text_y + 4.0 * len(lines) - 1.5
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{page_w:.4f}mm" height="{page_h:.4f}mm" '
        f'viewBox="0 0 {page_w:.4f} {page_h:.4f}" data-target-width-mm="{w:g}" data-target-height-mm="{h:g}">\n'
        f'<title>{escape(describe(target))}</title>\n'
        f'<rect x="0" y="0" width="{page_w:.4f}" height="{page_h:.4f}" fill="white"/>\n'
        f'<g id="pattern" fill="black" transform="translate({ox:.4f} {oy:.4f})">{"".join(shapes)}</g>\n'
        f'<g id="origin" fill="none" stroke="red" stroke-width="0.3" transform="translate({ox:.4f} {oy:.4f})">'
        f'<circle cx="0" cy="{origin_y:.4f}" r="1.2"/></g>\n'
        f'<g id="labels" fill="black" font-family="sans-serif">{texts}'
        f'<rect x="{MARGIN_MM:.1f}" y="{bar_y:.1f}" width="100" height="1"/></g>\n'
        '</svg>\n'
    )
