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

**Bounded failure, never a false rejection.** Classic `findChessboardCorners` with adaptive thresholds takes
seconds to *fail* on a board partly out of frame (docs/opencv-notes.md: 2.6 s; 3–12 s measured here), and even a
plain-threshold search is slow on noisy full-size images (0.5–0.7 s per 1280×960 view). The default detector runs
the classic detector with a plain threshold (flags 0) on a copy halved until its long side is ≤ 800 px
(milliseconds, robust to noise), then — for larger images, where that copy can shrink the squares below what the
detector resolves — on a copy halved to ≤ 1600 px and blurred by 1 px (≈ 5 ms to succeed, ≈ 15 ms to fail), and
never the adaptive classic search. Where both fail, a *probe* (SB with LARGER on the ≤ 800 px copy, ≈ 30–100 ms,
then on the ≤ 1600 px copy, ≈ 0.1–0.3 s) finds the largest grid of any size. The probe only speeds the search
up: the view is declared partly out of frame only when the grid fitted to the part seen (a homography with one
radial term, so that it bends like the lens; `frame_cut`), grown by every further row of corners the image
shows, puts a declared corner outside the image or within a few px of its border however the part sits in the
board. Otherwise every pass runs: `findChessboardCornersSB` at full resolution with flags 0 (the fastest where
it succeeds), with NORMALIZE | EXHAUSTIVE, then with ACCURACY added (blurred boards; skipped when the probe saw
a board larger than declared); no flag set finds a superset of the others' boards on real views. The "sb"
detector runs SB with flags 0 first, then the probes, the other SB passes and the classic passes last. A
failing view's message names the passes tried and what the probe saw. Corners are then refined with
`cornerSubPix` on the full-resolution, unblurred image (float32 if averaged), with a window sized from the
square size in pixels, and every point must be an X-junction of the image.

**Board size.** `grid_extension` looks for further rows and columns of corners past the detected grid's
edges; `board_size_hint` turns them (and the probe's sizes where the board was not found) into a warning
naming the likely true size of a board declared too small.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from cv2.typing import MatLike  # OpenCV's own name for the arrays it takes and returns

from vantage.core.board import Board
from vantage.core.frame_cut import cut_edges
from vantage.core.junctions import CLEAN_PROBE_SHARE, grid_extension
from vantage.core.junctions import clean_grid as _clean_grid
from vantage.core.junctions import sample as _sample
from vantage.core.junctions import square_px as _square_px
from vantage.errors import InvalidInputError

__all__ = ["Detection", "canonical_order", "decode_image", "detect_bytes", "detect_corners", "detect_file",
           "grid_extension", "grid_outliers", "read_image", "subpix_half_window"]

Detector = Literal["classic", "sb"]
DETECTORS: tuple[Detector, ...] = ("classic", "sb")
Reason = Literal["unreadable", "too_small", "not_found", "wrong_corner_count", "inconsistent_grid"]

#: Smallest usable square, px: below this neither detector nor cornerSubPix is reliable.
MIN_SQUARE_PX = 6.0
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)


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


#: The classic detector's first pass runs on a copy halved until its long side is at most this many px.
CLASSIC_MAX_SIDE = 800
#: Its second pass runs on a copy halved until its long side is at most this many px, blurred first.
CLASSIC_SECOND_MAX_SIDE = 1600
#: Gaussian σ, px, of the blur before the second pass: it merges sensor noise into the squares so the
#: plain threshold does not break them into hundreds of tiny quads (0.5–0.7 s per view without it on
#: noisy 1280×960 renders, 5–90 ms with it). cornerSubPix later refines on the unblurred image.
CLASSIC_SECOND_BLUR_PX = 1.0


def _halved(img8: NDArray[np.uint8], max_side: int) -> tuple[MatLike, int]:
    """(copy of `img8` halved with pyrDown until its long side is ≤ `max_side`, number of halvings)."""
    small: MatLike = img8
    levels = 0
    while max(small.shape) > max_side:
        small, levels = cv2.pyrDown(small), levels + 1
    return small, levels


