"""One logging function per thing in the scene. Every function takes an explicit `rr.RecordingStream`.

Entity paths mirror the frame tree (lengths mm everywhere, as in the store)::

    world                                   world frame: tracker frame, or the reference camera's frame
    world/README                            how the world frame was chosen and each camera placed
    world/locations/LOC1                    LOC1's camera frame: Transform3D world_from_cam
    world/locations/LOC1/camera             Pinhole (true K, resolution; OpenCV RDF)
    world/locations/LOC1/camera/image       the stored image per stop (EncodedImage, bytes as stored)
    world/locations/LOC1/camera/undistorted cv2.undistort of it, JPEG
    world/locations/LOC1/camera/corners/…   detected and reprojected corners, px
    world/locations/LOC1/boards/03          board frame at stop 03: Transform3D cam_from_board
    world/locations/LOC1/board              the board at the current stop (timeline `stop`)
    world/tracker/points                    tracker readings; centres/LOC1, errors_x50/LOC1 after registration
    metrics/rms_px/LOC1, metrics/dy_mm/LOC1 per-view scalars on timeline `stop`
    pattern                                 pattern-centric tree: the board frame, every camera pose around it

A location that cannot be placed in the world is logged under ``unplaced/LOC3`` (its own camera frame).
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
import rerun as rr
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage_viewer.geometry import Placement, Rigid, board_mesh, compose, invert
from vantage_viewer.reader import LocationData, SessionData, ViewData

TIMELINE = "stop"
#: Detection error arrows are drawn this many times longer than they are (mm per mm).
ERROR_MAGNIFICATION = 50
JPEG_QUALITY = 85

PALETTE = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)],
                   dtype=np.uint8)
DETECTED = (40, 220, 40)
REPROJECTED = (255, 40, 200)
TRACKER = (255, 200, 0)


def location_color(index: int) -> NDArray[np.uint8]:
    return PALETTE[index % len(PALETTE)]


def location_path(label: str, placement: Placement) -> str:
    """Root entity of a location: under world/ when placed, else unplaced/ (its own frame)."""
    return f"world/locations/{label}" if label in placement.world_from_cam else f"unplaced/{label}"


def error_entity() -> str:
    return f"world/tracker/errors_x{ERROR_MAGNIFICATION}"


def stop_index(session: SessionData) -> dict[str, int]:
    """Stop id → sequence number on the `stop` timeline (natural order of every stop id)."""
    return {s: i for i, s in enumerate(session.stops)}


def log_world(rec: rr.RecordingStream, session: SessionData, placement: Placement) -> None:
    """World axes and the README saying which frame the world is and how each camera got there."""
    # Tracker frames are z-up; an OpenCV camera frame is x right, y down, z forward (RDF).
    coords = rr.ViewCoordinates.RIGHT_HAND_Z_UP if placement.world == "tracker" else rr.ViewCoordinates.RDF
    rec.log("world", coords, static=True)
    rec.log("world/README", rr.TextDocument(readme(session, placement), media_type=rr.MediaType.MARKDOWN),
            static=True)


def readme(session: SessionData, placement: Placement) -> str:
    if placement.world == "tracker":
        frame = "the **laser-tracker frame** (some location is registered to the tracker)"
    else:
        frame = (f"the **camera frame of {placement.world_label}** (OpenCV: x right, y down, z forward); "
                 "no location has a usable tracker registration")
    lines = [f"# {session.name} (session {session.id})", "", f"World frame: {frame}. Lengths in mm.", "",
             "## Camera locations", ""]
    for loc in session.locations:
        if loc.label in placement.how:
            lines.append(f"- **{loc.label}** (d = {loc.d_mm:g} mm): {placement.how[loc.label]}")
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
    lines += ["## Timeline `stop`", "", "| index | stop id |", "|---|---|"]
    lines += [f"| {i} | {s} |" for i, s in enumerate(session.stops)]
    return "\n".join(lines) + "\n"


def _any_rigid(prefix: str, transform: Rigid) -> rr.AnyValues:
    """The exact float64 transform beside Rerun's float32 Transform3D (for tests and export)."""
    r, t = transform
    return rr.AnyValues(**{f"{prefix}_R": np.asarray(r, dtype=np.float64).ravel(),
                           f"{prefix}_t_mm": np.asarray(t, dtype=np.float64)})


def image_plane_mm(loc: LocationData) -> float:
    """Frustum depth drawn for a camera: a quarter of its median board distance (mm), 100 mm without poses."""
    z = [float(v.tvec_mm[2]) for v in loc.posed_views() if v.tvec_mm is not None]
    return 0.25 * float(np.median(z)) if z else 100.0


