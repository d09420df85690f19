"""The scene's geometry: rigid transforms, where each location's camera sits in the world, the board mesh.

Pure numpy on the reader's dataclasses; nothing here knows Rerun. Frames and units as in the README
"Conventions": camera frames are OpenCV's (x right, y down, z forward), the board frame has its origin at
the first inner corner with z = 0 on the board plane, lengths are mm. A rigid transform is a pair
``(R, t)`` named target-from-source: ``p_target = R @ p_source + t``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage_viewer.reader import LocationData, ViewData

Rigid = tuple[NDArray[np.float64], NDArray[np.float64]]


def compose(a_from_b: Rigid, b_from_c: Rigid) -> Rigid:
    """a_from_c = a_from_b · b_from_c; each is (R (3, 3), t (3,) mm)."""
    (ra, ta), (rb, tb) = a_from_b, b_from_c
    return ra @ rb, ra @ tb + ta


def invert(a_from_b: Rigid) -> Rigid:
    """b_from_a of a rigid a_from_b = (R (3, 3), t (3,) mm)."""
    r, t = a_from_b
    return r.T, -r.T @ t


def project_to_rotation(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """The proper rotation nearest (Frobenius) to the 3×3 matrix `m`."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    rotation: NDArray[np.float64] = u @ np.diag([1.0, 1.0, d]) @ vt
    return rotation


@dataclass(frozen=True)
class MeanTransform:
    """The mean of several estimates of one rigid transform, and how far they spread.

    `spread_mm` is the largest distance of an estimate's translation from the mean (mm);
    `spread_rad` the largest rotation angle between an estimate and the mean rotation (rad).
    """

    transform: Rigid
    n: int
    spread_mm: float
    spread_rad: float


def mean_transform(estimates: Sequence[Rigid]) -> MeanTransform:
    """Chordal L2 mean of rigid transforms: mean translation, rotation = SO(3) projection of the mean matrix.

    Exact when the estimates agree; for small scatter it equals the geodesic mean to second order.
    Raises ValueError on an empty input (callers check for shared stops first).
    """
    if not estimates:
        raise ValueError("mean_transform needs at least one estimate")
    return mean_of_stacked(np.array([r for r, _ in estimates]), np.array([t for _, t in estimates]))


def mean_of_stacked(rs: NDArray[np.float64], ts: NDArray[np.float64]) -> MeanTransform:
    """`mean_transform` of n estimates given stacked: rotations (n, 3, 3), translations (n, 3) mm; n ≥ 1."""
    if len(rs) == 0:
        raise ValueError("mean_transform needs at least one estimate")
    r_mean = project_to_rotation(rs.mean(axis=0))
    t_mean = ts.mean(axis=0)
    cos = (np.einsum("ij,nij->n", r_mean, rs) - 1.0) / 2.0  # trace(r_mean.T @ r) per estimate
    spread_rad = float(np.max(np.arccos(np.clip(cos, -1.0, 1.0))))
    spread_mm = float(np.max(np.linalg.norm(ts - t_mean, axis=1)))
    return MeanTransform((r_mean, t_mean), len(rs), spread_mm, spread_rad)


