"""One logging function per thing in the scene (the boards in `vantage_viewer.boards`, the robot in
`vantage_viewer.handeye`). Every function takes an explicit `rr.RecordingStream`.

The scene is columnar: whatever changes along the `stop` timeline goes out as one `send_columns` per
entity (a row per stop), and the many small static things (every board pose of a location, every camera
pose around the board) are one entity each with many instances, their geometry placed with numpy.
Entity paths mirror the frame tree (lengths mm everywhere, as in the store)::

    world                                    world frame: tracker frame, or the reference camera's frame
    world/README                             how the world frame was chosen and each camera placed
    world/locations/LOC1                     LOC1's camera frame: Transform3D world_from_cam (+ exact float64),
                                             a point at the optical centre labelled LOC1, and its figures as
                                             properties (d_mm, delta_y_mean_mm, overall_error_mm, rms_px)
    world/locations/LOC1/camera              Pinhole (true K, resolution; OpenCV RDF)
    world/locations/LOC1/camera/image        the stored image per stop (EncodedImage, bytes as stored)
    world/locations/LOC1/camera/undistorted  it undistorted (skew-aware), JPEG (cached, `vantage_viewer.undistort`)
    world/locations/LOC1/camera/corners/…    detected and reprojected corners per stop, px
    world/locations/LOC1/boards              every posed stop's board centre (labelled by stop id), camera
                                             frame, with the exact poses as AnyValues: stop_id (n,),
                                             cam_from_board_R (n·9, row-major), cam_from_board_t_mm (n·3)
    world/locations/LOC1/boards/{mesh,outline,corners}  those boards' checkered meshes, outlines and
                                             labelled corners p1…p4, one batch each, camera frame
    world/locations/LOC1/board               the board at the current stop: Transform3D cam_from_board per
                                             posed stop; its {mesh,outline,corners,centre} (board frame)
                                             appear where the location saw the board, vanish where not
    world/tracker/points                     tracker readings; centres/LOC1, errors_x50/LOC1 after registration
    world/robot                              the robot base frame, placed through a location's base_from_cam
                                             (`vantage_viewer.handeye`): flanges per stop and the hand-eye chain
    robot                                    eye-in-hand: the base frame, the flange moving along `stop` with
                                             the camera on it (flange_from_cam), the board fixed at
                                             base_from_board (`vantage_viewer.handeye`)
        metrics/rms_px/LOC1, metrics/delta_y_mm/LOC1  per-view scalars on timeline `stop`
                                             (stop "01" is #1, `stop_index`)
    pattern                                  pattern-centric tree (board frame): pattern/board, and per
                                             location pattern/LOC1/frustums (every pose's frustum as a line
                                             strip) and pattern/LOC1/centres (optical centres, by stop id)

A location that cannot be placed in the world is logged under ``unplaced/LOC3`` (its own camera frame).
On a stop where a location has no view (or no image, or no corners) its rows are empty: nothing is drawn.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import rerun as rr
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.detection import read_image
from vantage.core.filters import spec_from_dict
from vantage.errors import InvalidInputError
from vantage.store.files import sniff_image_type
from vantage_viewer.blobs import Blobs
from vantage_viewer.boards import (
    REPROJECTED,
    log_boards,
    send_board_geometry,
    send_current_board,
    stop_column,
)
from vantage_viewer.columns import Batch, any_values, batches, columns
from vantage_viewer.geometry import (
    FRUSTUM_PATH,
    Placement,
    Rigid,
    compose,
    frustum_points,
    image_plane_mm,
    stacked_poses,
    transform_points,
)
from vantage_viewer.handeye import log_eye_in_hand, log_robot
from vantage_viewer.palette import location_color, packed, radii
from vantage_viewer.reader import LocationData, SessionData, ViewData
from vantage_viewer.undistort import UndistortCache, stored_sha256

#: Detection error arrows are drawn this many times longer than they are (mm per mm).
ERROR_MAGNIFICATION = 50

DETECTED = (40, 220, 40)
TRACKER = (255, 200, 0)
#: Up to this many locations every camera's label is drawn in 3D; beyond, only the selected camera's.
LABELLED_MAX = 6


def location_path(label: str, placement: Placement) -> str:
    """Root entity of a location: under world/ when placed, else unplaced/ (its own frame)."""
    return f"world/locations/{label}" if label in placement.world_from_cam else f"unplaced/{label}"


def error_entity() -> str:
    return f"world/tracker/errors_x{ERROR_MAGNIFICATION}"


def stop_index(session: SessionData) -> dict[str, int]:
    """Stop id → its value on the `stop` timeline, which the viewer shows as "#N": the stop's own number when
    every stop id is a distinct decimal number (stop "01" is #1, as the page names it), else its place in the
    natural order counted from 1 (the README entity lists the ids against the numbers).

    A sequence timeline, not a time column: the stops are an order, not instants, and a duration or timestamp
    would be shown as seconds or dates; the viewer has no text labels for timeline values, so the number is
    the stop id itself wherever it can be. The live stream (`vantage_viewer.live`) numbers stops the same way.
    """
    return stop_sequence(session.stops)


def stop_sequence(stops: Sequence[str]) -> dict[str, int]:
    """`stop_index` of stop ids given in natural order (see there)."""
    numbers = [int(s) if s.isascii() and s.isdigit() and len(s) <= 9 else None for s in stops]
    if stops and None not in numbers and len(set(numbers)) == len(numbers):
        return {s: n for s, n in zip(stops, numbers, strict=True) if n is not None}
    return {s: i + 1 for i, s in enumerate(stops)}


def log_world(rec: rr.RecordingStream, session: SessionData, placement: Placement,
              stops: dict[str, int] | None = None) -> None:
    """World axes and the README saying which frame the world is, how each camera got there, and which stop
    each value of the `stop` timeline is (`stops`, default `stop_index`)."""
    # Tracker frames are z-up; an OpenCV camera frame is x right, y down, z forward (RDF).
    coords = rr.ViewCoordinates.RIGHT_HAND_Z_UP if placement.world == "tracker" else rr.ViewCoordinates.RDF
    rec.log("world", coords, static=True)
    rec.log("world/README", rr.TextDocument(readme(session, placement, stops), media_type=rr.MediaType.MARKDOWN),
            static=True)


def readme(session: SessionData, placement: Placement, stops: dict[str, int] | None = None) -> str:
    if placement.world == "tracker":
        frame = "the **laser-tracker frame** (some location is registered to the tracker)"
    else:
        frame = (f"the **camera frame of {placement.world_label}** (OpenCV: x right, y down, z forward); "
                 "no location has a usable tracker registration")
    lines = [f"# {session.name} (session {session.id})", "", f"World frame: {frame}. Lengths in mm.", "",
             "## Camera locations", ""]
    for loc in session.locations:
        if loc.label in placement.how:
            lines.append(f"- **{loc.label}** (d = {loc.d_mm:g} mm; {camera_figures(loc)}): {placement.how[loc.label]}")
        else:
            lines.append(f"- **{loc.label}**: could not be placed: {placement.unplaced[loc.label]} "
                         f"(shown alone under `unplaced/{loc.label}`)")
        if loc.registration_note:
            lines.append(f"  - {loc.registration_note}")
    lines += ["", "Unregistered locations are placed through the board poses they share with a placed one: "
              "at a common stop the board is the same, so ref_cam_from_cam = ref_cam_from_board · "
              "inv(cam_from_board); the estimates are averaged over the common stops (mean translation, "
              "rotation = nearest rotation to the mean matrix). The spread is the largest deviation of a "
              "single stop's estimate from that mean.", ""]
    if placement.world == "tracker" and session.tracker:
        lines += [f"Tracker points are yellow; the camera-derived board centres of each registered location are "
                  f"in its colour; arrows `{error_entity()}` show the detection error e = T·c_cam − p_tracker "
                  f"magnified **×{ERROR_MAGNIFICATION}**.", ""]
    elif session.tracker:
        lines += ["Tracker readings exist but no location is registered, so they cannot be drawn in this frame.", ""]
    lines += ["## Timeline `stop`", "", "The viewer shows a stop as #N:", "",
              "| on the timeline | stop id |", "|---|---|"]
    lines += [f"| #{k} | {s} |" for s, k in (stops if stops is not None else stop_index(session)).items()]
    return "\n".join(lines) + "\n"


def camera_label(loc: LocationData) -> str:
    """The text drawn at a camera in the 3D views: its label only (several cameras' figures overlapped there);
    the figures are the entity's properties (`camera_properties`) and in the README."""
    return loc.label


def camera_figures(loc: LocationData) -> str:
    dy = "–" if loc.delta_y_mean_mm is None else f"{loc.delta_y_mean_mm:+.2f} mm"
    err = "–" if loc.overall_error_mm is None else f"{loc.overall_error_mm:.3f} mm"
    rms = "–" if loc.rms_px is None else f"{loc.rms_px:.3f} px"
    return f"ΔY (mean) {dy}, error {err}, RMS {rms}"


def camera_properties(loc: LocationData, **more: NDArray[np.float64]) -> list[Batch]:
    """A location's figures as properties of its camera entity (shown when the camera is selected): d (mm),
    ΔY mean (mm), overall detection error (mm), reprojection RMS (px); unknown ones are left out. `more`: other
    float64 properties of the entity, in the same batch. `rr.AnyValues` of them (`columns.any_values`)."""
    figures = {"d_mm": loc.d_mm, "delta_y_mean_mm": loc.delta_y_mean_mm, "overall_error_mm": loc.overall_error_mm,
               "rms_px": loc.rms_px}
    # float64 arrays of one value: what rerun stores for a float, without its per-value type inference
    arrays: dict[str, Any] = {**more, **{k: np.array([v], dtype=np.float64) for k, v in figures.items()
                                         if v is not None}}
    return any_values(**arrays)


def log_camera(rec: rr.RecordingStream, loc: LocationData, base: str, world_from_cam: Rigid | None,
               color: NDArray[np.uint8], *, show_label: bool = True) -> None:
    """The location's frame (Transform3D world_from_cam when placed, with its exact float64 copy as AnyValues
    world_from_cam_R (9,) row-major and world_from_cam_t_mm (3,)), its label at the optical centre (drawn if
    `show_label`, else shown on hover) and its pinhole frustum."""
    label = batches(rr.Points3D, positions=np.zeros((1, 3)), radii=radii(3.0), colors=packed(color),
                    labels=[camera_label(loc)], show_labels=[show_label])
    if world_from_cam is not None:
        r, t = world_from_cam
        # Transform3D's matrix is stored column-major: the rotation's transpose, flat
        rec.log(base, [*batches(rr.Transform3D, translation=t, mat3x3=np.transpose(r)), *label,
                       *camera_properties(loc, world_from_cam_R=np.asarray(r, dtype=np.float64).ravel(),
                                          world_from_cam_t_mm=np.asarray(t, dtype=np.float64))], static=True)
    else:
        rec.log(base, [*label, *camera_properties(loc)], static=True)
    if loc.camera is not None:
        cam = loc.camera
        rec.log(f"{base}/camera", batches(
            rr.Pinhole, image_from_camera=np.transpose(cam.K), resolution=np.array(cam.image_size, dtype=np.float32),
            camera_xyz=_rdf(), image_plane_distance=[image_plane_mm(loc)], color=packed(color)), static=True)


@functools.cache
def _rdf() -> Any:
    """The OpenCV camera frame (x right, y down, z forward) as rerun's ViewCoordinates array."""
    return rr.components.ViewCoordinatesBatch(rr.ViewCoordinates.RDF).as_arrow_array()


def _gather_images(views: Sequence[ViewData | None]) -> tuple[Blobs, list[str], NDArray[np.int64]]:
    """The stored files of `views` read into one blob column, their media types, and per view 1 if it has a
    (readable, known-type) image in the column, else 0."""
    blobs, media = Blobs(), []
    has_image = np.zeros(len(views), dtype=np.int64)
    for i, view in enumerate(views):
        if view is None or view.image_path is None or not blobs.add_file(view.image_path):
            continue
        if view.media_type is not None:
            media.append(view.media_type)
        else:
            try:
                media.append(sniff_image_type(blobs.head(len(blobs) - 1, 16))[0])
            except InvalidInputError:
                blobs.drop_last()
                continue
        has_image[i] = 1
    return blobs, media, has_image


def send_view_images(rec: rr.RecordingStream, base: str, loc: LocationData,
                     rows: Sequence[tuple[int, ViewData | None]], undistort: UndistortCache | None) -> None:
    """Under the pinhole, one row per (stop index, view or None): the stored image (bytes as stored), its
    undistorted copy (skipped when `undistort` is None) and the detected and reprojected corners (reprojected =
    detected + stored residuals), px; rows without a view, image or corners are empty. Each image column is one
    buffer of the files' bytes (`vantage_viewer.blobs`)."""
    cam = f"{base}/camera"
    index = stop_column([k for k, _ in rows])
    views = [v for _, v in rows]
    n = len(views)
    images, media, has_image = _gather_images(views)
    per_image = {"blob": has_image, "media_type": has_image}
    rec.send_columns(f"{cam}/image", indexes=index, columns=columns(
        rr.EncodedImage, per_image, blob=images.array(), media_type=media, draw_order=np.zeros(n, np.float32)))
    if undistort is not None and loc.camera is not None:
        K, dist, jpegs = loc.camera.K, loc.camera.dist, Blobs()
        shown = [v for v, has in zip(views, has_image, strict=True) if has and v is not None]
        for j, v in enumerate(shown):
            # A stored image is named by its SHA-256, the cache's key: read off the name, not hashed again.
            undistort.add_to(jpegs, functools.partial(images.blob, j), K, dist,
                             None if v.image_path is None else stored_sha256(v.image_path))
        rec.send_columns(f"{cam}/undistorted", indexes=index, columns=columns(
            rr.EncodedImage, per_image, blob=jpegs.array(), media_type=["image/jpeg"] * len(jpegs),
            draw_order=np.zeros(n, np.float32)))
    detected = [v.corners_px if v is not None and v.corners_px is not None else np.zeros((0, 2)) for v in views]
    reprojected = [v.corners_px + v.residuals_px if v is not None and v.corners_px is not None
                   and v.residuals_px is not None else np.zeros((0, 2)) for v in views]
    for name, points, color, radius, order in (("detected", detected, DETECTED, 2.0, 2.0),
                                                ("reprojected", reprojected, REPROJECTED, 1.5, 3.0)):
        rec.send_columns(f"{cam}/corners/{name}", indexes=index, columns=columns(
            rr.Points2D, {"positions": [len(p) for p in points]}, positions=np.concatenate(points).reshape(-1, 2),
            colors=packed(color, n), radii=np.full(n, radius, np.float32), draw_order=np.full(n, order, np.float32)))


def send_images(rec: rr.RecordingStream, base: str, loc: LocationData, stops: dict[str, int],
                undistort: UndistortCache | None) -> None:
    """Images and corners of every view, a row at every stop of the timeline (empty where the location has
    no view of it)."""
    if loc.camera is None:
        return
    by_stop = {v.stop: v for v in loc.views}
    send_view_images(rec, base, loc, [(k, by_stop.get(stop)) for stop, k in stops.items()], undistort)


def log_metrics(rec: rr.RecordingStream, loc: LocationData, stops: dict[str, int], color: NDArray[np.uint8]) -> None:
    """Per-view reprojection RMS (px) and Δy (mm) of a location as two series on `stop` (one column batch each)."""
    for name, values in (("rms_px", [(v.stop, v.rms_px) for v in loc.posed_views()]),
                         ("delta_y_mm", [(v.stop, v.delta_y_mm) for v in loc.posed_views()])):
        pairs = [(stops[s], float(x)) for s, x in values if x is not None]
        path = f"metrics/{name}/{loc.label}"
        rec.log(path, [*batches(rr.SeriesLines, colors=packed(color), names=[loc.label]),
                       *batches(rr.SeriesPoints, colors=packed(color))], static=True)
        if pairs:
            seq, val = zip(*pairs, strict=True)
            rec.send_columns(path, indexes=stop_column(seq), columns=columns(rr.Scalars, scalars=np.array(val)))


def tracker_centres(board: Board, loc: LocationData, tracker: dict[str, NDArray[np.float64]]
                    ) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]]:
    """Stops both saw, the camera-derived board centres mapped to the tracker frame T·c_cam (n, 3) mm, and the
    matching tracker points (n, 3) mm. Needs `loc.registration`."""
    assert loc.registration is not None
    t_from_c = (loc.registration.R, loc.registration.t_mm)
    stops, centres, points = [], [], []
    for v in loc.posed_views():
        if v.stop in tracker:
            r, t = compose(t_from_c, v.cam_from_board_rt)
            stops.append(v.stop)
            centres.append(r @ board.centre_board() + t)
            points.append(tracker[v.stop])
    return stops, np.array(centres).reshape(-1, 3), np.array(points).reshape(-1, 3)


