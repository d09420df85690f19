"""ChArUco detection with OpenCV's `cv2.aruco.CharucoDetector`, its corners refined again with `cornerSubPix`.

OpenCV finds the markers, interpolates the chessboard corners between them (a local homography per
corner when no camera model is given) and refines them with `cornerSubPix` in a window it sizes from
the *distance between markers*, not the square: under lens distortion the homography's guess can be
off by more than that window, and the window reaches into the markers' edges, which pull the corner.
Vantage paints every detected marker over with the grey of its white margin (`masked_markers`) and
refines each corner again with `cornerSubPix` in the chessboard's window (`subpix_half_window`, sized
from the square), on the full-resolution (float32 where averaged) image. `tests/test_targets_charuco.py`
shows the difference against rendered truth.

Bad input the images reveal is named: markers of the declared dictionary with ids the board does not
have, markers of another dictionary only, and markers found but no corners (the legacy-pattern flag of
boards made with OpenCV < 4.6 or calib.io). Pixel coordinates are OpenCV's; corner ids per `Charuco`.
"""

from __future__ import annotations

import time

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.detection import _as_grey, subpix_half_window
from vantage.core.targets.observation import MIN_CORNERS, Observation
from vantage.core.targets.types import DICTIONARIES, Charuco

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
#: Dictionaries tried (only when the declared one shows no marker) to name what the image holds instead.
OTHER_DICTIONARIES = ("DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
                      "DICT_APRILTAG_36H11")


#: Each marker is painted over out to this share of the white margin around it before refinement, with
#: the median of the margin's pixels between this share and MASK_RING_OUTER (so no marker edge pulls a corner).
MASK_GROW = 0.35
MASK_RING_OUTER = 0.8


def masked_markers(imgf: NDArray[np.float32], board: Charuco,
                   marker_corners: tuple[NDArray[np.float32], ...]) -> NDArray[np.float32]:
    """A copy of the (h, w) float32 image with every detected marker (4 corners, px) painted the grey of the
    white margin around it: near each chessboard corner only the two squares' edges remain."""
    out = imgf.copy()
    ring = np.zeros(imgf.shape, np.uint8)
    for c in marker_corners:
        q = c.reshape(4, 2).astype(np.float64)
        centre = q.mean(axis=0)
        side = float(np.linalg.norm(q - np.roll(q, 1, axis=0), axis=1).mean())
        margin = 0.5 * (board.square_mm - board.marker_mm) / board.marker_mm * side

        def grown(share: float, q: NDArray[np.float64] = q, centre: NDArray[np.float64] = centre,
                  side: float = side, margin: float = margin) -> NDArray[np.int32]:
            return np.round((centre + (q - centre) * (1 + 2 * share * margin / side)) * 16).astype(np.int32)

        ring[:] = 0
        cv2.fillConvexPoly(ring, grown(MASK_RING_OUTER), 1, cv2.LINE_8, 4)
        cv2.fillConvexPoly(ring, grown(MASK_GROW), 0, cv2.LINE_8, 4)
        if not ring.any():
            continue
        cv2.fillConvexPoly(out, grown(MASK_GROW), float(np.median(imgf[ring > 0])), cv2.LINE_AA, 4)
    return out


def _detector(board: Charuco) -> cv2.aruco.CharucoDetector:
    params = cv2.aruco.CharucoParameters()
    params.tryRefineMarkers = True
    return cv2.aruco.CharucoDetector(board.cv_board(), params, marker_parameters())


def marker_parameters() -> cv2.aruco.DetectorParameters:
    """OpenCV's marker detector settings for small, oblique markers (a board seen across the room): smaller
    perimeters, finer thresholds and 8 px per bit when reading a marker (on rendered oblique boards at
    1280×960 px, 567 of 744 markers read against 509 with OpenCV's defaults)."""
    p = cv2.aruco.DetectorParameters()
    p.minMarkerPerimeterRate = 0.01
    p.perspectiveRemovePixelPerCell = 8
    p.perspectiveRemoveIgnoredMarginPerCell = 0.2
    p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep = 3, 33, 4
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # the chessboard corners are refined, not markers
    return p


def _markers(img8: NDArray[np.uint8], dictionary: str) -> tuple[tuple[NDArray[np.float32], ...], NDArray[np.int32]]:
    d = cv2.aruco.getPredefinedDictionary(DICTIONARIES[dictionary])
    corners, ids, _ = cv2.aruco.ArucoDetector(d, marker_parameters()).detectMarkers(img8)
    quads = tuple(np.asarray(c, dtype=np.float32) for c in corners)
    return quads, (np.zeros(0, np.int32) if ids is None else np.asarray(ids).ravel().astype(np.int32))


