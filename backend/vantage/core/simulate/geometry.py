"""Geometry of a synthetic experiment: the camera, the rail, camera aiming, the robot path, board poses.

Frames (all mm): world (origin at the work-area centre, X along the rail, Y from the rail towards the
work area, Z up), camera (OpenCV: x right, y down, z forward), board (OpenCV object points: origin at
the first inner corner, x along the columns, y along the rows, z = 0 on the board). Transforms are
4×4 homogeneous matrices named target_from_source: `X_cam = cam_from_board @ X_board`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vantage.core.board import Board, delta_y, labelled_corners_cam, location_displacement
from vantage.core.camera_model import CameraModel
from vantage.core.rotation import matrix_from_zyx, rvec_from_matrix
from vantage.core.simulate.scenario import BoardSpec, CameraSpec, PathSpec, RailSpec
from vantage.core.targets import Charuco
from vantage.errors import DegenerateGeometryError, InvalidInputError

Mat4 = NDArray[np.float64]

#: Board frame axes in the world for the unrotated board: x along world X, y down (−Z), z = x × y
#: pointing away from a camera on the rail (+Y), so a camera facing the board sees it as OpenCV expects.
WORLD_FROM_BOARD_BASE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def rigid(R: ArrayLike, t: ArrayLike) -> Mat4:
    """4×4 transform from a 3×3 rotation and a (3,) translation (mm)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T: Mat4) -> Mat4:
    """Inverse of a rigid 4×4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    return rigid(R.T, -R.T @ t)


def rvec_tvec(T: Mat4) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """OpenCV (rvec (3,) radians, tvec (3,) mm) of a rigid 4×4 transform."""
    return rvec_from_matrix(T[:3, :3]), T[:3, 3].copy()


def camera_model(spec: CameraSpec) -> CameraModel:
    """The true intrinsics: fx = lens / pixel pitch unless given, principal point off-centre by the offset."""
    fx = spec.fx_px if spec.fx_px is not None else spec.lens_mm / spec.pixel_size_um * 1000.0
    fy = spec.fy_px if spec.fy_px is not None else fx
    cx = (spec.width_px - 1) / 2 + spec.principal_offset_px[0]
    cy = (spec.height_px - 1) / 2 + spec.principal_offset_px[1]
    return CameraModel(fx=fx, fy=fy, cx=cx, cy=cy, dist=np.array(spec.dist), dist_model="k1k2p1p2k3",
                       image_size=(spec.width_px, spec.height_px))


def board_of(spec: BoardSpec) -> Board:
    """The `vantage.core.board.Board` of a board spec (outline = the squares' extent); a
    `vantage.core.targets.Charuco` for a ChArUco spec."""
    if spec.target == "charuco":
        try:
            return Charuco(cols=spec.cols, rows=spec.rows, square_mm=spec.square_mm, pairing=spec.pairing,
                           outline_width_mm=(spec.cols + 1) * spec.square_mm,
                           outline_height_mm=(spec.rows + 1) * spec.square_mm, marker_mm=spec.marker_mm,
                           dictionary=spec.dictionary, legacy_pattern=spec.legacy_pattern)
        except InvalidInputError as exc:
            raise InvalidInputError(f"scenario field {exc}") from None
    return Board(cols=spec.cols, rows=spec.rows, square_mm=spec.square_mm, pairing=spec.pairing,
                 outline_width_mm=(spec.cols + 1) * spec.square_mm,
                 outline_height_mm=(spec.rows + 1) * spec.square_mm)


def look_at(position_world: ArrayLike, target_world: ArrayLike) -> Mat4:
    """world_from_cam of a camera at `position_world` (3,) mm looking at `target_world` (3,) mm, image x horizontal.

    Raises `DegenerateGeometryError` if the camera looks straight up or down (image x undefined).
    """
    c = np.asarray(position_world, dtype=np.float64)
    z = np.asarray(target_world, dtype=np.float64) - c
    if np.linalg.norm(z) < 1e-9:
        raise DegenerateGeometryError("camera position equals its aim point")
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:
        raise DegenerateGeometryError("camera looks straight up or down; its image x axis is undefined")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return rigid(np.column_stack([x, y, z]), c)


def rail_distances(rail: RailSpec) -> NDArray[np.float64]:
    """(K,) distances d of the locations along the rail from the first, mm."""
    if rail.d_mm is not None:
        return np.array(rail.d_mm, dtype=np.float64)
    if rail.locations == 1:
        return np.zeros(1)
    return np.linspace(0.0, rail.length_mm, rail.locations)


def world_from_cam_at(rail: RailSpec, d_mm: float) -> Mat4:
    """world_from_cam of a camera at distance `d_mm` along the rail, aimed per `rail.aim`."""
    direction = np.asarray(rail.direction, dtype=np.float64)
    position = np.asarray(rail.start_mm, dtype=np.float64) + d_mm * direction / np.linalg.norm(direction)
    if rail.aim == "point":
        return look_at(position, rail.aim_point_mm)
    assert rail.fixed_rzyx_deg is not None  # required with aim 'fixed' (scenario validation)
    a, b, g = np.radians(rail.fixed_rzyx_deg)
    return rigid(matrix_from_zyx(a, b, g), position)


def stop_centres(path: PathSpec) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Board centres (M, 3) in the world, mm, and the path's wrist yaw (M,) radians, per stop.

    `linear`: evenly spaced on the segment start → end (collinear, zero yaw). `pickplace`: an arc
    from pick to place lifted by `lift_mm` (sin πs), swung out of plane along Y by `bulge_mm`
    (sin 2πs), with the wrist yaw ramping over `yaw_span_deg`.
    """
    s = np.linspace(0.0, 1.0, path.stops) if path.stops > 1 else np.array([0.5])
    if path.kind == "linear":
        a, b = np.array(path.start_mm), np.array(path.end_mm)
        return a + s[:, None] * (b - a), np.zeros(path.stops)
    a, b = np.array(path.pick_mm), np.array(path.place_mm)
    centres = a + s[:, None] * (b - a)
    centres[:, 2] += path.lift_mm * np.sin(np.pi * s)
    centres[:, 1] += path.bulge_mm * np.sin(2 * np.pi * s)
    yaw = np.radians(path.yaw_span_deg) * (s - 0.5)
    return centres, yaw


def stop_tilts(path: PathSpec, rng: np.random.Generator,
               acceptable: Callable[[int, NDArray[np.float64]], bool] | None = None) -> NDArray[np.float64]:
    """(M, 2) per-stop tilts about the board x and y axes, radians, seeded.

    Tilt directions are stratified round the circle (so the board planes are far from parallel, as
    Zhang's calibration needs) and shuffled over the stops; magnitudes uniform in [tilt_min_deg,
    tilt_max_deg]. A stop's tilt is redrawn while `acceptable(stop, tilt)` is false: 100 draws in
    its direction stratum, then 100 in any direction; then raises `InvalidInputError`.
    """
    m = path.stops
    order = rng.permutation(m)
    phi0 = rng.uniform(0.0, 2 * np.pi)
    tilts = np.zeros((m, 2))
    for i in range(m):
        for attempt in range(200):
            stratum = order[i] if attempt < 100 else rng.integers(m)  # then any direction
            phi = 2 * np.pi * (stratum + rng.uniform()) / m + phi0
            theta = math.radians(rng.uniform(path.tilt_min_deg, path.tilt_max_deg))
            tilt = np.array([theta * math.cos(phi), path.tilt_y_scale * theta * math.sin(phi)])
            if acceptable is None or acceptable(i, tilt):
                tilts[i] = tilt
                break
        else:
            raise InvalidInputError(
                f"stop {i + 1}: no tilt in [{path.tilt_min_deg}, {path.tilt_max_deg}] deg keeps every location "
                f"within path.max_obliquity_deg = {path.max_obliquity_deg} (lower the tilts or raise the limit)")
    return tilts


def obliquity_rad(cam_from_board: Mat4, board: Board) -> float:
    """Angle between the board normal and the line of sight to the board centre, radians."""
    normal = cam_from_board[:3, 2]
    centre = cam_from_board[:3, :3] @ board.centre_board() + cam_from_board[:3, 3]
    return float(np.arccos(min(1.0, float(abs(normal @ centre) / np.linalg.norm(centre)))))


def world_from_board_at(board: Board, path: PathSpec, stop: int, tilt: NDArray[np.float64]) -> Mat4:
    """world_from_board of stop `stop` (0-based) with `tilt` (2,) radians about board x and y.

    R = R_base · Ry(yaw + tilt_y) · Rx(−base_pitch + tilt_x): Ry turns about the board's vertical y
    axis and Rx about its own x axis, so the board x axis stays horizontal (the ΔY model's assumption).
    """
    centres, yaw = stop_centres(path)
    R = WORLD_FROM_BOARD_BASE @ matrix_from_zyx(0.0, yaw[stop] + tilt[1], 0.0) @ matrix_from_zyx(
        0.0, 0.0, -math.radians(path.base_pitch_deg) + tilt[0])
    return rigid(R, centres[stop] - R @ board.centre_board())


def world_from_boards(board: Board, path: PathSpec, tilts: NDArray[np.float64]) -> list[Mat4]:
    """world_from_board per stop (see `world_from_board_at`); `tilts` (M, 2) radians."""
    if len(tilts) != path.stops:
        raise InvalidInputError(f"{len(tilts)} tilts for {path.stops} stops")
    return [world_from_board_at(board, path, i, t) for i, t in enumerate(tilts)]


def board_outline_board(spec: BoardSpec, per_edge: int = 16) -> NDArray[np.float64]:
    """(4·per_edge, 3) points round the physical board edge (squares plus white margin), board frame, mm."""
    s, m = spec.square_mm, spec.margin_mm
    x0, y0 = -s - m, -s - m
    x1, y1 = spec.cols * s + m, spec.rows * s + m
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    edges = [np.column_stack([x0 + t * (x1 - x0), np.full_like(t, y0)]),
             np.column_stack([np.full_like(t, x1), y0 + t * (y1 - y0)]),
             np.column_stack([x1 - t * (x1 - x0), np.full_like(t, y1)]),
             np.column_stack([np.full_like(t, x0), y1 - t * (y1 - y0)])]
    pts = np.concatenate(edges)
    return np.column_stack([pts, np.zeros(len(pts))])


def project(model: CameraModel, cam_from_x: Mat4, p_x: ArrayLike) -> NDArray[np.float64]:
    """(n, 2) pixel positions (OpenCV pixel centres) of points `p_x` (n, 3) mm, with distortion.

    Raises `InvalidInputError` if a point is not in front of the camera.
    """
    p = np.asarray(p_x, dtype=np.float64).reshape(-1, 3)
    depth = p @ cam_from_x[2, :3] + cam_from_x[2, 3]
    if np.any(depth <= 1.0):
        raise InvalidInputError("board is behind or at the camera: check the rail and path positions")
    rvec, tvec = rvec_tvec(cam_from_x)
    uv, _ = cv2.projectPoints(p, rvec, tvec, model.K, model.dist)
    return uv.reshape(-1, 2).astype(np.float64, copy=False)


def frame_clearance_px(model: CameraModel, cam_from_board: Mat4, spec: BoardSpec) -> float:
    """Smallest distance, px, from the projected board edge to the image border (negative = out of frame)."""
    uv = project(model, cam_from_board, board_outline_board(spec))
    w, h = model.image_size
    return float(min(uv[:, 0].min(), uv[:, 1].min(), (w - 1) - uv[:, 0].max(), (h - 1) - uv[:, 1].max()))


def corners_in_frame(model: CameraModel, cam_from_board: Mat4, board: Board) -> int:
    """Number of inner corners whose projection lies inside the image."""
    return int(len(visible_corner_ids(model, cam_from_board, board)))


def visible_corner_ids(model: CameraModel, cam_from_board: Mat4, board: Board) -> NDArray[np.int64]:
    """Ids (rows of `board.object_points()`) of the inner corners whose projection lies inside the image."""
    uv = project(model, cam_from_board, board.object_points())
    w, h = model.image_size
    inside = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] <= h - 1)
    return np.flatnonzero(inside).astype(np.int64)


