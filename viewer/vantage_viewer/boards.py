"""The boards in the scene, and the column helpers every timed send uses.

Every posed view's board at its stored pose (static, in the location's camera frame), and the board of the
current stop moving along the `stop` timeline (cam_from_board per posed stop; its geometry, in the board frame,
appears where the location saw the board and vanishes where not). Lengths mm, the board frame OpenCV's
object-point frame (origin at the first inner corner, z = 0 on the board); entity paths as
`vantage_viewer.scene` lists them.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage_viewer.columns import any_values, batches, columns
from vantage_viewer.geometry import board_parts, stacked_poses, transform_points
from vantage_viewer.palette import packed, packed_rows, radii
from vantage_viewer.reader import LocationData, ViewData

TIMELINE = "stop"
REPROJECTED = (255, 40, 200)
CORNER_LABELS = ("p1", "p2", "p3", "p4")


def stop_column(seq: Sequence[int]) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, sequence=np.asarray(seq, dtype=np.int64))]


def split_rows(columns: rr.ComponentColumnList, lengths: Mapping[str, Sequence[int] | NDArray[np.int64]]
          ) -> list[rr.ComponentColumn]:
    """`columns` of one archetype with the components named in `lengths` (e.g. "Points3D:positions") split
    into rows of those lengths; every other component gets one value per row, which applies to all of the
    row's instances (a colour, a radius)."""
    return [c.partition(lengths[c.component_descriptor().component])
            if c.component_descriptor().component in lengths else c for c in columns]


def log_boards(rec: rr.RecordingStream, board: Board, base: str, views: Sequence[ViewData],
               color: NDArray[np.uint8]) -> None:
    """Every posed view's board at its stored pose, static, as one batch per kind in the camera frame (mm):
    `base/boards` (centres labelled by stop id, and the exact poses), its mesh, outline and corners p1…p4."""
    posed = [v for v in views if v.posed]
    if not posed:
        return
    n = len(posed)
    rs, ts = stacked_poses(posed)
    parts = board_parts(board)
    mesh = parts.mesh
    nv = len(mesh.vertex_positions)
    radius = 0.08 * board.square_mm
    path = f"{base}/boards"
    stop_ids = [v.stop for v in posed]
    colors = packed(color)
    rec.log(path, [*batches(rr.Points3D, positions=transform_points(rs, ts, parts.centre[None])[:, 0],
                            radii=radii(1.5 * radius), colors=colors, labels=stop_ids, show_labels=[False]),
                   *any_values(stop_id=stop_ids, cam_from_board_R=rs.reshape(-1), cam_from_board_t_mm=ts.reshape(-1))],
            static=True)
    triangles = mesh.triangle_indices[None] + (nv * np.arange(n, dtype=np.uint32))[:, None, None]
    rec.log(f"{path}/mesh", batches(rr.Mesh3D, vertex_positions=transform_points(rs, ts, mesh.vertex_positions),
                                    triangle_indices=triangles,
                                    vertex_colors=np.tile(_vertex_colors(board), n)), static=True)
    rec.log(f"{path}/outline", batches(rr.LineStrips3D, strips=transform_points(rs, ts, mesh.outline), colors=colors,
                                       radii=radii(0.5 * radius)), static=True)
    rec.log(f"{path}/corners", batches(rr.Points3D, positions=transform_points(rs, ts, parts.corners),
                                       radii=radii(radius), colors=colors, labels=list(CORNER_LABELS) * n,
                                       show_labels=[False]), static=True)


@functools.lru_cache(maxsize=16)
def _vertex_colors(board: Board) -> NDArray[np.uint32]:
    """The board mesh's vertex colours, packed (computed once per board)."""
    return packed_rows(board_parts(board).mesh.vertex_colors)


def send_board_poses(rec: rr.RecordingStream, path: str, seq: Sequence[int], views: Sequence[ViewData]) -> None:
    """Transform3D cam_from_board of posed `views` at stop indices `seq`, one column send."""
    rs, ts = stacked_poses(views)
    # Transform3D's matrix is stored column-major: each rotation's transpose, flat
    rec.send_columns(path, indexes=stop_column(seq), columns=columns(rr.Transform3D, translation=ts,
                                                                     mat3x3=np.transpose(rs, (0, 2, 1))))