def stacked_poses(views: Sequence[ViewData]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """cam_from_board of posed `views` stacked: rotations (n, 3, 3) and translations (n, 3) mm."""
    poses = [v.cam_from_board_rt for v in views]
    return (np.array([r for r, _ in poses]).reshape(-1, 3, 3), np.array([t for _, t in poses]).reshape(-1, 3))


def transform_points(rs: NDArray[np.float64], ts: NDArray[np.float64], points: NDArray[np.float64]
                     ) -> NDArray[np.float64]:
    """Points (m, 3) of a source frame mapped by n rigid transforms target_from_source, stacked as rotations
    (n, 3, 3) and translations (n, 3) mm: (n, m, 3) in the target frame, mm."""
    return points @ np.transpose(rs, (0, 2, 1)) + ts[:, None, :]  # matmul: 5× einsum's speed here


WorldKind = Literal["tracker", "camera"]


@dataclass(frozen=True)
class Placement:
    """Where every location's camera is in the world frame, and how that was decided.

    `world` is ``"tracker"`` (the laser-tracker frame, when some location is registered) or ``"camera"``
    (the camera frame of `world_label`). `world_from_cam[label]` = (R (3, 3), t (3,) mm);
    `how[label]` says in words how that location was placed; `unplaced[label]` why one was not.
    """

    world: WorldKind
    world_label: str
    world_from_cam: dict[str, Rigid] = field(default_factory=dict)
    how: dict[str, str] = field(default_factory=dict)
    unplaced: dict[str, str] = field(default_factory=dict)
    shared: dict[str, MeanTransform] = field(default_factory=dict)


def _shared_stop_transform(ref_posed: Sequence[ViewData], other_posed: Sequence[ViewData]) -> MeanTransform | None:
    """ref_cam_from_cam from the board poses both saw (the two locations' posed views): mean over common stops
    of ref_cam_from_board · inv(cam_from_board). None if they share no stop."""
    ref_poses = {v.stop: v.cam_from_board_rt for v in ref_posed}
    common = [v for v in other_posed if v.stop in ref_poses]
    if not common:
        return None
    r_ref = np.array([ref_poses[v.stop][0] for v in common])
    t_ref = np.array([ref_poses[v.stop][1] for v in common])
    r_other, t_other = stacked_poses(common)
    rs = r_ref @ np.transpose(r_other, (0, 2, 1))  # ref_cam_from_board · board_from_cam, per stop
    ts = t_ref - np.einsum("nij,nj->ni", rs, t_other)
    return mean_of_stacked(rs, ts)


def place_locations(locations: Sequence[LocationData]) -> Placement:
    """Put every location's camera into one world frame (the rule the recording's README states).

    World frame: the tracker frame if any location has a usable registration (n_frames = 1, not
    degenerate); registered locations get world_from_cam = tracker_from_cam. Otherwise the world is the
    reference location's camera frame (the first location with board poses if the reference has none).
    Every other location is placed through the board poses it shares with an already placed one (the
    reference first, then the placed location with most stops in common): at stop s the board is
    physically the same, so ref_cam_from_cam = ref_cam_from_board(s) · inv(cam_from_board(s)), averaged
    over the common stops (`mean_transform`). A location sharing no stop with any placed one is unplaced.
    """
    registered = [loc for loc in locations if loc.registration is not None]
    posed = {id(loc): loc.posed_views() for loc in locations}  # each location's posed views, listed once
    placed: dict[str, Rigid] = {}
    how: dict[str, str] = {}
    if registered:
        world: WorldKind = "tracker"
        world_label = "tracker"
        for loc in registered:
            reg = loc.registration
            assert reg is not None
            placed[loc.label] = (reg.R, reg.t_mm)
            how[loc.label] = (f"registered to the tracker ({reg.method}, overall error {reg.overall_mm:.3f} mm "
                              f"over {len(reg.stops)} stops)")
    else:
        world = "camera"
        candidates = [loc for loc in locations if loc.is_reference and posed[id(loc)]]
        candidates += [loc for loc in locations if posed[id(loc)] and loc not in candidates]
        if not candidates:
            return Placement("camera", "none", unplaced={loc.label: "no solved board pose" for loc in locations})
        root = candidates[0]
        world_label = root.label
        placed[root.label] = (np.eye(3), np.zeros(3))
        how[root.label] = "defines the world frame" + ("" if root.is_reference else " (the reference has no poses)")
    shared: dict[str, MeanTransform] = {}
    by_label = {loc.label: loc for loc in locations}
    posed_stops = {loc.label: {v.stop for v in posed[id(loc)]} for loc in locations}
    reference_first = sorted(locations, key=lambda loc: not loc.is_reference)
    progress = True
    while progress:
        progress = False
        for loc in locations:
            if loc.label in placed or not posed[id(loc)]:
                continue
            own = {v.stop for v in posed[id(loc)]}
            best: tuple[LocationData, int] | None = None  # count the shared stops first, average once
            for anchor in reference_first:
                if anchor.label not in placed:
                    continue
                n = len(own & posed_stops[anchor.label])
                if n and (best is None or n > best[1] or (anchor.is_reference and n == best[1])):
                    best = (anchor, n)
            if best is None:
                continue
            anchor = best[0]
            mean = _shared_stop_transform(posed[id(by_label[anchor.label])], posed[id(loc)])
            assert mean is not None
            placed[loc.label] = compose(placed[anchor.label], mean.transform)
            shared[loc.label] = mean
            how[loc.label] = (f"from {mean.n} stop(s) shared with {anchor.label} (board poses; spread "
                              f"{mean.spread_mm:.3f} mm, {np.degrees(mean.spread_rad):.4f}°)")
            progress = True
    unplaced = {}
    for loc in locations:
        if loc.label not in placed:
            unplaced[loc.label] = ("no solved board pose" if not posed[id(loc)]
                                   else "no registration and no stop in common with a placed location")
    return Placement(world, world_label, placed, how, unplaced, shared)


@dataclass(frozen=True)
class BoardMesh:
    """Triangles of the printed checkerboard in the board frame (mm), two colours, 4 unshared vertices per square."""

    vertex_positions: NDArray[np.float64]  # (4·n_squares, 3) mm, z = 0
    triangle_indices: NDArray[np.uint32]  # (2·n_squares, 3)
    vertex_colors: NDArray[np.uint8]  # (4·n_squares, 3) sRGB
    outline: NDArray[np.float64]  # (5, 3) closed outline of the printed squares, mm


DARK = np.array([30, 30, 30], dtype=np.uint8)
LIGHT = np.array([235, 235, 225], dtype=np.uint8)


def board_mesh(board: Board, light: NDArray[np.uint8] = LIGHT, dark: NDArray[np.uint8] = DARK) -> BoardMesh:
    """The (cols + 1) × (rows + 1) printed squares around the inner-corner grid.

    Square (i, j), i = −1 … cols − 1 along x and j = −1 … rows − 1 along y, spans
    [i·s, (i+1)·s] × [j·s, (j+1)·s]; it is dark when i + j is even (so the outer corner square at
    (−1, −1) is dark, as OpenCV's pattern image draws it).
    """
    s = board.square_mm
    vertices: list[tuple[float, float, float]] = []
    triangles: list[tuple[int, int, int]] = []
    colors: list[NDArray[np.uint8]] = []
    for j in range(-1, board.rows):
        for i in range(-1, board.cols):
            k = len(vertices)
            x0, x1, y0, y1 = i * s, (i + 1) * s, j * s, (j + 1) * s
            vertices += [(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)]
            triangles += [(k, k + 1, k + 2), (k, k + 2, k + 3)]
            colors += [dark if (i + j) % 2 == 0 else light] * 4
    x0, y0, x1, y1 = -s, -s, board.cols * s, board.rows * s
    outline = np.array([(x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0), (x0, y0, 0)], dtype=np.float64)
    return BoardMesh(np.array(vertices, dtype=np.float64), np.array(triangles, dtype=np.uint32),
                     np.array(colors, dtype=np.uint8), outline)


@functools.lru_cache(maxsize=16)
def board_parts(board: Board) -> BoardParts:
    """The geometry drawn for a board (computed once per board)."""
    return BoardParts(board_mesh(board), board.labelled_corners_board(), board.centre_board())


@dataclass(frozen=True)
class BoardParts:
    """A board's drawn geometry in its own frame (mm): the mesh (with its outline), p1…p4 as the ΔY convention
    labels them (4, 3), the centre (3,)."""

    mesh: BoardMesh
    corners: NDArray[np.float64]
    centre: NDArray[np.float64]


def frustum_points(K: NDArray[np.float64], width: int, height: int, depth_mm: float) -> NDArray[np.float64]:
    """(5, 3) camera frame, mm: the optical centre, then the image corners (0, 0), (W, 0), (W, H), (0, H) px
    back-projected through K (3, 3) px to z = `depth_mm` — the frustum a Rerun Pinhole draws."""
    uv1 = np.array([[0.0, 0.0, 1.0], [width, 0.0, 1.0], [width, height, 1.0], [0.0, height, 1.0]])
    rays = uv1 @ np.linalg.inv(K).T
    return np.vstack([np.zeros(3), depth_mm * rays / rays[:, 2:3]])


#: One strip through the five `frustum_points` tracing all 8 edges (the image rectangle, then the four rays
#: from the optical centre 0; two rays are drawn twice, as no path covers each edge once).
FRUSTUM_PATH = [1, 2, 3, 4, 1, 0, 3, 0, 2, 0, 4]


def image_plane_mm(loc: LocationData) -> float:
    """Frustum depth drawn for a camera: a quarter of its median board distance (mm), 100 mm without poses."""
    z = [float(v.tvec_mm[2]) for v in loc.posed_views() if v.tvec_mm is not None]
    return 0.25 * float(np.median(z)) if z else 100.0