def camera_label(loc: LocationData) -> str:
    dy = "–" if loc.dy_mean_mm is None else f"{loc.dy_mean_mm:+.2f} mm"
    err = "–" if loc.overall_error_mm is None else f"{loc.overall_error_mm:.3f} mm"
    rms = "–" if loc.rms_px is None else f"{loc.rms_px:.3f} px"
    return f"{loc.label}  ΔY(mean) {dy}  error {err}  rms {rms}"


def log_camera(rec: rr.RecordingStream, loc: LocationData, base: str, world_from_cam: Rigid | None,
               color: NDArray[np.uint8]) -> None:
    """The location's frame (Transform3D world_from_cam when placed), its label and its pinhole frustum."""
    if world_from_cam is not None:
        r, t = world_from_cam
        rec.log(base, rr.Transform3D(translation=t, mat3x3=r), _any_rigid("world_from_cam", world_from_cam),
                static=True)
    rec.log(f"{base}/label", rr.Points3D([[0.0, 0.0, 0.0]], radii=[3.0], colors=[color], labels=[camera_label(loc)],
                                         show_labels=True), static=True)
    if loc.camera is not None:
        cam = loc.camera
        pinhole = rr.Pinhole(image_from_camera=cam.K, resolution=[cam.width, cam.height],
                             camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=image_plane_mm(loc), color=color)
        rec.log(f"{base}/camera", pinhole, static=True)


def log_board(rec: rr.RecordingStream, board: Board, path: str, view: ViewData, color: NDArray[np.uint8],
              *, show_labels: bool = False) -> None:
    """A board frame at its stored pose: checkered mesh, p1…p4 as the ΔY convention labels them, the centre."""
    cam_from_board = view.cam_from_board
    r, t = cam_from_board
    rec.log(path, rr.Transform3D(translation=t, mat3x3=r), _any_rigid("cam_from_board", cam_from_board),
            rr.AnyValues(stop_id=view.stop), static=True)
    log_board_geometry(rec, board, path, color, show_labels=show_labels, static=True)


def log_board_geometry(rec: rr.RecordingStream, board: Board, path: str, color: NDArray[np.uint8], *,
                       show_labels: bool, static: bool) -> None:
    """Mesh, outline, labelled corners and centre of a board, in its own frame (mm)."""
    mesh, outline, corners, centre = _board_archetypes(board, tuple(int(c) for c in color), show_labels)
    rec.log(f"{path}/mesh", mesh, static=static)
    rec.log(f"{path}/outline", outline, static=static)
    rec.log(f"{path}/corners", corners, static=static)
    rec.log(f"{path}/centre", centre, static=static)


@functools.lru_cache(maxsize=64)
def _board_archetypes(board: Board, color: tuple[int, ...], show_labels: bool) -> tuple[
        rr.Mesh3D, rr.LineStrips3D, rr.Points3D, rr.Points3D]:
    """The four archetypes of a board's geometry, built once per board, colour and labelling (a session
    logs the same board hundreds of times: every stop of every location, and the current board per stop)."""
    mesh = board_mesh(board)
    radius = 0.08 * board.square_mm
    return (
        rr.Mesh3D(vertex_positions=mesh.vertex_positions, triangle_indices=mesh.triangle_indices,
                  vertex_colors=mesh.vertex_colors),
        rr.LineStrips3D([mesh.outline], colors=[color], radii=[0.5 * radius]),
        rr.Points3D(board.labelled_corners_board(), radii=[radius], colors=[color],
                    labels=["p1", "p2", "p3", "p4"], show_labels=show_labels),
        rr.Points3D([board.centre_board()], radii=[1.5 * radius], colors=[color]),
    )


def log_boards(rec: rr.RecordingStream, board: Board, base: str, loc: LocationData, color: NDArray[np.uint8]) -> None:
    """Every posed view's board, each in its own entity `base/boards/<stop>` (static: all visible at once)."""
    for view in loc.posed_views():
        log_board(rec, board, f"{base}/boards/{view.stop}", view, color)