def log_tracker(rec: rr.RecordingStream, session: SessionData, placement: Placement) -> None:
    """Tracker readings, and per registered location its board centres and ×ERROR_MAGNIFICATION error arrows."""
    if placement.world != "tracker" or not session.tracker:
        return
    order = {s: i for i, s in enumerate(session.stops)}
    stops = sorted(session.tracker, key=order.__getitem__)
    points = np.array([session.tracker[s] for s in stops])
    radius = 0.1 * session.board.square_mm
    rec.log("world/tracker/points", rr.Points3D(points, radii=radii(radius), colors=[TRACKER], labels=stops,
                                                show_labels=False), static=True)
    for i, loc in enumerate(session.locations):
        if loc.registration is None:
            continue
        seen, centres, p = tracker_centres(session.board, loc, session.tracker)
        if not seen:
            continue
        color = location_color(i)
        rec.log(f"world/tracker/centres/{loc.label}", rr.Points3D(centres, radii=radii(radius), colors=[color],
                                                                   labels=seen, show_labels=False), static=True)
        rec.log(f"{error_entity()}/{loc.label}", rr.Arrows3D(origins=p, vectors=ERROR_MAGNIFICATION * (centres - p),
                                                             colors=[color], radii=radii(0.3 * radius)), static=True)