_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)


def shift_in_image(model: CameraModel, cam_from_board: Mat4, shift_px: ArrayLike,
                   board: Board | None = None) -> Mat4:
    """cam_from_board translated parallel to the image plane so the board centre's image moves by `shift_px`.

    `shift_px` (2,) px; `board` gives the centre (board frame, mm; default: the board origin, the first
    inner corner). The centre keeps its depth and goes to the ray of its shifted (distorted) pixel, so
    its projection moves by exactly `shift_px` (to ~1e-9 px); a point at another depth Z moves by
    about shift · Z_centre / Z.
    """
    shift = np.asarray(shift_px, dtype=np.float64).reshape(2)
    p_board = board.centre_board() if board is not None else np.zeros(3)
    centre_cam = cam_from_board[:3, :3] @ p_board + cam_from_board[:3, 3]
    target = project(model, cam_from_board, p_board[None, :])[0] + shift
    ray = cv2.undistortPoints(target.reshape(1, 1, 2), model.K, model.dist,
                              criteria=_UNDISTORT_CRITERIA).reshape(2)
    out = cam_from_board.copy()
    out[:2, 3] += ray * centre_cam[2] - centre_cam[:2]
    return out


def push_partly_out(model: CameraModel, cam_from_board: Mat4, spec: BoardSpec,
                    rng: np.random.Generator) -> Mat4:
    """cam_from_board shifted in the image plane so 25–60 % of the board's width lies past one image edge."""
    board = board_of(spec)
    uv = project(model, cam_from_board, board_outline_board(spec))
    w, h = model.image_size
    edge = int(rng.integers(4))
    out_frac = rng.uniform(0.25, 0.6)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    size = hi - lo
    shift = {0: (-(lo[0] + out_frac * size[0]), 0.0), 1: ((w - 1) - hi[0] + out_frac * size[0], 0.0),
             2: (0.0, -(lo[1] + out_frac * size[1])), 3: (0.0, (h - 1) - hi[1] + out_frac * size[1])}[edge]
    moved = shift_in_image(model, cam_from_board, shift, board)
    if corners_in_frame(model, moved, board) == board.n_corners:
        raise InvalidInputError("could not push the board partly out of frame")  # not reachable for sane scenes
    return moved