def _classic(img8: NDArray[np.uint8], board: Board) -> NDArray[np.float64] | None:
    """The classic detector with a plain threshold in two passes, (n, 2) full-resolution px or None.

    1. On the ≤ CLASSIC_MAX_SIDE copy: milliseconds, and pyrDown's smoothing makes it robust to noise.
    2. Where that fails and the image is larger: on the blurred ≤ CLASSIC_SECOND_MAX_SIDE copy, where
       squares that the first copy shrank below what the detector resolves are still large (on the
       simulated 1280×960 sessions the first pass fails on about two views in three, this one on none).
    """
    first, k1 = _halved(img8, CLASSIC_MAX_SIDE)
    found = _classic_pass(first, board, k1)
    if found is not None:
        return found
    second, k2 = _halved(img8, CLASSIC_SECOND_MAX_SIDE)
    if k2 == k1:  # the image is no larger than the first copy
        return None
    return _classic_pass(cv2.GaussianBlur(second, (0, 0), CLASSIC_SECOND_BLUR_PX), board, k2)


def _classic_pass(small: MatLike, board: Board, levels: int) -> NDArray[np.float64] | None:
    """Plain-threshold classic detection on a copy halved `levels` times; (n, 2) full-resolution px or None."""
    ok, corners = cv2.findChessboardCorners(small, board.pattern_size, flags=0)
    if not ok:
        return None
    # back to full-resolution px (pixel centres: x_full = (x_small + 0.5)·2^k − 0.5)
    return (corners.reshape(-1, 2).astype(np.float64) + 0.5) * 2.0**levels - 0.5


#: `findChessboardCornersSB` flags of the first SB pass: EXHAUSTIVE searches more candidate grids (it finds
#: whole boards that NORMALIZE alone misses after seconds of trying). Not LARGER for detection: on boards
#: whose outer squares are cut by the paper edge it counts their outer corners as a further row.
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
#: Flags of the last SB pass: ACCURACY
#: (super-resolution, ≈ 3× the time) finds blurred boards the first pass does not.
SB_ACCURACY_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
#: The probe looks for the largest grid of at least this many inner corners (cols, rows), on the small copy.
PROBE_PATTERN = (4, 4)
#: The first probes' smallest grids, on the ≤ 800 px copy: a 3×3 start also finds the strip of a cut board
#: that a 4×4 one misses there, and 4×4 the larger part where the 3×3 strip has points that are not corners.
#: On 207 views of 1280×960 the views not found took 33 CPU s (43 s with a 4×4 small probe alone, 49–52 s
#: with the ≤ 1600 px probe alone); the full-resolution checks keep them from rejecting whole boards (none
#: of the 190 boards found in 286 views was lost, 19 of them found by SB past both probes).
QUICK_PROBE_PATTERNS = ((3, 3), (4, 4))
#: The last probe's smallest grid, on the ≤ 1600 px copy, where the others saw a part but no cut.
RETRY_PROBE_PATTERN = (5, 5)


@dataclass(frozen=True)
class _Raw:
    """What the detector chain found: corners (n, 2) px of the declared grid or None, the detector, the
    probe's largest grid (cols, rows) and the image edges it touches, and the passes tried (for the
    failure message)."""

    corners: NDArray[np.float64] | None
    detector: Detector | None
    seen: tuple[int, int] | None = None
    cut: tuple[str, ...] = ()
    tried: tuple[str, ...] = ()


def _sb(img8: MatLike, pattern: tuple[int, int], flags: int) -> NDArray[np.float64] | None:
    """SB detection; (rows', cols', 2) px grid in OpenCV's order (≥ `pattern` with LARGER), or None."""
    ok, corners, meta = cv2.findChessboardCornersSBWithMeta(img8, pattern, flags=flags)
    if not ok or corners is None or meta is None:
        return None
    h, w = meta.shape[:2]
    if corners.shape[0] != h * w:
        return None
    return corners.reshape(h, w, 2).astype(np.float64)


