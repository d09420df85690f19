"""The lattice of chessboard X-junctions a view shows, found without a chessboard detector: the seed part
`frame_cut.cut_edges` grows and judges when the declared board was not found.

Pixel coordinates are OpenCV's (the centre of the top-left pixel is (0, 0)); images are (h, w) grey uint8;
a lattice is a (rows, cols, 2) px array, its index (j, i) the lattice point (i, j).

X-junctions are the saddle points of the lightly blurred image: where the Hessian's determinant is strongly
negative (one curvature up, one down), i.e. the saddle response Ixy² − Ixx·Iyy is a large local maximum. A
straight edge has one curvature only (response ≈ 0), the outer corner of a square against the paper a
sixteenth of a junction's. From the strongest junctions the lattice is grown cell by cell: the next point
along each lattice direction is predicted from the point's own steps and taken where a junction lies within
a fraction of a step of it. The largest rectangle of the grown cells is the seed. It is only a place to start:
the cut test fits its grid to the seed refined at full resolution and checks every point it relies on as an
X-junction of the image (`frame_cut`), so a seed holding a point that is not a corner proves nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.frame_cut import quad_junctions

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: Gaussian σ, px, before the second derivatives (on the ≤ 800 px copy the probe searches).
SADDLE_BLUR_PX = 1.5
#: Junction candidates: local maxima of the saddle response over (2·SADDLE_NMS_PX + 1)² px, at least
#: SADDLE_SHARE of the strongest response's, at most MAX_CANDIDATES of them.
SADDLE_NMS_PX = 3
SADDLE_SHARE = 0.02
MAX_CANDIDATES = 3000
#: A lattice point is taken within this fraction of a step from its prediction where it is an X-junction of
#: at least LATTICE_STRENGTH of the start's strength (`_junction_strength`).
LATTICE_TOLERANCE = 0.3
LATTICE_STRENGTH = 0.3
#: Neighbours looked at round a start (real views hold edge points that are no junctions between the
#: corners) and round a predicted lattice point.
START_NEIGHBOURS = 24
GROW_NEIGHBOURS = 4
#: Two candidates are of opposite parity when their orientations' dot product is below −PARITY_DOT.
PARITY_DOT = 0.5
#: Starts tried (the strongest candidates first) before giving up, and the smallest steps, px, and the
#: largest ratio of the two steps' lengths a start may have.
MAX_STARTS = 40
#: Starts are taken among this many strongest candidates.
START_POOL = 400
MIN_STEP_PX = 4.0
MAX_STEP_RATIO = 2.5


def saddle_points(g: NDArray[np.float32]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(points (n, 2) px, orientations (n, 2)) of the X-junction candidates of a blurred grey float32 image,
    strongest first. An orientation is the unit vector (Ixx − Iyy, 2·Ixy)/norm: the Hessian's principal axes
    doubled in angle, so that it turns by half a turn between two corners one square apart (the dark diagonal
    turns by 90°) and stays between diagonal neighbours — the chessboard's parity."""
    ixx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    iyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    ixy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    s = ixy * ixy - ixx * iyy
    top = float(s.max())
    if top <= 0:
        return np.zeros((0, 2)), np.zeros((0, 2))
    peak = cv2.dilate(s, np.ones((2 * SADDLE_NMS_PX + 1,) * 2, np.uint8))
    ys, xs = np.nonzero(s >= SADDLE_SHARE * top)  # a few thousand of the copy's pixels: then the maxima
    at_peak = s[ys, xs] >= peak[ys, xs]
    ys, xs = ys[at_peak], xs[at_peak]
    order = np.argsort(s[ys, xs])[::-1][:MAX_CANDIDATES]
    ys, xs = ys[order], xs[order]
    axis = np.column_stack([ixx[ys, xs] - iyy[ys, xs], 2.0 * ixy[ys, xs]]).astype(np.float64)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    return np.column_stack([xs, ys]).astype(np.float64), axis


def _other_parity_neighbours(pts: NDArray[np.float64], axis: NDArray[np.float64], tree: cKDTree,
                             count: int) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
    """(indices (count, m), mask (count, m)) of the START_NEIGHBOURS nearest neighbours of each of the first
    `count` candidates and which of them are of the other parity (`saddle_points`) — in one batch query."""
    _, nn = tree.query(pts[:count], min(START_NEIGHBOURS + 1, len(pts)))
    nn = np.asarray(nn).reshape(count, -1)[:, 1:]
    valid = nn < len(pts)
    safe = np.where(valid, nn, 0)
    return nn, valid & (np.einsum("kmc,kc->km", axis[safe], axis[:count]) < -PARITY_DOT)


