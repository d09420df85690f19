"""The detector chain of `vantage.core.detection` (its module docstring says what runs when): the classic passes
on halved copies, the probes that find the part of the board a view shows and whether the image border cuts it
(`frame_cut`) — the junction lattice (`frame_cut_lattice`), then SB for the largest grid of any size —, and the
full-resolution SB passes; the failure message naming what was tried and seen.

Pixel coordinates are OpenCV's (the centre of the top-left pixel is (0, 0)); grids are (rows, cols, 2) px in
OpenCV's order, corners (n, 2) px in the board's row-major object-point order. Images are (h, w) grey uint8.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from cv2.typing import MatLike  # OpenCV's own name for the arrays it takes and returns

from vantage.core.board import Board
from vantage.core.frame_cut import BlurredRegions, cut_edges
from vantage.core.frame_cut_lattice import junction_lattice
from vantage.core.junctions import CLEAN_PROBE_SHARE, junction_blur_px
from vantage.core.junctions import clean_grid as _clean_grid
from vantage.core.junctions import square_px as _square_px

__all__ = ["CLASSIC_MAX_SIDE", "DETECTORS", "Detector", "raw_detect", "not_found_message", "subpix_half_window"]

Detector = Literal["classic", "sb"]
DETECTORS: tuple[Detector, ...] = ("classic", "sb")
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)


def subpix_half_window(square_px: float) -> int:
    """cornerSubPix half-window, px, for squares `square_px` wide: ~0.35 of a square, clamped to 2…11.

    The window must not reach the neighbouring corners (a fixed 11 fails on small squares, docs/opencv-notes.md).
    """
    return int(np.clip(np.floor(0.35 * square_px), 2, 11))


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
    return found if found is not None else _classic_second(img8, board, k1)


def _classic_second(img8: NDArray[np.uint8], board: Board, k1: int) -> NDArray[np.float64] | None:
    """The classic detector's second pass (`_classic`), on the blurred ≤ CLASSIC_SECOND_MAX_SIDE copy; None
    where that copy is the first one (`k1` halvings: the image is no larger than it)."""
    second, k2 = _halved(img8, CLASSIC_SECOND_MAX_SIDE)
    if k2 == k1:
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


#: `findChessboardCornersSB` draws from OpenCV's random generator: seeded before every call, so that a view's
#: result does not depend on what the process detected before it (it did: the same cut view gave a 4x7, 4x4 or
#: 4x8 grid with LARGER by the order of earlier calls). 0 is the state a fresh process starts from.
SB_RNG_SEED = 0


def _sb(img8: MatLike, pattern: tuple[int, int], flags: int) -> NDArray[np.float64] | None:
    """SB detection; (rows', cols', 2) px grid in OpenCV's order (≥ `pattern` with LARGER), or None."""
    cv2.setRNGSeed(SB_RNG_SEED)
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
    return (int(probe.shape[1]), int(probe.shape[0])), _cut_of(probe, img8, board)


def _cut_of(part: NDArray[np.float64], img8: NDArray[np.uint8], board: Board) -> tuple[str, ...]:
    """The edges that cut the board, from a (rows, cols, 2) full-resolution px part a probe found (`_probe`):
    () unless the part is made of real corners, refined at full resolution, and its fitted grid shows the
    declared board cut (`frame_cut.cut_edges`)."""
    if _larger_or_equal((int(part.shape[1]), int(part.shape[0])), board):
        return ()
    h, w = img8.shape[:2]
    if not np.all((part[..., 0] >= 0) & (part[..., 0] <= w - 1) & (part[..., 1] >= 0) & (part[..., 1] <= h - 1)):
        # a probe's point off the image (SB on a halved copy can place an edge corner there): not a part that
        # can be refined, so no evidence (cornerSubPix raised on it: opencv-left03 doubled, shifted down)
        return ()
    # one blur for both junction tests, and only round the points they look at (`frame_cut.BlurredRegions`)
    blurred = BlurredRegions(img8, junction_blur_px(part))
    reach = 0.5 * _square_px(part) + np.abs(np.diff(part, axis=0)).max() + np.abs(np.diff(part, axis=1)).max()
    flat = part.reshape(-1, 2)
    if not _clean_grid(part, img8, CLEAN_PROBE_SHARE,
                       blurred=blurred.cover(np.vstack([flat.min(axis=0) - reach, flat.max(axis=0) + reach]))):
        return ()
    hw = subpix_half_window(_square_px(part))
    c32 = np.ascontiguousarray(part.reshape(-1, 1, 2), dtype=np.float32)
    refined = cv2.cornerSubPix(img8, c32, (hw, hw), (-1, -1), SUBPIX_CRITERIA).reshape(part.shape)
    return cut_edges(refined.astype(np.float64), img8, board.pattern_size, blurred=blurred)


#: The probes' answer: (the largest grid seen (cols, rows) or None, the edges that cut the board or ()).
_Seen = tuple[tuple[int, int] | None, tuple[str, ...]]
#: What the failure message calls the junction-lattice probe.
LATTICE_LABEL = f"a junction-lattice probe (≤ {CLASSIC_MAX_SIDE} px)"


