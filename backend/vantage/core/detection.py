"""Chessboard corner detection with a canonical corner order and a bounded time on failing views.

Pixel coordinates are OpenCV's (the centre of the top-left pixel is (0, 0)); corners come out as
(cols·rows, 2) float64 px in the board's row-major object-point order (`Board.object_points`): index
r·cols + c is board point (c·s, r·s, 0).

**Canonical order.** OpenCV may start its grid at either end (and, for a square board, along either
axis, even mirrored). Vantage re-orders every detection by three rules, in this order:

1. *Handedness*: board x (along a row) and board y (down the columns) must turn like image u and v,
   i.e. cross(x_img, y_img) > 0. Then board z points away from the camera — the board is seen from its
   printed side — and a mirrored (transposed) grid is never returned.
2. *Colour* (non-square boards with cols + rows odd, where the pattern itself is not symmetric under a
   half turn): the board's corner square diagonally outside corner 0 is **dark**. This is physical: the
   same printed corner is p1 however the board or the camera is turned.
3. *Image* (every other board — square ones, and cols + rows even — or when the colour test is
   inconclusive): among the remaining candidates, board x points as nearly as possible along image +u.
   Labels then follow the image; the decision flips only where board x is perpendicular to +u (non-square)
   or at 45° from it (square); `order_margin` says how far a view is from that flip.

**Bounded failure, never a false rejection.** Classic `findChessboardCorners` with adaptive thresholds takes seconds
to *fail* on a board partly out of frame (docs/opencv-notes.md: 2.6 s; 3–12 s measured here), and even a
plain-threshold search is slow on noisy full-size images (0.5–0.7 s per 1280×960 view). The default detector runs
the classic detector with a plain threshold (flags 0) on a copy halved until its long side is ≤ 800 px
(milliseconds, robust to noise), then — for larger images, where that copy can shrink the squares below what the
detector resolves — on a copy halved to ≤ 1600 px and blurred by 1 px (≈ 5 ms to succeed, ≈ 15 ms to fail), and
never the adaptive classic search. Where both fail, the *probes* look for the part of the board the view shows:
first the largest lattice of X-junctions (saddle points) on the ≤ 800 px copy (`frame_cut_lattice`, ≈ 5–10 ms, no
chessboard detector), then SB with LARGER for the largest grid of any size on that copy (≈ 30–100 ms — its strongly
textured region first, `_board_roi`, ≈ 10–30 ms —) and on the ≤ 1600 px copy (≈ 0.1–0.3 s). Where the first
classic pass fails on a view whose strongly textured region reaches the image border (a board the border may cut),
the lattice of that region runs before the second pass (≈ 10–20 ms to fail at 1280×960), and a cut it proves ends
the search there. The probes only speed
the search up: the view is declared partly out of frame only when the grid fitted to the part seen (a homography
with one radial term, so that it bends like the lens; `frame_cut`), grown by every further row of corners the image
shows, puts a declared corner outside the image or within a few px of its border however the part sits in the board.
Otherwise every pass runs: `findChessboardCornersSB` at full resolution with flags 0 (the fastest where it
succeeds), with NORMALIZE | EXHAUSTIVE, then with ACCURACY added (blurred boards; skipped when the probe saw a board
larger than declared); no flag set finds a superset of the others' boards on real views. The "sb" detector runs SB
with flags 0 first, then the probes, the other SB passes and the classic passes last. A failing view's message names
the passes tried and what the probe saw. Corners are then refined with `cornerSubPix` on the full-resolution,
unblurred image (float32 if averaged), with a window sized from the square size in pixels, and every point must be
an X-junction of the image.

**Board size.** `grid_extension` looks for further rows and columns of corners past the detected grid's
edges; `board_size_hint` turns them (and the probe's sizes where the board was not found) into a warning
naming the likely true size of a board declared too small.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.detection_chain import (
    CLASSIC_MAX_SIDE,
    DETECTORS,
    SUBPIX_CRITERIA,
    Detector,
    not_found_message,
    raw_detect,
    subpix_half_window,
)
from vantage.core.junctions import clean_grid as _clean_grid
from vantage.core.junctions import grid_extension
from vantage.core.junctions import sample as _sample
from vantage.core.junctions import square_px as _square_px
from vantage.errors import InvalidInputError

__all__ = ["CLASSIC_MAX_SIDE", "DETECTORS", "Detection", "Detector", "canonical_order", "decode_image",
           "detect_bytes", "detect_corners", "detect_file", "grid_extension", "grid_outliers", "read_image",
           "subpix_half_window"]

Reason = Literal["unreadable", "too_small", "not_found", "wrong_corner_count", "inconsistent_grid"]

#: Smallest usable square, px: below this neither detector nor cornerSubPix is reliable.
MIN_SQUARE_PX = 6.0


@dataclass(frozen=True)
class Detection:
    """Outcome of detecting `board` in one image — found or not, as data (for batch use).

    `corners_px` (cols·rows, 2) px in canonical order, or None when not found; then `reason` and `message`
    say why. `detector` is the one that found the grid ("classic" or "sb"); `order_rule` the rule that
    fixed the order ("colour" or "image") and `order_margin` its margin (colour: contrast ratio 0…1;
    image: difference of cosines between the best and next candidate, 0…2). `extra_grid` (cols, rows)
    counts the further columns and rows of corners the printed grid has past the declared one (a board
    declared too small: `grid_extension`); `grid_seen` (cols, rows) is the largest grid the probe saw in
    a view whose board was not found, or None.
    """

    name: str
    image_size: tuple[int, int]
    corners_px: NDArray[np.float64] | None = None
    reason: Reason | None = None
    message: str = ""
    detector: Detector | None = None
    order_rule: Literal["colour", "image"] | None = None
    order_margin: float = 0.0
    square_px: float = 0.0
    seconds: float = 0.0
    extra_grid: tuple[int, int] = (0, 0)
    grid_seen: tuple[int, int] | None = None

    @property
    def found(self) -> bool:
        return self.corners_px is not None


def decode_image(data: bytes, name: str = "image") -> NDArray[np.uint8] | NDArray[np.float32]:
    """Decode png/jpg/tif bytes to a grey (h, w) image: uint8, or float32 on 0…255 for 16-bit/float files.

    Raises InvalidInputError naming `name` when the bytes are not an image OpenCV can decode.
    """
    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE | cv2.IMREAD_ANYDEPTH) if buf.size else None
    if img is None or img.size == 0:
        raise InvalidInputError(f"{name}: not an image (expected PNG, JPEG or TIFF bytes, got {len(data)} bytes)")
    if img.dtype == np.uint16:
        return (img.astype(np.float32) / 257.0).astype(np.float32)
    if img.dtype != np.uint8:
        return img.astype(np.float32)
    return img.astype(np.uint8, copy=False)


def read_image(path: str | Path) -> NDArray[np.uint8] | NDArray[np.float32]:
    """Read and decode an image file (see `decode_image`); raises InvalidInputError if unreadable."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InvalidInputError(f"{p.name}: cannot read file ({exc.strerror})") from exc
    return decode_image(data, p.name)