def _fit(grid: NDArray[np.float64], board: Board) -> tuple[NDArray[np.float64] | None, tuple[int, int]]:
    """The declared cols×rows block of a (possibly larger, possibly transposed) (h, w, 2) px grid: (n, 2)
    px in row-major order and the extra (cols, rows) the grid has; (None, (0, 0)) when it is smaller."""
    fits = [g for g in (grid, grid.transpose(1, 0, 2)) if g.shape[0] >= board.rows and g.shape[1] >= board.cols]
    if not fits:
        return None, (0, 0)
    g = fits[0]
    block = np.ascontiguousarray(g[: board.rows, : board.cols]).reshape(-1, 2)
    return block, (int(g.shape[1] - board.cols), int(g.shape[0] - board.rows))


def _larger_or_equal(seen: tuple[int, int], board: Board) -> bool:
    """Whether a grid of `seen` (cols, rows) corners holds the board's cols×rows either way."""
    c, r = seen
    return (c >= board.cols and r >= board.rows) or (r >= board.cols and c >= board.rows)


def _halved_levels(img8: NDArray[np.uint8], max_side: int) -> int:
    """How many halvings `_halved` makes of `img8` for `max_side` (without making them)."""
    side, levels = max(img8.shape), 0
    while side > max_side:
        side, levels = (side + 1) // 2, levels + 1
    return levels


#: The textured region of a view (`_board_roi`): pixels of the ¼-size copy whose morphological gradient is
#: at least this share of its 99th percentile, their bounding box padded by ROI_PAD_PX of that copy.
ROI_GRADIENT_SHARE = 0.5
ROI_PAD_PX = 3