def _lattice_probe(img8: NDArray[np.uint8], board: Board, small: MatLike | None = None,
                   box: tuple[int, int, int, int] | None = None) -> _Seen:
    """The cheapest proof of a cut (≈ 10 ms on a 640×480 copy, where one SB probe takes 10–150 ms): the
    largest lattice of X-junctions on the ≤ CLASSIC_MAX_SIDE copy (`frame_cut_lattice`; `small`, when given,
    is that copy, already made; `box` (x0, y0, x1, y1) px of it, when given, the only region searched),
    checked, refined and grown at full resolution like an SB probe's part (`_cut_of`). (its (cols, rows), the
    edges that cut the board), or (None, ()) where it shows no cut — then the SB probes run as if it had not."""
    levels = _halved_levels(img8, CLASSIC_MAX_SIDE)
    if small is None:
        small, _ = _halved(img8, CLASSIC_MAX_SIDE)
    x0, y0 = 0, 0
    if box is not None:
        x0, y0, x1, y1 = box
        small = small[y0:y1, x0:x1]
    lattice = junction_lattice(np.ascontiguousarray(small, dtype=np.uint8), enough=board.n_corners)
    if lattice is None:
        return None, ()
    part = (lattice + [x0, y0] + 0.5) * 2**levels - 0.5
    cut = _cut_of(part, img8, board)
    return ((int(part.shape[1]), int(part.shape[0])), cut) if cut else (None, ())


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


def _probes(img8: NDArray[np.uint8], board: Board, tried: list[str]) -> _Seen:
    """The probes: the junction lattice (≈ 10 ms), then SB on the ≤ 800 px copy (a quarter of the pixels: ≈ 30–100
    ms), then on the ≤ 1600 px one (≈ 0.1–0.3 s): (largest grid seen, edges that cut the board or ()). A lattice
    that shows no cut leaves the SB probes to run as if it had not been looked for."""
    found, cut = _lattice_probe(img8, board)
    tried.append(LATTICE_LABEL)
    if cut:
        return found, cut
    seen: tuple[int, int] | None = None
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


def _classic_label(img8: NDArray[np.uint8], second: bool = True) -> str:
    """What the failure message calls the classic passes (`second`: whether the second one ran)."""
    return (f"classic (plain threshold, ≤ {CLASSIC_MAX_SIDE} px"
            + (f" and blurred ≤ {CLASSIC_SECOND_MAX_SIDE} px)" if second and max(img8.shape) > CLASSIC_MAX_SIDE
               else ")"))


def _region_at_border(small: MatLike) -> tuple[int, int, int, int] | None:
    """The strongly textured region (x0, y0, x1, y1) px of the ≤ CLASSIC_MAX_SIDE copy `small` (`_board_roi`)
    where it reaches the copy's border (within ROI_PAD_PX of its ¼-size copy) — the sign of a board the border
    may cut —, else None (no region: clutter or no texture). Only which pass runs first follows from it, never a
    result (a view is cut only on `frame_cut`'s proof)."""
    box = _board_roi(small)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    h, w = small.shape[:2]
    return box if x0 == 0 or y0 == 0 or x1 == w or y1 == h else None


def _classic_first(img8: NDArray[np.uint8], board: Board, tried: list[str]) -> _Raw | None:
    """The "classic" detector's start: the classic passes — where the first fails on a view whose texture
    reaches the image border, with the junction-lattice probe of that textured region between them. The
    chain's answer where it is decided (the board found, or shown cut by the lattice: then the second pass,
    ≈ 10–20 ms to fail on a 1280×960 view, cannot find it), else None. A region that shows no cut leaves the
    probes to search the whole copy later, as if it had not been looked at."""
    first, k1 = _halved(img8, CLASSIC_MAX_SIDE)
    corners = _classic_pass(first, board, k1)
    if corners is None and _halved_levels(img8, CLASSIC_SECOND_MAX_SIDE) < k1 \
            and (box := _region_at_border(first)) is not None:
        seen, cut = _lattice_probe(img8, board, first, box)
        if cut:
            tried += [_classic_label(img8, second=False), LATTICE_LABEL]
            return _Raw(None, None, seen=seen, cut=cut, tried=tuple(tried))
    if corners is None:
        corners = _classic_second(img8, board, k1)
    tried.append(_classic_label(img8))
    return _Raw(corners, "classic", tried=tuple(tried)) if corners is not None else None


def raw_detect(img8: NDArray[np.uint8], board: Board, detector: Detector) -> _Raw:
    """The detector chain (module docstring); the first pass that finds the declared grid wins.

    "classic": the classic passes (with the lattice of a textured region at the border between them,
    `_classic_first`), the probes (a board they show cut ends the search), SB flags 0, NORMALIZE | EXHAUSTIVE,
    with ACCURACY. "sb": SB flags 0, the probes, the other SB passes, the classic
    passes. Both try every detector before giving up on a board the probes do not show cut.
    """
    tried: list[str] = []
    if detector == "classic":
        decided = _classic_first(img8, board, tried)
        if decided is not None:
            return decided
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


def not_found_message(name: str, board: Board, raw: _Raw) -> str:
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