def log_current_board(rec: rr.RecordingStream, board: Board, base: str, loc: LocationData,
                      stops: dict[str, int]) -> None:
    """`base/board`: the board of the current stop, moving along the `stop` timeline (transforms in one column
    batch); at stops this location did not see, it is cleared."""
    posed = loc.posed_views()
    if not posed:
        return
    seq = np.array([stops[v.stop] for v in posed])
    rs = np.array([v.cam_from_board[0] for v in posed])
    ts = np.array([v.cam_from_board[1] for v in posed])
    rec.send_columns(f"{base}/board", indexes=[rr.TimeColumn(TIMELINE, sequence=seq)],
                     columns=rr.Transform3D.columns(translation=ts, mat3x3=rs))
    seen = {v.stop for v in posed}
    for stop, k in stops.items():
        rec.set_time(TIMELINE, sequence=k)
        if stop in seen:
            log_board_geometry(rec, board, f"{base}/board", np.array(REPROJECTED, dtype=np.uint8), show_labels=True,
                               static=False)
        else:
            rec.log(f"{base}/board", rr.Clear(recursive=True))
    rec.reset_time()


def undistorted_jpeg(contents: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> bytes:
    """The image decoded, undistorted with cv2.undistort (same K as new camera matrix) and encoded as JPEG."""
    img = cv2.imdecode(np.frombuffer(contents, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("stored image could not be decoded")
    if img.dtype != np.uint8:  # 16-bit PNG/TIFF: scale to 8 bits for JPEG
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1, int(img.max())))
    ok, buf = cv2.imencode(".jpg", cv2.undistort(img, K, dist), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("undistorted image could not be encoded as JPEG")
    return buf.tobytes()


def log_view_images(rec: rr.RecordingStream, base: str, loc: LocationData, view: ViewData, k: int, *,
                    undistort: bool = True) -> None:
    """At stop index k under the pinhole: the stored image (bytes as stored), its undistorted copy, and the
    detected and reprojected corners (reprojected = detected + stored residuals), px."""
    rec.set_time(TIMELINE, sequence=k)
    cam = f"{base}/camera"
    if view.image_path is not None and view.image_path.is_file():
        contents = view.image_path.read_bytes()
        rec.log(f"{cam}/image", rr.EncodedImage(contents=contents, media_type=view.media_type, draw_order=0.0))
        if undistort and loc.camera is not None:
            jpeg = undistorted_jpeg(contents, loc.camera.K, loc.camera.dist)
            rec.log(f"{cam}/undistorted", rr.EncodedImage(contents=jpeg, media_type="image/jpeg", draw_order=0.0))
    else:
        rec.log(f"{cam}/image", rr.Clear(recursive=False))
        rec.log(f"{cam}/undistorted", rr.Clear(recursive=False))
    if view.corners_px is not None:
        rec.log(f"{cam}/corners/detected", rr.Points2D(view.corners_px, colors=[DETECTED], radii=[2.0], draw_order=2.0))
        if view.residuals_px is not None:
            reprojected = view.corners_px + view.residuals_px
            rec.log(f"{cam}/corners/reprojected", rr.Points2D(reprojected, colors=[REPROJECTED], radii=[1.5],
                                                             draw_order=3.0))
        else:
            rec.log(f"{cam}/corners/reprojected", rr.Clear(recursive=False))
    else:
        rec.log(f"{cam}/corners", rr.Clear(recursive=True))


def log_images(rec: rr.RecordingStream, base: str, loc: LocationData, stops: dict[str, int], *,
               undistort: bool = True) -> None:
    """Images and corners of every view on the `stop` timeline; cleared at stops the location has no view of."""
    if loc.camera is None:
        return
    by_stop = {v.stop: v for v in loc.views}
    for stop, k in stops.items():
        view = by_stop.get(stop)
        if view is None:
            rec.set_time(TIMELINE, sequence=k)
            for child in ("image", "undistorted", "corners"):  # not the pinhole itself
                rec.log(f"{base}/camera/{child}", rr.Clear(recursive=True))
            continue
        log_view_images(rec, base, loc, view, k, undistort=undistort)
    rec.reset_time()


def log_metrics(rec: rr.RecordingStream, loc: LocationData, stops: dict[str, int], color: NDArray[np.uint8]) -> None:
    """Per-view reprojection RMS (px) and Δy (mm) of a location as two series on `stop` (one column batch each)."""
    for name, values in (("rms_px", [(v.stop, v.rms_px) for v in loc.posed_views()]),
                         ("dy_mm", [(v.stop, v.dy_mm) for v in loc.posed_views()])):
        pairs = [(stops[s], float(x)) for s, x in values if x is not None]
        path = f"metrics/{name}/{loc.label}"
        rec.log(path, rr.SeriesLines(colors=[color], names=[loc.label]), rr.SeriesPoints(colors=[color]),
                static=True)
        if pairs:
            seq, val = zip(*pairs, strict=True)
            rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, sequence=np.array(seq))],
                             columns=rr.Scalars.columns(scalars=np.array(val)))