def _as_grey(image: NDArray[np.generic]) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """(uint8 copy for detection, float32 copy for sub-pixel refinement) of a grey or BGR image."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img.astype(np.float32), cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2:
        raise InvalidInputError(f"image must be (h, w) grey or (h, w, 3) BGR, got shape {np.shape(image)}")
    if not np.all(np.isfinite(img)):
        raise InvalidInputError("image contains NaN or inf")
    refine = img.astype(np.float32)
    detect = img if img.dtype == np.uint8 else np.clip(np.rint(refine), 0, 255).astype(np.uint8)
    return detect, refine


#: A corner further than this fraction of a square from where its grid neighbours put it is misplaced.
GRID_TOLERANCE = 0.25


def _neighbour_prediction(grid: NDArray[np.float64], axis: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(prediction, available) of every corner of a (rows, cols, 2) grid from its neighbours along `axis`.

    Interior corners: the midpoint of the two neighbours; edge corners: linear extrapolation from the next
    two. Perspective and lens distortion bend a row by far less than a square over three corners.
    """
    g = np.moveaxis(grid, axis, 0)
    pred = np.full_like(g, np.nan)
    pred[1:-1] = (g[:-2] + g[2:]) / 2
    if g.shape[0] >= 3:
        pred[0] = 2 * g[1] - g[2]
        pred[-1] = 2 * g[-2] - g[-3]
    return np.moveaxis(pred, 0, axis), np.moveaxis(~np.isnan(pred[..., 0]), 0, axis)