def log_pattern_centric(rec: rr.RecordingStream, session: SessionData) -> None:
    """MATLAB showExtrinsics' pattern-centric view: the board fixed at `pattern`, and per location a frustum
    for every stop at board_from_cam = inv(cam_from_board), drawn as line strips (one batch per location)."""
    board = session.board
    rec.log("pattern", rr.ViewCoordinates.RDF, static=True)
    send_board_geometry(rec, board, "pattern/board", None, [True], (90, 90, 90))
    depth = 0.3 * max(board.width_mm, board.height_mm)
    for i, loc in enumerate(session.locations):
        posed = loc.posed_views()
        if loc.camera is None or not posed:
            continue
        color = location_color(i)
        r_cb, t_cb = stacked_poses(posed)
        r_bc = np.transpose(r_cb, (0, 2, 1))  # board_from_cam = inv(cam_from_board), per stop
        t_bc = -np.einsum("nij,nj->ni", r_bc, t_cb)
        corners = transform_points(r_bc, t_bc, frustum_points(loc.camera.K, *loc.camera.image_size,
                                                              depth))
        rec.log(f"pattern/{loc.label}/frustums", batches(rr.LineStrips3D, strips=corners[:, FRUSTUM_PATH],
                                                         colors=packed(color), radii=radii(0.004 * depth)), static=True)
        rec.log(f"pattern/{loc.label}/centres", batches(rr.Points3D, positions=t_bc, colors=packed(color),
                                                        radii=radii(0.02 * depth), labels=[v.stop for v in posed],
                                                        show_labels=[False]), static=True)