def _square_px(board: Charuco, marker_corners: tuple[NDArray[np.float32], ...]) -> float:
    """Median marker side, px, scaled to the square."""
    sides = [np.linalg.norm(np.diff(np.vstack([c.reshape(4, 2), c.reshape(4, 2)[:1]]), axis=0), axis=1).mean()
             for c in marker_corners]
    return float(np.median(sides)) * board.square_mm / board.marker_mm if sides else 0.0


def _other_dictionary(img8: NDArray[np.uint8], declared: str) -> str:
    for name in OTHER_DICTIONARIES:
        if name == declared:
            continue
        _, ids = _markers(img8, name)
        if len(ids) >= 2:
            return f"; the image holds {len(ids)} markers of {name} (is board.dictionary right?)"
    return ""


def detect_charuco(image: NDArray[np.generic], board: Charuco, *, name: str = "image",
                   refine: bool = True) -> Observation:
    """The ChArUco corners of `board` seen in a grey (h, w) or BGR image (uint8, or float32 on 0…255).

    Returns an Observation (ids, (N, 2) px, weights 1); with `refine` False, OpenCV's corners as they come.
    A view with fewer than MIN_CORNERS corners, or all on one line, is refused with that reason (as data).
    """
    t0 = time.perf_counter()
    img8, imgf = _as_grey(image)
    h, w = img8.shape
    size = (int(w), int(h))

    def refused(message: str) -> Observation:
        return Observation(name, size, reason="not_found", message=f"{name}: {message}", detector="charuco",
                           seconds=time.perf_counter() - t0)

    marker_corners, marker_ids = _markers(img8, board.dictionary)
    if len(marker_ids) == 0:
        return refused(f"no {board.dictionary} marker found{_other_dictionary(img8, board.dictionary)}")
    hi = board.first_marker + board.n_markers
    foreign = sorted({int(i) for i in marker_ids if not board.first_marker <= i < hi})
    if len(foreign) > len(marker_ids) / 2:
        return refused(f"marker ids {', '.join(map(str, foreign[:8]))} are not on the declared board "
                       f"(ids {board.first_marker}…{hi - 1} of {board.dictionary}): another board, or "
                       "board.first_marker")
    keep = [k for k, i in enumerate(marker_ids) if board.first_marker <= i < hi]
    mc = tuple(marker_corners[k] for k in keep)
    mi = marker_ids[keep].reshape(-1, 1)
    corners, ids, _, _ = _detector(board).detectBoard(img8, markerCorners=mc, markerIds=mi)
    if ids is None or len(ids) == 0:
        flipped = Charuco(cols=board.cols, rows=board.rows, square_mm=board.square_mm, marker_mm=board.marker_mm,
                          dictionary=board.dictionary, legacy_pattern=not board.legacy_pattern,
                          first_marker=board.first_marker)
        c2, i2, _, _ = _detector(flipped).detectBoard(img8, markerCorners=mc, markerIds=mi)
        hint = (f"; with board.legacy_pattern {str(flipped.legacy_pattern).lower()} {len(i2)} corners are found"
                if i2 is not None and len(i2) else "")
        return refused(f"{len(mi)} markers but no ChArUco corner found{hint}")
    found_ids: NDArray[np.int64] = np.asarray(ids).ravel().astype(np.int64)
    px = corners.reshape(-1, 2).astype(np.float64)
    if len(found_ids) < MIN_CORNERS:
        return refused(f"{len(found_ids)} ChArUco corners visible, at least {MIN_CORNERS} needed for a stable pose")
    if board.cv_board().checkCharucoCornersCollinear(found_ids.reshape(-1, 1).astype(np.int32)):
        return refused(f"the {len(found_ids)} visible ChArUco corners lie on one line: no pose")
    sq = _square_px(board, mc)
    if refine:
        hw = subpix_half_window(sq)
        c32 = np.ascontiguousarray(px.reshape(-1, 1, 2), dtype=np.float32)
        refined = cv2.cornerSubPix(masked_markers(imgf, board, mc), c32, (hw, hw), (-1, -1), _SUBPIX_CRITERIA)
        px = refined.reshape(-1, 2).astype(np.float64)
    order = np.argsort(found_ids)
    return Observation(name, size, ids=found_ids[order], corners_px=px[order], weights=np.ones(len(found_ids)),
                       detector="charuco", square_px=sq, seconds=time.perf_counter() - t0)