def tracker_centres(board: Board, loc: LocationData, tracker: dict[str, NDArray[np.float64]]
                    ) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]]:
    """Stops both saw, the camera-derived board centres mapped to the tracker frame T·c_cam (n, 3) mm, and the
    matching tracker points (n, 3) mm. Needs `loc.registration`."""
    assert loc.registration is not None
    t_from_c = loc.registration.tracker_from_cam
    stops, centres, points = [], [], []
    for v in loc.posed_views():
        if v.stop in tracker:
            r, t = compose(t_from_c, v.cam_from_board)
            stops.append(v.stop)
            centres.append(r @ board.centre_board() + t)
            points.append(tracker[v.stop])
    return stops, np.array(centres).reshape(-1, 3), np.array(points).reshape(-1, 3)


def log_tracker(rec: rr.RecordingStream, session: SessionData, placement: Placement) -> None:
    """Tracker readings, and per registered location its board centres and ×ERROR_MAGNIFICATION error arrows."""
    if placement.world != "tracker" or not session.tracker:
        return
    stops = sorted(session.tracker, key=lambda s: session.stops.index(s))
    points = np.array([session.tracker[s] for s in stops])
    radius = 0.1 * session.board.square_mm
    rec.log("world/tracker/points", rr.Points3D(points, radii=[radius], colors=[TRACKER], labels=stops,
                                                show_labels=False), static=True)
    for i, loc in enumerate(session.locations):
        if loc.registration is None:
            continue
        seen, centres, p = tracker_centres(session.board, loc, session.tracker)
        if not seen:
            continue
        color = location_color(i)
        rec.log(f"world/tracker/centres/{loc.label}", rr.Points3D(centres, radii=[radius], colors=[color],
                                                                   labels=seen, show_labels=False), static=True)
        rec.log(f"{error_entity()}/{loc.label}", rr.Arrows3D(origins=p, vectors=ERROR_MAGNIFICATION * (centres - p),
                                                             colors=[color], radii=[0.3 * radius]), static=True)


def log_pattern_centric(rec: rr.RecordingStream, session: SessionData) -> None:
    """MATLAB showExtrinsics' pattern-centric view: the board fixed at `pattern`, a small frustum per
    (location, stop) at board_from_cam = inv(cam_from_board)."""
    board = session.board
    rec.log("pattern", rr.ViewCoordinates.RDF, static=True)
    log_board_geometry(rec, board, "pattern/board", np.array((90, 90, 90), dtype=np.uint8), show_labels=True,
                       static=True)
    size = max(board.width_mm, board.height_mm)
    for i, loc in enumerate(session.locations):
        if loc.camera is None:
            continue
        color = location_color(i)
        for v in loc.posed_views():
            r, t = invert(v.cam_from_board)
            path = f"pattern/{loc.label}/{v.stop}"
            rec.log(path, rr.Transform3D(translation=t, mat3x3=r), static=True)
            rec.log(f"{path}/camera", rr.Pinhole(image_from_camera=loc.camera.K,
                                                 resolution=[loc.camera.width, loc.camera.height],
                                                 camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3 * size,
                                                 color=color), static=True)


def log_location(rec: rr.RecordingStream, session: SessionData, placement: Placement, index: int, *,
                 undistort: bool = True, stops: dict[str, int] | None = None) -> None:
    """Everything of one location: camera, boards, current board, images and metrics."""
    loc = session.locations[index]
    stops = stops if stops is not None else stop_index(session)
    base = location_path(loc.label, placement)
    color = location_color(index)
    log_camera(rec, loc, base, placement.world_from_cam.get(loc.label), color)
    log_boards(rec, session.board, base, loc, color)
    log_current_board(rec, session.board, base, loc, stops)
    log_images(rec, base, loc, stops, undistort=undistort)
    log_metrics(rec, loc, stops, color)


def log_session(rec: rr.RecordingStream, session: SessionData, placement: Placement, *,
                undistort: bool = True) -> None:
    """The whole scene of a session."""
    stops = stop_index(session)
    log_world(rec, session, placement)
    for i in range(len(session.locations)):
        log_location(rec, session, placement, i, undistort=undistort, stops=stops)
    log_tracker(rec, session, placement)
    log_pattern_centric(rec, session)