def log_location(rec: rr.RecordingStream, session: SessionData, placement: Placement, index: int, *,
                 undistort: UndistortCache | None, stops: dict[str, int] | None = None,
                 show_label: bool = True) -> None:
    """Everything of one location: camera (its label drawn if `show_label`), boards, current board, images and
    metrics."""
    loc = session.locations[index]
    stops = stops if stops is not None else stop_index(session)
    base = location_path(loc.label, placement)
    color = location_color(index)
    log_camera(rec, loc, base, placement.world_from_cam.get(loc.label), color, show_label=show_label)
    log_boards(rec, session.board, base, loc.views, color)
    send_current_board(rec, session.board, base, loc, stops)
    send_images(rec, base, loc, stops, undistort)
    log_metrics(rec, loc, stops, color)


def filter_path(label: str) -> str:
    """Entity root of a location's raw-vs-filtered comparison (2D, outside the 3D world)."""
    return f"filters/{label}"


def log_filter_comparison(rec: rr.RecordingStream, loc: LocationData) -> None:
    """The recommended filter's effect at one stop: the first raw burst frame beside the filtered image the
    camera running that filter would deliver (static PNGs under `filters/<label>/`), and a note naming both."""
    if loc.best_filter is None or not loc.filter_frames:
        return
    try:
        spec = spec_from_dict({"kind": loc.best_filter["kind"], **loc.best_filter.get("params", {})})
        frames = [read_image(p) for p in loc.filter_frames]
    except (InvalidInputError, OSError):
        return  # a frame gone from the store: the comparison is left out, the rest of the scene stands
    filtered = np.clip(np.rint(spec.apply(frames)), 0, 255).astype(np.uint8)
    root = filter_path(loc.label)
    for name, image in (("raw", frames[0]), ("filtered", filtered)):
        ok, png = cv2.imencode(".png", image)
        if ok:
            rec.log(f"{root}/{name}", rr.EncodedImage(contents=png.tobytes(), media_type="image/png"), static=True)
    rec.log(f"{root}/about", rr.TextDocument(
        f"{loc.label}, stop {loc.filter_stop}: raw frame 0 and {spec.name} of its first {spec.n_frames} frame(s), "
        "the filter the location's filter study recommends."), static=True)