def grid_outliers(corners_px: NDArray[np.float64], board: Board, square_px: float) -> NDArray[np.bool_]:
    """(cols·rows,) True where a corner sits more than GRID_TOLERANCE·square from its neighbours'
    prediction along **both** grid directions (so one misplaced corner flags itself, not its neighbours).

    `corners_px` (cols·rows, 2) px in object-point order (row-major); `square_px` the square size, px.
    """
    grid = np.asarray(corners_px, dtype=np.float64).reshape(board.rows, board.cols, 2)
    limit = GRID_TOLERANCE * square_px
    bad = np.ones((board.rows, board.cols), dtype=bool)
    for axis in (0, 1):
        pred, ok = _neighbour_prediction(grid, axis)
        dev = np.linalg.norm(np.nan_to_num(pred - grid), axis=2)
        bad &= ~ok | (dev > limit)
    return bad.ravel()


def _repair(corners: NDArray[np.float64], board: Board, square_px: float, imgf: NDArray[np.float32],
            hw: int) -> NDArray[np.float64] | None:
    """Move misplaced corners to their neighbours' prediction and refine them again; None if that fails."""
    for _ in range(2):
        bad = grid_outliers(corners, board, square_px)
        if not bad.any():
            return corners
        if bad.sum() > max(2, board.n_corners // 10):
            return None
        grid = corners.reshape(board.rows, board.cols, 2)
        preds = [_neighbour_prediction(grid, axis) for axis in (0, 1)]
        fixed = corners.copy()
        for i in np.flatnonzero(bad):
            r, c = divmod(int(i), board.cols)
            candidates = [p[r, c] for p, ok in preds if ok[r, c]]
            fixed[i] = np.mean(candidates, axis=0)
        c32 = np.ascontiguousarray(fixed[bad].reshape(-1, 1, 2), dtype=np.float32)
        fixed[bad] = cv2.cornerSubPix(imgf, c32, (hw, hw), (-1, -1), SUBPIX_CRITERIA).reshape(-1, 2)
        corners = fixed
    return corners if not grid_outliers(corners, board, square_px).any() else None



def _candidates(grid: NDArray[np.float64], board: Board) -> list[NDArray[np.float64]]:
    """Proper-handed re-orderings (rows, cols, 2) of a detected grid (2 for a rectangle, 4 for a square)."""
    cands = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    if board.cols == board.rows:
        t = grid.transpose(1, 0, 2)
        cands += [t, t[::-1, ::-1], t[::-1, :], t[:, ::-1]]
    out = []
    for g in cands:
        ex = (g[:, -1] - g[:, 0]).mean(axis=0)
        ey = (g[-1, :] - g[0, :]).mean(axis=0)
        if ex[0] * ey[1] - ex[1] * ey[0] > 0:
            out.append(np.ascontiguousarray(g))
    return out


def _colour_score(grid: NDArray[np.float64], img: NDArray[np.float32]) -> tuple[float, float]:
    """(signed score, contrast) of a (rows, cols, 2) grid: score < 0 ⇔ the square outside corner 0 is dark."""
    ex = np.gradient(grid, axis=1)
    ey = np.gradient(grid, axis=0)
    d, a = (ex + ey) / 2, (ex - ey) / 2
    diag = _sample(img, grid + d) + _sample(img, grid - d)
    anti = _sample(img, grid + a) + _sample(img, grid - a)
    r, c = np.mgrid[0 : grid.shape[0], 0 : grid.shape[1]]
    sign = np.where((r + c).ravel() % 2 == 0, 1.0, -1.0)
    diff = diag - anti
    return float(np.mean(sign * diff)), float(np.mean(np.abs(diff)))


def canonical_order(corners_px: NDArray[np.floating], board: Board,
                    image: NDArray[np.generic] | None = None,
                    ) -> tuple[NDArray[np.float64], Literal["colour", "image"], float]:
    """Re-order detected corners (n, 2) px to the canonical order (module docstring).

    `image` (h, w) grey is needed for the colour rule; without it the image rule applies. Returns
    (corners (n, 2) px, rule "colour" | "image", margin).
    """
    pts = np.asarray(corners_px, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] != board.n_corners:
        raise InvalidInputError(f"{pts.shape[0]} corners, board {board.cols}x{board.rows} needs {board.n_corners}")
    cands = _candidates(pts.reshape(board.rows, board.cols, 2), board)
    if not cands:
        raise InvalidInputError("corner grid is degenerate (no proper-handed ordering)")
    if image is not None and board.cols != board.rows and (board.cols + board.rows) % 2 == 1:
        img = np.asarray(image, dtype=np.float32)
        scores = [_colour_score(g, img) for g in cands]
        best = int(np.argmin([s for s, _ in scores]))
        score, contrast = scores[best]
        margin = -score / contrast if contrast > 0 else 0.0
        if margin > 0.3:
            return cands[best].reshape(-1, 2), "colour", float(margin)
    cos = []
    for g in cands:
        ex = (g[:, -1] - g[:, 0]).mean(axis=0)
        cos.append(ex[0] / max(np.linalg.norm(ex), 1e-12))
    order = np.argsort(cos)[::-1]
    margin = cos[order[0]] - cos[order[1]] if len(order) > 1 else 2.0
    return cands[order[0]].reshape(-1, 2), "image", float(margin)



def detect_corners(image: NDArray[np.generic], board: Board, *, name: str = "image", detector: Detector = "classic",
                   refine: bool = True, half_window: int | None = None) -> Detection:
    """Find the full cols×rows inner-corner grid of `board` in a grey (h, w) or BGR image.

    `image` uint8, or float32 on 0…255 (an averaged burst: detection runs on the rounded uint8 copy,
    cornerSubPix on the float32). `detector` "classic" (plain-threshold classic on a ≤ 800 px copy, then on a
    blurred ≤ 1600 px one, then the SB passes) or "sb" (the SB passes first, the classic ones last).
    `half_window` (px) overrides the cornerSubPix half-window sized from the square (`subpix_half_window`);
    11 reproduces OpenCV's sample calibration.cpp. Returns a Detection; a missing board is data (`reason`), not
    an exception. Raises InvalidInputError only for an array that is not an image (wrong shape, NaN).
    """
    if detector not in DETECTORS:
        raise InvalidInputError(f"detector must be one of {DETECTORS}, got {detector!r}")
    t0 = time.perf_counter()
    img8, imgf = _as_grey(image)
    h, w = img8.shape
    size = (int(w), int(h))
    min_side = (max(board.cols, board.rows) + 1) * MIN_SQUARE_PX
    if min(w, h) < (min(board.cols, board.rows) + 1) * MIN_SQUARE_PX or max(w, h) < min_side:
        return Detection(name, size, reason="too_small",
                         message=f"{name}: {w}×{h} px is too small for a {board.cols}x{board.rows} board "
                         f"(squares need ≥ {MIN_SQUARE_PX:.0f} px)", seconds=time.perf_counter() - t0)
    found = raw_detect(img8, board, detector)
    raw, used = found.corners, found.detector
    if raw is None:
        return Detection(name, size, reason="not_found", message=not_found_message(name, board, found),
                         grid_seen=found.seen, seconds=time.perf_counter() - t0)
    if raw.shape[0] != board.n_corners:  # defensive: OpenCV returned a grid of another size
        return Detection(name, size, reason="wrong_corner_count",
                         message=f"{name}: {raw.shape[0]} corners found, board {board.cols}x{board.rows} "
                         f"needs {board.n_corners}", seconds=time.perf_counter() - t0)
    sq = _square_px(raw.reshape(board.rows, board.cols, 2))
    if sq < MIN_SQUARE_PX:
        return Detection(name, size, reason="too_small",
                         message=f"{name}: squares are {sq:.1f} px, need ≥ {MIN_SQUARE_PX:.0f} px",
                         seconds=time.perf_counter() - t0)
    corners = raw
    if refine:
        hw = subpix_half_window(sq) if half_window is None else int(half_window)
        c32 = np.ascontiguousarray(raw.reshape(-1, 1, 2), dtype=np.float32)
        corners = cv2.cornerSubPix(imgf, c32, (hw, hw), (-1, -1), SUBPIX_CRITERIA).reshape(-1, 2).astype(np.float64)
        # The detectors occasionally return one corner a square away (seen with the halved classic pass);
        # cornerSubPix cannot pull it back from further than its window.
        repaired = _repair(corners, board, sq, imgf, hw)
        if repaired is None:
            return Detection(name, size, reason="inconsistent_grid",
                             message=f"{name}: the detected {board.cols}x{board.rows} grid has corners that do not "
                             "line up with their neighbours (glare, a fold, or a wrong detection)",
                             seconds=time.perf_counter() - t0)
        corners = repaired
    # Every point a junction, as refined or as the detector gave it (a cornerSubPix window too large for
    # a thin outer square can pull a good corner off; motion blur can weaken the unrefined one)
    shape = (board.rows, board.cols, 2)
    if not (_clean_grid(corners.reshape(shape), imgf) or _clean_grid(raw.reshape(shape), imgf)):
        return Detection(name, size, reason="inconsistent_grid",
                         message=f"{name}: the detected {board.cols}x{board.rows} grid has points that are not "
                         "chessboard corners (a wrong detection: is the board larger than declared?)",
                         seconds=time.perf_counter() - t0)
    ordered, rule, margin = canonical_order(corners, board, imgf)
    extra = grid_extension(ordered, board, imgf)
    return Detection(name, size, corners_px=ordered, detector=used, order_rule=rule,
                     order_margin=margin, square_px=sq, extra_grid=extra, seconds=time.perf_counter() - t0)


def detect_file(path: str | Path, board: Board, *, detector: Detector = "classic",
                half_window: int | None = None) -> Detection:
    """`detect_corners` on an image file; an unreadable file is a Detection with reason "unreadable"."""
    p = Path(path)
    try:
        img = read_image(p)
    except InvalidInputError as exc:
        return Detection(p.name, (0, 0), reason="unreadable", message=str(exc))
    return detect_corners(img, board, name=p.name, detector=detector, half_window=half_window)


def detect_bytes(data: bytes, board: Board, *, name: str = "image", detector: Detector = "classic") -> Detection:
    """`detect_corners` on encoded image bytes (png/jpg/tif); undecodable bytes give reason "unreadable"."""
    try:
        img = decode_image(data, name)
    except InvalidInputError as exc:
        return Detection(name, (0, 0), reason="unreadable", message=str(exc))
    return detect_corners(img, board, name=name, detector=detector)