def location_delta_y(board: Board, cam_from_world: Mat4, world_from_board: list[Mat4]) -> NDArray[np.float64]:
    """(M,) true Δy per view, mm (README "Conventions", paper eq. 1), of boards seen from one camera."""
    poses = [rvec_tvec(cam_from_world @ T) for T in world_from_board]
    rvecs = np.array([r for r, _ in poses])
    tvecs = np.array([t for _, t in poses])
    return delta_y(labelled_corners_cam(board, rvecs, tvecs))


def delta_y_sum_at(board: Board, rail: RailSpec, world_from_board: list[Mat4], d_mm: float) -> float:
    """True ΔY (sum over views, mm) for a camera at `d_mm` along the rail (any real d, not only a location)."""
    cam_from_world = invert(world_from_cam_at(rail, d_mm))
    return location_displacement(location_delta_y(board, cam_from_world, world_from_board)).sum_mm


def balanced_positions(board: Board, rail: RailSpec, world_from_board: list[Mat4],
                       lo_mm: float, hi_mm: float, samples: int = 241) -> list[float]:
    """Every d in [lo_mm, hi_mm] where the true ΔY crosses zero, mm (sampled, then Brent's method to 1e-6 mm)."""
    from scipy.optimize import brentq  # here: scipy.optimize costs every importer of the simulator ≈ 50 MB

    grid = np.linspace(lo_mm, hi_mm, samples)
    values = np.array([delta_y_sum_at(board, rail, world_from_board, d) for d in grid])
    roots = []
    for i in range(samples - 1):
        a, b = values[i], values[i + 1]
        if a == 0.0:
            roots.append(float(grid[i]))
        elif a * b < 0:
            roots.append(float(brentq(lambda d: delta_y_sum_at(board, rail, world_from_board, d),
                                      grid[i], grid[i + 1], xtol=1e-6)))
    return roots
