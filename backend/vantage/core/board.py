"""Board geometry and the paper's board-pose metric ΔY (paper eq. 1 and 2; README "Conventions").

Board frame: OpenCV object points — origin at the first inner corner, x along the board's columns of
inner corners, y along its rows, z = 0 on the board plane; mm. Camera frame: OpenCV's, mm.

Corner labels (default, pairing ``x_edges``, inner-corner extent W × H):
p1 = (0, 0), p2 = (0, H), p3 = (W, 0), p4 = (W, H): p1, p2 share the x = 0 edge and p3, p4 the
x = W edge. With pairing ``y_edges``: p1 = (0, 0), p2 = (W, 0), p3 = (0, H), p4 = (W, H).
With ``use_outline`` the same labels sit on the physical outline, centred on the inner-corner grid.

Δy_i = (y_p1 + y_p2) − (y_p3 + y_p4) in camera y (mm); ΔY = Σ Δy_i (reported also as the mean).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.rotation import matrix_from_rvec
from vantage.errors import InvalidInputError

Pairing = Literal["x_edges", "y_edges"]
PAIRINGS: tuple[Pairing, ...] = ("x_edges", "y_edges")


@dataclass(frozen=True)
class Board:
    """A chessboard: `cols` × `rows` inner corners, squares of `square_mm` mm.

    `cols` counts inner corners along the board x axis (OpenCV's pattern width), `rows` along y.
    """

    cols: int
    rows: int
    square_mm: float
    pairing: Pairing = "x_edges"
    use_outline: bool = False
    outline_width_mm: float | None = None
    outline_height_mm: float | None = None

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise InvalidInputError(f"board needs at least 2×2 inner corners, got {self.cols}x{self.rows}")
        if not (np.isfinite(self.square_mm) and self.square_mm > 0):
            raise InvalidInputError(f"square size must be a positive number of mm, got {self.square_mm}")
        if self.pairing not in PAIRINGS:
            raise InvalidInputError(f"pairing must be one of {PAIRINGS}, got {self.pairing!r}")
        if self.use_outline:
            for name in ("outline_width_mm", "outline_height_mm"):
                value = getattr(self, name)
                if value is None or not value > 0:
                    raise InvalidInputError(f"use_outline needs a positive {name}, got {value}")
            assert self.outline_width_mm is not None and self.outline_height_mm is not None  # checked just above
            if self.outline_width_mm < self.width_mm or self.outline_height_mm < self.height_mm:
                raise InvalidInputError(
                    f"outline {self.outline_width_mm}×{self.outline_height_mm} mm is smaller than the "
                    f"inner-corner extent {self.width_mm}×{self.height_mm} mm"
                )

    @property
    def pattern_size(self) -> tuple[int, int]:
        """(cols, rows) as OpenCV's findChessboardCorners takes it."""
        return (self.cols, self.rows)

    @property
    def n_corners(self) -> int:
        return self.cols * self.rows

    @property
    def width_mm(self) -> float:
        """W: extent of the inner-corner grid along board x, mm."""
        return (self.cols - 1) * self.square_mm

    @property
    def height_mm(self) -> float:
        """H: extent of the inner-corner grid along board y, mm."""
        return (self.rows - 1) * self.square_mm

    def object_points(self) -> NDArray[np.float64]:
        """(cols·rows, 3) inner corners in the board frame, mm, row-major: index r·cols + c → (c·s, r·s, 0).
        A new array each call (the caller may write to it), copied from one made once per board size."""
        return _object_points(self.cols, self.rows, self.square_mm).copy()

    def labelled_corners_board(self) -> NDArray[np.float64]:
        """(4, 3) p1…p4 in the board frame, mm, per this board's pairing and extent."""
        if self.use_outline:
            assert self.outline_width_mm is not None and self.outline_height_mm is not None  # __post_init__
            cx, cy = self.width_mm / 2, self.height_mm / 2
            hw, hh = self.outline_width_mm / 2, self.outline_height_mm / 2
            x0, x1, y0, y1 = cx - hw, cx + hw, cy - hh, cy + hh
        else:
            x0, x1, y0, y1 = 0.0, self.width_mm, 0.0, self.height_mm
        if self.pairing == "x_edges":
            pts = [(x0, y0), (x0, y1), (x1, y0), (x1, y1)]
        else:
            pts = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
        return np.array([(x, y, 0.0) for x, y in pts])

    def centre_board(self) -> NDArray[np.float64]:
        """(3,) centre of the inner-corner grid in the board frame, mm (= mean of p1…p4)."""
        return np.array([self.width_mm / 2, self.height_mm / 2, 0.0])


@functools.lru_cache(maxsize=64)
def _object_points(cols: int, rows: int, square_mm: float) -> NDArray[np.float64]:
    """`Board.object_points` of a board of `cols` × `rows` inner corners of `square_mm` mm (read-only: shared)."""
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    pts = np.zeros((cols * rows, 3))
    pts[:, 0] = c.ravel() * square_mm
    pts[:, 1] = r.ravel() * square_mm
    pts.flags.writeable = False
    return pts


def _as_poses(rvecs: ArrayLike, tvecs_mm: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r = np.asarray(rvecs, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tvecs_mm, dtype=np.float64).reshape(-1, 3)
    if r.shape != t.shape:
        raise InvalidInputError(f"{len(r)} rvecs but {len(t)} tvecs")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
        raise InvalidInputError("board poses contain NaN or inf")
    return r, t


def labelled_corners_cam(board: Board, rvecs: ArrayLike, tvecs_mm: ArrayLike) -> NDArray[np.float64]:
    """(n, 4, 3) p1…p4 of each view in the camera frame, mm.

    `rvecs` (n, 3) radians and `tvecs_mm` (n, 3) mm are cam_from_board poses (OpenCV rvec/tvec).
    """
    r, t = _as_poses(rvecs, tvecs_mm)
    p_board = board.labelled_corners_board()
    out = np.empty((len(r), 4, 3))
    for i in range(len(r)):
        out[i] = p_board @ matrix_from_rvec(r[i]).T + t[i]
    return out


def delta_y(corners_cam_mm: ArrayLike) -> NDArray[np.float64]:
    """Δy per view (n,), mm: (y_p1 + y_p2) − (y_p3 + y_p4) from (n, 4, 3) camera-frame corners (eq. 1)."""
    c = np.asarray(corners_cam_mm, dtype=np.float64)
    if c.ndim == 2:
        c = c[None]
    if c.shape[1:] != (4, 3):
        raise InvalidInputError(f"corners must be (n, 4, 3) p1..p4 in the camera frame, got {c.shape}")
    y = c[:, :, 1]
    return (y[:, 0] + y[:, 1]) - (y[:, 2] + y[:, 3])


def board_centres_cam(board: Board, rvecs: ArrayLike, tvecs_mm: ArrayLike) -> NDArray[np.float64]:
    """(n, 3) board centre (mean of p1…p4 of the inner-corner extent) per view, camera frame, mm."""
    r, t = _as_poses(rvecs, tvecs_mm)
    c_board = board.centre_board()
    return np.array([matrix_from_rvec(r[i]) @ c_board + t[i] for i in range(len(r))]).reshape(-1, 3)


@dataclass(frozen=True)
class Displacement:
    """ΔY of one location (eq. 2): the sum over its n views and the mean the paper's tables report, mm."""

    sum_mm: float
    mean_mm: float
    n_views: int


def location_displacement(delta_y_mm: ArrayLike) -> Displacement:
    """ΔY from the per-view Δy (n,), mm. Raises on an empty or non-finite input."""
    d = np.asarray(delta_y_mm, dtype=np.float64).ravel()
    if d.size == 0:
        raise InvalidInputError("ΔY needs at least one view")
    if not np.all(np.isfinite(d)):
        raise InvalidInputError("Δy values contain NaN or inf")
    return Displacement(sum_mm=float(d.sum()), mean_mm=float(d.mean()), n_views=int(d.size))
