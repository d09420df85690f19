"""One view's observation of a calibration target: corners (N, 2) px with their ids and weights.

Pixel coordinates are OpenCV's (centre of the top-left pixel is (0, 0)). Id k names row k of the target's
`object_points()` (board frame, mm), so a partial view keeps its true corners. `grid()` spreads an
observation over the target's full corner list with NaN rows for the corners not seen — the form a
`vantage.core.detection.Detection` carries through the import (`as_detection`), and `visible` turns such
a grid back into (ids, px) for a calibration with per-view object points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.detection import Detection, Reason
from vantage.errors import InvalidInputError

#: Fewest corners of a view whose pose is trusted (and not all on one line).
MIN_CORNERS = 6


@dataclass(frozen=True)
class Observation:
    """Corners `corners_px` (N, 2) px of ids `ids` (N,) and `weights` (N,) (1: a refined corner) in an image
    of `image_size` (w, h) px; `reason`/`message` say why nothing usable was found (then N = 0)."""

    name: str
    image_size: tuple[int, int]
    ids: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    corners_px: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))
    weights: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    reason: Reason | None = None
    message: str = ""
    detector: str = ""
    square_px: float = 0.0
    seconds: float = 0.0

    @property
    def found(self) -> bool:
        return self.reason is None and len(self.ids) > 0

    def grid(self, n_corners: int) -> NDArray[np.float64]:
        """(n_corners, 2) px: row k is corner id k, NaN where it was not seen."""
        if len(self.ids) and (self.ids.min() < 0 or self.ids.max() >= n_corners):
            raise InvalidInputError(f"{self.name}: corner ids {int(self.ids.min())}…{int(self.ids.max())} lie outside "
                                    f"the target's 0…{n_corners - 1}")
        out = np.full((n_corners, 2), np.nan)
        out[self.ids] = self.corners_px
        return out

    def as_detection(self, board: Board) -> Detection:
        """The `Detection` the import carries: the full corner list with NaN rows for corners not seen."""
        if not self.found:
            return Detection(self.name, self.image_size, reason=self.reason or "not_found", message=self.message,
                             seconds=self.seconds)
        return Detection(self.name, self.image_size, corners_px=self.grid(board.n_corners), detector=None,
                         order_rule="colour", order_margin=1.0, square_px=self.square_px, seconds=self.seconds)


def visible(corners_px: NDArray[np.floating]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """(ids (N,), px (N, 2)) of the rows of a (n_corners, 2) px grid that are not NaN."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 2)
    ok = np.isfinite(c).all(axis=1)
    return np.flatnonzero(ok).astype(np.int64), c[ok]


def view_points(board: Board, corners_px: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(image points (N, 2) px, object points (N, 3) board frame mm) of the corners a view saw: a full grid
    gives every corner, a partial one (NaN rows) only its own — the per-view sets `calibrateCamera` takes."""
    ids, px = visible(corners_px)
    return px, board.object_points()[ids]


def on_grid(corners_px: NDArray[np.floating], per_corner: NDArray[np.floating]) -> NDArray[np.float64]:
    """(n_corners, 2) values of the corners a view saw (`per_corner` (N, 2), e.g. residuals px, in id order)
    spread over the view's (n_corners, 2) px corner list, NaN where a corner was not seen; a full view's
    values as they are."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(per_corner, dtype=np.float64).reshape(-1, 2)
    if len(v) == len(c):
        return v
    ok = np.isfinite(c).all(axis=1)
    if int(ok.sum()) != len(v):
        raise InvalidInputError(f"{len(v)} values for a view that saw {int(ok.sum())} of {len(c)} corners")
    out = np.full_like(c, np.nan)
    out[ok] = v
    return out