def labelled_cameras(session: SessionData, selected: str | None) -> set[str]:
    """The locations whose label is drawn in the 3D views: every one up to `LABELLED_MAX` locations, beyond that
    only the `selected` one (the labels of 12 cameras on a rail overlap); the others name themselves on hover
    (their entity path ends in the label) and in the README."""
    labels = [loc.label for loc in session.locations]
    if len(labels) <= LABELLED_MAX:
        return set(labels)
    return {selected} if selected in labels else set()


def log_session(rec: rr.RecordingStream, session: SessionData, placement: Placement, *,
                undistort: bool = True, selected: str | None = None) -> None:
    """The whole scene of a session; undistorted images come from (and go to) the session's cache dir.
    `selected`: the location the layout shows (`blueprint.selected_location`), whose camera keeps its label
    in a crowded scene (`labelled_cameras`)."""
    stops = stop_index(session)
    cache = UndistortCache(session.cache_dir) if undistort else None
    labelled = labelled_cameras(session, selected)
    log_world(rec, session, placement)
    for i in range(len(session.locations)):
        log_location(rec, session, placement, i, undistort=cache, stops=stops,
                     show_label=session.locations[i].label in labelled)
        log_filter_comparison(rec, session.locations[i])
    log_tracker(rec, session, placement)
    log_pattern_centric(rec, session)
    log_robot(rec, session, placement)
    log_eye_in_hand(rec, session, stops)