def _board_roi(small: MatLike) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) px of `small` bounding its strongly textured region (where a board's squares are), or
    None where that is most of the image (cluttered views: the probe then searches all of it).

    Found on a copy of `small` halved twice (a few ms): only a faster place to look first, never evidence —
    the probe's part is checked and grown on the full-resolution image (`frame_cut.cut_edges`)."""
    tiny = cv2.pyrDown(cv2.pyrDown(small))
    grad = cv2.morphologyEx(tiny, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    ys, xs = np.nonzero(grad >= ROI_GRADIENT_SHARE * max(float(np.percentile(grad, 99)), 1.0))
    if not len(xs):
        return None
    h, w = small.shape[:2]
    x0, y0 = max(0, (int(xs.min()) - ROI_PAD_PX) * 4), max(0, (int(ys.min()) - ROI_PAD_PX) * 4)
    x1, y1 = min(w, (int(xs.max()) + ROI_PAD_PX + 1) * 4), min(h, (int(ys.max()) + ROI_PAD_PX + 1) * 4)
    if (x1 - x0) * (y1 - y0) > 0.6 * w * h:
        return None
    return x0, y0, x1, y1


def _probe(img8: NDArray[np.uint8], board: Board, max_side: int,
           pattern: tuple[int, int] = PROBE_PATTERN,
           roi: bool = False) -> tuple[tuple[int, int] | None, tuple[str, ...]]:
    """SB with LARGER for the largest grid of any size on the ≤ `max_side` copy: (its (cols, rows) or None,
    the image edges that cut the board, or () when nothing shows the board is cut).

    The probe only speeds the search up: a cut is declared only where the part seen is made of real corners
    (refined and checked on the full-resolution image) and the grid fitted to it, with lens curvature and
    grown by every row of corners that continues it, puts a declared corner outside the image or within
    `frame_cut.BORDER_PX` of its border however the part sits in the board (`frame_cut.cut_edges`). With
    `roi`, SB searches only the copy's textured region (`_board_roi`; (None, ()) where there is none)."""
    small, levels = _halved(img8, max_side)
    x0, y0 = 0, 0
    if roi:
        box = _board_roi(small)
        if box is None:
            return None, ()
        x0, y0, x1, y1 = box
        small = np.ascontiguousarray(small[y0:y1, x0:x1])
    probe = _sb(small, pattern, cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_LARGER)
    if probe is None:
        return None, ()
    probe = (probe + [x0, y0] + 0.5) * 2**levels - 0.5
    seen = (int(probe.shape[1]), int(probe.shape[0]))
    if _larger_or_equal(seen, board) or not _clean_grid(probe, img8, CLEAN_PROBE_SHARE):
        return seen, ()
    hw = subpix_half_window(_square_px(probe))
    c32 = np.ascontiguousarray(probe.reshape(-1, 1, 2), dtype=np.float32)
    refined = cv2.cornerSubPix(img8, c32, (hw, hw), (-1, -1), _SUBPIX_CRITERIA).reshape(probe.shape)
    return seen, cut_edges(refined.astype(np.float64), img8, board.pattern_size)


def _sb_passes(img8: NDArray[np.uint8], board: Board, tried: list[str], seen: tuple[int, int] | None,
               plain: bool = True) -> NDArray[np.float64] | None:
    """SB at full resolution: flags 0 (fastest where it succeeds: 1.4 s on a 1920×1200 view where
    NORMALIZE | EXHAUSTIVE failed after 5.8 s), then NORMALIZE | EXHAUSTIVE, then with ACCURACY (skipped
    where the probe saw a board larger than declared); (n, 2) px or None. Each pass finds boards the others miss."""
    exact = (board.pattern_size, board.pattern_size[::-1])
    passes = ([(0, "SB (plain)")] if plain else []) + [(SB_FLAGS, "SB (exhaustive)"),
                                                        (SB_ACCURACY_FLAGS, "SB (exhaustive, accuracy)")]
    for flags, label in passes:
        if flags == SB_ACCURACY_FLAGS and seen is not None and _larger_or_equal(seen, board) and seen not in exact:
            return None  # a larger board: ACCURACY would not find this one
        grid = _sb(img8, board.pattern_size, flags)
        tried.append(label)
        if grid is not None:
            corners, _ = _fit(grid, board)
            if corners is not None:
                return corners
    return None


def _probes(img8: NDArray[np.uint8], board: Board, tried: list[str]) -> tuple[tuple[int, int] | None, tuple[str, ...]]:
    """The probes, first on the ≤ 800 px copy (a quarter of the pixels: ≈ 30–100 ms), then on the ≤ 1600 px
    one (≈ 0.1–0.3 s): (largest grid seen, edges that cut the board or ())."""
    seen: tuple[int, int] | None = None
    cut: tuple[str, ...] = ()
    probes = [(CLASSIC_SECOND_MAX_SIDE, PROBE_PATTERN, False)]
    if _halved_levels(img8, CLASSIC_MAX_SIDE) > _halved_levels(img8, CLASSIC_SECOND_MAX_SIDE):
        # a smaller copy exists: it first, its textured region before the whole of it
        probes[:0] = [(CLASSIC_MAX_SIDE, p, roi) for roi in (True, False) for p in QUICK_PROBE_PATTERNS]
    for max_side, pattern, roi in probes:
        found, cut = _probe(img8, board, max_side, pattern, roi)
        seen = found if found is not None or roi else seen  # the whole copy's answer stands
        if (label := f"a probe for a grid of any size (SB, ≤ {max_side} px)") not in tried:
            tried.append(label)
        if cut:
            return found, cut
    if seen is not None and not _larger_or_equal(seen, board):
        # a part no fit describes (SB with LARGER strings a row that is not one): once more from a larger start
        seen_again, cut = _probe(img8, board, CLASSIC_SECOND_MAX_SIDE, RETRY_PROBE_PATTERN)
        seen = seen_again or seen
    return seen, cut


def _classic_label(img8: NDArray[np.uint8]) -> str:
    return (f"classic (plain threshold, ≤ {CLASSIC_MAX_SIDE} px"
            + (f" and blurred ≤ {CLASSIC_SECOND_MAX_SIDE} px)" if max(img8.shape) > CLASSIC_MAX_SIDE else ")"))


def _raw_detect(img8: NDArray[np.uint8], board: Board, detector: Detector) -> _Raw:
    """The detector chain (module docstring); the first pass that finds the declared grid wins.

    "classic": the classic passes, the probes (a board they show cut ends the search), SB flags 0,
    NORMALIZE | EXHAUSTIVE, with ACCURACY. "sb": SB flags 0, the probes, the other SB passes, the classic
    passes. Both try every detector before giving up on a board the probes do not show cut.
    """
    tried: list[str] = []
    if detector == "classic":
        corners = _classic(img8, board)
        tried.append(_classic_label(img8))
        if corners is not None:
            return _Raw(corners, "classic", tried=tuple(tried))
    else:
        grid = _sb(img8, board.pattern_size, 0)
        tried.append("SB (plain)")
        corners = _fit(grid, board)[0] if grid is not None else None
        if corners is not None:
            return _Raw(corners, "sb", tried=tuple(tried))
    seen, cut = _probes(img8, board, tried)
    if cut:
        return _Raw(None, None, seen=seen, cut=cut, tried=tuple(tried))
    corners = _sb_passes(img8, board, tried, seen, plain=detector == "classic")
    if corners is not None:
        return _Raw(corners, "sb", tried=tuple(tried))
    if detector == "sb":
        corners = _classic(img8, board)
        tried.append(_classic_label(img8))
        if corners is not None:
            return _Raw(corners, "classic", tried=tuple(tried))
    return _Raw(None, None, seen=seen, tried=tuple(tried))


def _not_found_message(name: str, board: Board, raw: _Raw) -> str:
    """What was checked and what was seen, for a view whose board was not found."""
    head = f"{name}: no full {board.cols}x{board.rows} inner-corner grid found (tried {', '.join(raw.tried)})"
    if raw.seen is None:
        return head + "; no chessboard grid of any size seen: board absent, heavily blurred, or too small"
    c, r = raw.seen
    if raw.cut:
        return head + f"; a {c}x{r} part of it is visible, cut by the image's {' and '.join(raw.cut)} edge: " \
            "board partly out of frame"
    if (c, r) in (board.pattern_size, board.pattern_size[::-1]):
        return head + f"; a {c}x{r} grid is visible on the small copy, but no pass could take all its corners: " \
            "too noisy, blurred or unevenly lit"
    if min(c, r) >= min(board.cols, board.rows) and max(c, r) >= max(board.cols, board.rows):
        return head + f"; a grid of about {c}x{r} corners is visible (the probe may count the outer squares' " \
            f"edge as a row): is the board larger than {board.cols}x{board.rows}?"
    return head + f"; only a {c}x{r} grid is visible, not at the image border: board partly covered, " \
        f"glare, or a board of another size than {board.cols}x{board.rows}"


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
        fixed[bad] = cv2.cornerSubPix(imgf, c32, (hw, hw), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2)
        corners = fixed
    return corners if not grid_outliers(corners, board, square_px).any() else None



def subpix_half_window(square_px: float) -> int:
    """cornerSubPix half-window, px, for squares `square_px` wide: ~0.35 of a square, clamped to 2…11.

    The window must not reach the neighbouring corners (a fixed 11 fails on small squares, docs/opencv-notes.md).
    """
    return int(np.clip(np.floor(0.35 * square_px), 2, 11))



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
    found = _raw_detect(img8, board, detector)
    raw, used = found.corners, found.detector
    if raw is None:
        return Detection(name, size, reason="not_found", message=_not_found_message(name, board, found),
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
        corners = cv2.cornerSubPix(imgf, c32, (hw, hw), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2).astype(np.float64)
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