def _start_steps(pts: NDArray[np.float64], k: int, idx: NDArray[np.intp]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The two lattice steps (2,) px at point `k` from its four nearest neighbours of the other parity `idx`
    (`_other_parity_neighbours`): they must be two pairs of opposite steps; None where they are not (an edge
    of the board, clutter)."""
    if len(idx) < 4:
        return None
    v = pts[idx] - pts[k]
    lengths = np.linalg.norm(v, axis=1)
    if lengths.min() < MIN_STEP_PX:
        return None
    a = v[0]
    opposite = int(np.argmin([np.linalg.norm(a + u) for u in v[1:]])) + 1
    rest = [m for m in range(1, 4) if m != opposite]
    b, c = v[rest[0]], v[rest[1]]
    if np.linalg.norm(a + v[opposite]) > LATTICE_TOLERANCE * lengths[0] or \
            np.linalg.norm(b + c) > LATTICE_TOLERANCE * max(np.linalg.norm(b), np.linalg.norm(c)):
        return None
    ea, eb = (a - v[opposite]) / 2, (b - c) / 2
    la, lb = np.linalg.norm(ea), np.linalg.norm(eb)
    if max(la, lb) > MAX_STEP_RATIO * min(la, lb) or abs(ea[0] * eb[1] - ea[1] * eb[0]) < 0.5 * la * lb:
        return None  # steps of very different length, or less than 30° apart
    return ea, eb


def _local_steps(pts: NDArray[np.float64], cells: dict[tuple[int, int], int], cell: tuple[int, int],
                 fallback: tuple[NDArray[np.float64], NDArray[np.float64]]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The lattice steps (2,) px at `cell` from its grown neighbours (the mean of the steps to them along each
    direction), `fallback`'s along a direction with none."""
    i, j = cell
    out = []
    for ahead, behind, default in (((i + 1, j), (i - 1, j), fallback[0]), ((i, j + 1), (i, j - 1), fallback[1])):
        a, b = cells.get(ahead), cells.get(behind)
        if a is not None and b is not None:
            out.append((pts[a] - pts[b]) / 2)
        elif a is not None:
            out.append(pts[a] - pts[cells[cell]])
        elif b is not None:
            out.append(pts[cells[cell]] - pts[b])
        else:
            out.append(default)
    return out[0], out[1]


def _junction_strengths(g: NDArray[np.float32], p: NDArray[np.float64], ea: NDArray[np.float64],
                        eb: NDArray[np.float64]) -> NDArray[np.float64]:
    """(m,) X-junction strengths (grey levels) at points `p` (m, 2) px of the blurred image `g` whose lattice
    steps are `ea`, `eb` (m, 2) px: the least difference between neighbouring quadrants, sampled 0.3 of a step
    along the diagonals (≈ 0 at the outer corner of a square against the paper, where two quadrants are paper)."""
    quads = np.array([p + 0.3 * (sa * ea + sb * eb) for sa, sb in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
    strength, _ = quad_junctions(g, quads)
    return strength


#: The four lattice steps from a cell, (di, dj), in the order the growth tries them.
_DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _grow(pts: NDArray[np.float64], axis: NDArray[np.float64], g: NDArray[np.float32], tree: cKDTree, k: int,
          steps: tuple[NDArray[np.float64], NDArray[np.float64]], used: set[int]) -> dict[tuple[int, int], int]:
    """Lattice cell (i, j) → candidate index, grown breadth first from candidate `k` at (0, 0) with its `steps`
    through candidates of alternating parity that are X-junctions of the blurred image `g` (one batch of
    image samples per ring of cells), none of the candidates `used` by a lattice grown before."""
    cells = {(0, 0): k}
    own = {(0, 0): (steps[0].copy(), steps[1].copy())}
    floor = LATTICE_STRENGTH * float(_junction_strengths(g, pts[k:k + 1], steps[0][None], steps[1][None])[0])
    taken = set(used) | {k}  # the candidates in this lattice or an earlier one
    frontier = [(0, 0)]
    while frontier:
        parents, nexts, signs = [], [], []
        for cell in frontier:
            for di, dj in _DIRECTIONS:
                nxt = (cell[0] + di, cell[1] + dj)
                if nxt not in cells:
                    parents.append(cell)
                    nexts.append(nxt)
                    signs.append((di, dj))
        if not parents:
            break
        parent = np.fromiter((cells[c] for c in parents), dtype=np.intp, count=len(parents))
        ea = np.array([own[c][0] for c in parents])
        eb = np.array([own[c][1] for c in parents])
        sign = np.array(signs, dtype=np.float64)
        step = sign[:, :1] * ea + sign[:, 1:] * eb
        dist, near = tree.query(pts[parent] + step, GROW_NEIGHBOURS)
        near = np.minimum(near, len(pts) - 1)  # (a missing neighbour is "at infinity": dist says so)
        fits = (dist <= LATTICE_TOLERANCE * np.linalg.norm(step, axis=1)[:, None]) \
            & (np.einsum("mkc,mc->mk", axis[near], axis[parent]) < -PARITY_DOT)
        ok = fits.any(axis=1)
        idx = near[np.arange(len(parents)), np.argmax(fits, axis=1)]  # the nearest candidate that fits
        if ok.any():
            strong = np.zeros(len(parents), dtype=bool)
            strong[ok] = _junction_strengths(g, pts[idx[ok]], ea[ok], eb[ok]) >= floor
            ok &= strong
        added = []
        for cell, nxt, m, good in zip(parents, nexts, idx.tolist(), ok.tolist(), strict=True):
            if good and nxt not in cells and m not in taken:
                cells[nxt] = m
                taken.add(m)
                own[nxt] = own[cell]
                added.append(nxt)
        for nxt in added:
            own[nxt] = _local_steps(pts, cells, nxt, own[nxt])
        frontier = added
    return cells


def _largest_rectangle(filled: NDArray[np.bool_]) -> tuple[int, int, int, int]:
    """(row0, col0, rows, cols) of the largest all-True rectangle of a 2-D boolean array (rows·cols 0 if none)."""
    best = (0, 0, 0, 0)
    heights = np.zeros(filled.shape[1], dtype=int)
    for r in range(filled.shape[0]):
        heights = np.where(filled[r], heights + 1, 0)
        stack: list[int] = []
        for c in range(len(heights) + 1):
            hgt = heights[c] if c < len(heights) else 0
            while stack and heights[stack[-1]] >= hgt:
                top = stack.pop()
                left = stack[-1] + 1 if stack else 0
                area = int(heights[top]) * (c - left)
                if area > best[2] * best[3]:
                    best = (r - int(heights[top]) + 1, left, int(heights[top]), c - left)
            stack.append(c)
    return best


def junction_lattice(img8: NDArray[np.uint8], smallest: int = 3, enough: int | None = None
                     ) -> NDArray[np.float64] | None:
    """The largest rectangular lattice (rows, cols, 2) px of X-junctions in a grey image, at least
    `smallest` × `smallest`, or None. Candidates are tried strongest first (MAX_STARTS starts, fewer once a
    lattice of `enough` points is found)."""
    g = np.asarray(cv2.GaussianBlur(img8.astype(np.float32), (0, 0), SADDLE_BLUR_PX), dtype=np.float32)
    pts, axis = saddle_points(g)
    if len(pts) < smallest * smallest:
        return None
    from scipy.spatial import cKDTree  # here: scipy.spatial costs every importer of the detector ≈ 38 MB

    tree = cKDTree(pts)
    near, other = _other_parity_neighbours(pts, axis, tree, min(len(pts), START_POOL))
    best: NDArray[np.float64] | None = None
    covered: set[int] = set()
    starts = 0
    for k in range(len(near)):
        if starts >= MAX_STARTS or (best is not None and enough is not None and best.size // 2 >= enough):
            break
        if k in covered:
            continue  # a start inside a lattice already grown grows the same lattice
        steps = _start_steps(pts, k, near[k][other[k]][:4])
        starts += 1
        if steps is None:
            continue
        cells = _grow(pts, axis, g, tree, k, steps, covered)  # lattices are disjoint: none grown twice
        covered.update(cells.values())
        ij = np.array(list(cells))
        lo = ij.min(axis=0)
        filled = np.zeros(tuple(ij.max(axis=0) - lo + 1)[::-1], dtype=bool)
        filled[ij[:, 1] - lo[1], ij[:, 0] - lo[0]] = True
        r0, c0, rows, cols = _largest_rectangle(filled)
        if rows < smallest or cols < smallest or (best is not None and rows * cols <= best.shape[0] * best.shape[1]):
            continue
        lattice = np.empty((rows, cols, 2))
        for r in range(rows):
            for c in range(cols):
                lattice[r, c] = pts[cells[(c0 + c + lo[0], r0 + r + lo[1])]]
        best = lattice
    return best