def send_board_geometry(rec: rr.RecordingStream, board: Board, path: str, seq: Sequence[int] | None,
                        visible: Sequence[bool], color: NDArray[np.uint8] | tuple[int, int, int]) -> None:
    """A board's mesh, outline, labelled corners and centre in its own frame (mm) under `path`, one column send
    per kind: at stop index seq[i] the whole board if visible[i], else nothing (empty rows hide it). With `seq`
    None the one row of `visible` is static."""
    rgb = (int(color[0]), int(color[1]), int(color[2]))
    key = None if seq is None else tuple(int(k) for k in seq)
    for name, index, kind in board_geometry_columns(board, key, tuple(bool(v) for v in visible), rgb):
        rec.send_columns(f"{path}/{name}", indexes=index, columns=kind)


@functools.lru_cache(maxsize=64)
def board_geometry_columns(board: Board, seq: tuple[int, ...] | None, visible: tuple[bool, ...],
                           color: tuple[int, int, int]) -> tuple[tuple[str, list[rr.TimeColumn],
                                                                       list[rr.ComponentColumn]], ...]:
    """The columns `send_board_geometry` sends, (entity name under the board, time index, columns) per kind.
    Every location's current board is the same board in the same colour, shown or hidden at the stops it did or
    did not see: locations with the same stops share one conversion (the columns are read, never changed)."""
    parts = board_parts(board)
    mesh = parts.mesh
    shown = int(sum(visible))
    radius = 0.08 * board.square_mm

    def lengths(per_board: int) -> NDArray[np.int64]:
        return np.where(np.asarray(visible, dtype=bool), per_board, 0)

    index = [] if seq is None else stop_column(seq)
    rows = len(visible)
    nv, nt = len(mesh.vertex_positions), len(mesh.triangle_indices)
    return (
        ("mesh", index, split_rows(rr.Mesh3D.columns(
            vertex_positions=np.tile(mesh.vertex_positions, (shown, 1)),
            vertex_colors=np.tile(mesh.vertex_colors, (shown, 1)),
            triangle_indices=np.tile(mesh.triangle_indices, (shown, 1))),
            {"Mesh3D:vertex_positions": lengths(nv), "Mesh3D:vertex_colors": lengths(nv),
             "Mesh3D:triangle_indices": lengths(nt)})),
        ("outline", index, split_rows(rr.LineStrips3D.columns(
            strips=[mesh.outline] * shown, colors=packed(color, rows),
            radii=np.full(rows, 0.5 * radius, np.float32)), {"LineStrips3D:strips": lengths(1)})),
        ("corners", index, split_rows(rr.Points3D.columns(
            positions=np.tile(parts.corners, (shown, 1)), labels=list(CORNER_LABELS) * shown,
            colors=packed(color, rows), radii=np.full(rows, radius, np.float32), show_labels=[True] * rows),
            {"Points3D:positions": lengths(4), "Points3D:labels": lengths(4)})),
        ("centre", index, split_rows(rr.Points3D.columns(
            positions=np.tile(parts.centre, (shown, 1)), colors=packed(color, rows),
            radii=np.full(rows, 1.5 * radius, np.float32)), {"Points3D:positions": lengths(1)})),
    )


def send_current_board(rec: rr.RecordingStream, board: Board, base: str, loc: LocationData,
                       stops: dict[str, int]) -> None:
    """`base/board`: the board of the current stop, moving along the `stop` timeline; at stops this location
    did not see it vanishes. The geometry only needs a row where it appears or vanishes (latest-at)."""
    posed = loc.posed_views()
    if not posed:
        return
    send_board_poses(rec, f"{base}/board", [stops[v.stop] for v in posed], posed)
    seen = {v.stop for v in posed}
    seq, visible, before = [], [], False
    for stop, k in stops.items():
        now = stop in seen
        if now != before:
            seq.append(k)
            visible.append(now)
            before = now
    send_board_geometry(rec, board, f"{base}/board", seq, visible, REPROJECTED)
