"""Stream an import to a running Rerun viewer as it solves each location and view.

    live = LiveStream("rerun+http://127.0.0.1:9876/proxy", session_id=12)   # `rerun` listens there
    live.log_location("LOC1", camera, is_reference=True)
    live.log_view("LOC1", view)                                              # after each solved view
    live.log_outcome("LOC2", board, result, registration)                   # or a whole location at once
    live.close()

The scene has the stored recording's layout and entity paths (`vantage_viewer.scene`) and the same
recording id, so the native viewer merges the live stream with a later `vantage view`. Every location is
logged under ``world/locations/<label>``; after each call the cameras are placed again by the stored
recording's rule (`place_locations`), and a location that cannot be placed yet sits at the world origin
until it can (the README entity says so). Streaming is best effort: an error (no viewer, a dropped
connection) is logged once as a warning and never raised into the import.

Every wait on the network is bounded by `timeout_s` (VANTAGE_RERUN_TIMEOUT_S): before the SDK connects, the
endpoint must answer an HTTP/2 handshake (`probe`) within it, since the SDK's own connection to an endpoint
that accepts and never answers cannot be closed (its disconnect, and the process's exit, wait for ever); each
flush waits at most that long. An endpoint that fails either is dropped at once, with one warning: the
stream goes on with no sink (the calls still check their arguments), so a dead or silent viewer costs at
most `timeout_s`, once.
"""

from __future__ import annotations

import functools
import logging
import re
import socket
import ssl
import threading
import time
from collections.abc import Callable
from typing import Any, ParamSpec, TypeVar
from urllib.parse import urlsplit

import numpy as np
import rerun as rr

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.location_analysis import LocationAnalysis
from vantage.core.registration import Registration
from vantage.core.result import LocationResult
from vantage_viewer.blueprint import blueprint
from vantage_viewer.boards import TIMELINE, log_boards, send_board_geometry, send_board_poses
from vantage_viewer.geometry import Placement, place_locations
from vantage_viewer.palette import location_color
from vantage_viewer.reader import LocationData, SessionData, ViewData
from vantage_viewer.recording import APPLICATION_ID, recording_id
from vantage_viewer.scene import log_camera, log_world, send_view_images

log = logging.getLogger(__name__)
P = ParamSpec("P")
T = TypeVar("T")


def _best_effort(method: Callable[P, T]) -> Callable[P, T | None]:
    @functools.wraps(method)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> T | None:
        self = args[0]
        try:
            if isinstance(self, LiveStream) and method.__name__ != "close":
                self._open()
            return method(*args, **kwargs)
        except Exception as exc:  # the import must not fail because the viewer is gone
            if isinstance(self, LiveStream) and not self._warned:
                log.warning("live Rerun stream: %s failed (%s); the import goes on without it", method.__name__, exc)
                self._warned = True
            return None
    return wrapper


#: The client's connection preface of HTTP/2 (RFC 9113 §3.4) and an empty SETTINGS frame.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def probe(url: str, timeout_s: float) -> None:
    """Check within `timeout_s` seconds (in all) that a gRPC server answers at `url` (rerun+http://host:port/…,
    rerun+https://…, rerun://…): it must answer the HTTP/2 connection preface with its SETTINGS frame.
    Raises OSError (or TimeoutError) saying what failed."""
    parts = urlsplit(url)
    tls = parts.scheme != "rerun+http"
    host, port = parts.hostname, parts.port or (443 if tls else 9876)
    if not host:
        raise OSError(f"{url!r} names no host")
    deadline = time.monotonic() + timeout_s

    def left() -> float:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError(f"{url} did not answer within {timeout_s:g} s")
        return remaining

    sock: socket.socket = socket.create_connection((host, port), timeout=left())
    try:
        if tls:
            context = ssl.create_default_context()
            context.set_alpn_protocols(["h2"])
            sock.settimeout(left())
            sock = context.wrap_socket(sock, server_hostname=host)
        sock.settimeout(left())
        sock.sendall(_H2_PREFACE)
        head = b""
        while len(head) < 9:
            sock.settimeout(left())
            try:
                chunk = sock.recv(9 - len(head))
            except TimeoutError:
                raise TimeoutError(f"{url} accepted the connection but did not answer within {timeout_s:g} s") \
                    from None
            if not chunk:
                raise OSError(f"{url} closed the connection without an HTTP/2 answer")
            head += chunk
        if head[3] != 0x04:  # frame type SETTINGS
            raise OSError(f"{url} answered, but not as an HTTP/2 (gRPC) server")
    finally:
        sock.close()


class _NoSink:
    """Stands in for the recording stream once the endpoint is dropped: every call does nothing."""

    def __getattr__(self, name: str) -> Callable[..., None]:
        return lambda *args, **kwargs: None


class LiveStream:
    """A recording stream connected over gRPC to a Rerun viewer (or any `rerun` listening at `url`).

    `timeout_s` bounds the handshake before connecting and each flush (seconds); the connection is made on
    the first call (in the job's thread, not the request's)."""

    #: Set once a call failed and was logged: later failures of the same stream stay quiet.
    _warned: bool = False

    def __init__(self, url: str, *, session_id: int | None = None, name: str = "import in progress",
                 board: Board | None = None, timeout_s: float = 2.0, flush_timeout_s: float | None = None) -> None:
        self.url = url
        self.session = SessionData(id=session_id or 0, name=name, board=board or Board(2, 2, 1.0), locations=[])
        self._board_known = board is not None
        self.timeout_s = timeout_s
        self.flush_timeout_s = timeout_s if flush_timeout_s is None else flush_timeout_s
        self._sequence: dict[str, int] = {}
        self._placement_key: tuple[object, ...] | None = None
        self._recording_id = recording_id(session_id) if session_id else None
        self.rec: Any = None
        #: Why the endpoint was dropped (None: connected, or not tried yet).
        self.dropped: str | None = None

    def _open(self) -> None:
        """Connect on first use, once the endpoint has answered the handshake; else drop it (one warning)."""
        if self.rec is not None:
            return
        try:
            probe(self.url, self.timeout_s)
        except OSError as exc:
            self._drop(str(exc) or type(exc).__name__)
            return
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=self._recording_id)
        self.rec.connect_grpc(self.url)

    def _drop(self, reason: str) -> None:
        if self.dropped is None:
            log.warning("live Rerun stream to %s dropped: %s; the import goes on without it", self.url, reason)
        self.dropped = reason
        rec, self.rec = self.rec, _NoSink()
        if isinstance(rec, rr.RecordingStream):
            _disconnect_within(rec, self.timeout_s)

    # -- what the import calls ------------------------------------------------------------------------------

    @_best_effort
    def log_location(self, label: str, camera: CameraModel | None, *, d_mm: float = 0.0,
                     is_reference: bool | None = None, registration: Registration | None = None,
                     board: Board | None = None) -> None:
        """A location's camera (intrinsics, optional tracker registration: a degenerate one does not place the
        camera); the first one is the reference unless `is_reference` says otherwise."""
        if board is not None:
            self._set_board(board)
        ref = is_reference if is_reference is not None else not self.session.locations
        self._set_analysis(label, None if camera is None else LocationAnalysis(
            result=LocationResult(label=label, image_size=camera.image_size, model=camera, source="images",
                                  views=(), delta_y_sum_mm=0.0, delta_y_mean_mm=0.0, n_views=0),
            registration=registration), d_mm=d_mm, is_reference=ref)
        self._replace()

    def _set_analysis(self, label: str, analysis: LocationAnalysis | None, *, d_mm: float | None = None,
                      is_reference: bool | None = None) -> None:
        """Add the location or give it `analysis` (and d mm, the reference flag where given); its views stay."""
        loc = self._location(label)
        if loc is None:
            loc = LocationData(label=label, d_mm=d_mm or 0.0, is_reference=bool(is_reference), analysis=analysis)
            self.session.locations.append(loc)
            return
        loc.analysis = analysis
        if d_mm is not None:
            loc.d_mm = d_mm
        if is_reference is not None:
            loc.is_reference = is_reference

    @_best_effort
    def log_view(self, label: str, view: ViewData) -> None:
        """One solved view of a logged location: its board at the pose, its corners (and image if it has a path)
        and its scalars, at the view's place on the `stop` timeline."""
        loc = self._location(label)
        if loc is None:
            raise ValueError(f"log_location({label!r}, …) must come before its views")
        loc.views = [v for v in loc.views if v.stop != view.stop] + [view]
        base = f"world/locations/{label}"
        color = location_color(self.session.locations.index(loc))
        k = self._stop_sequence(view.stop)
        if view.posed:
            log_boards(self.rec, self.session.board, base, loc.views, color)  # the location's batch, so far
            send_board_poses(self.rec, f"{base}/board", [k], [view])
            send_board_geometry(self.rec, self.session.board, f"{base}/board", [k], [True], color)
            self.rec.set_time(TIMELINE, sequence=k)
            for name, value in (("rms_px", view.rms_px), ("delta_y_mm", view.delta_y_mm)):
                if value is not None:
                    self.rec.log(f"metrics/{name}/{label}", rr.Scalars(float(value)))
            self.rec.reset_time()
        if loc.camera is not None:
            send_view_images(self.rec, base, loc, [(k, view)], undistort=None)
        if len(self.session.locations) > 1 and view.posed:
            self._replace()

    @_best_effort
    def log_outcome(self, label: str, board: Board, result: LocationResult,
                    registration: Registration | None = None) -> None:
        """A whole analysed location: its result (camera model, views, ΔY) and its tracker registration, if
        any (a degenerate one is not used to place the camera)."""
        self._set_board(board)
        if self._location(label) is None:
            self.log_location(label, result.model, registration=registration)
        self._set_analysis(label, LocationAnalysis(result=result, registration=registration))
        for v in result.views:
            self.log_view(label, ViewData.of(v))
        self._replace()
        self.flush()

    @_best_effort
    def flush(self) -> None:
        """Wait at most `flush_timeout_s` for what was logged to be sent; a timeout drops the endpoint."""
        try:
            self.rec.flush(timeout_sec=self.flush_timeout_s)
        except Exception as exc:  # the SDK's "Flush timed out": the viewer went away
            self._drop(f"a flush did not finish within {self.flush_timeout_s:g} s ({exc})")

    @_best_effort
    def close(self) -> None:
        """Flush and disconnect, each bounded by the timeouts (nothing to do if nothing was sent)."""
        if self.rec is None:
            self.rec = _NoSink()
            return
        self.flush()
        rec, self.rec = self.rec, _NoSink()
        if isinstance(rec, rr.RecordingStream):
            _disconnect_within(rec, self.timeout_s)

    def __enter__(self) -> LiveStream:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- internals -----------------------------------------------------------------------------------------

    def _location(self, label: str) -> LocationData | None:
        return next((loc for loc in self.session.locations if loc.label == label), None)

    def _set_board(self, board: Board) -> None:
        if not self._board_known or board != self.session.board:
            self.session.board = board
            self._board_known = True

    def _stop_sequence(self, stop: str) -> int:
        """Numeric stop ids are their own sequence number; others are numbered in order of arrival."""
        if stop not in self._sequence:
            self._sequence[stop] = int(stop) if re.fullmatch(r"\d{1,9}", stop) else 10**9 + len(self._sequence)
        return self._sequence[stop]

    def _replace(self) -> None:
        """Place every camera again; re-log the world, README, layout and every location's frame."""
        placement = place_locations(self.session.locations)
        key = _placement_key(self.session, placement)
        first = self._placement_key is None
        if key != self._placement_key:
            log_world(self.rec, self.session, placement, dict(self._sequence))
            for i, loc in enumerate(self.session.locations):
                world_from_cam = placement.world_from_cam.get(loc.label, (np.eye(3), np.zeros(3)))
                log_camera(self.rec, loc, f"world/locations/{loc.label}", world_from_cam, location_color(i))
            self.rec.send_blueprint(_live_blueprint(self.session, placement), make_active=first, make_default=True)
            self._placement_key = key


def _disconnect_within(rec: rr.RecordingStream, timeout_s: float) -> None:
    """Disconnect `rec` on a daemon thread, waiting at most `timeout_s` seconds (the SDK's disconnect can wait
    for ever on an endpoint that stopped answering)."""
    done = threading.Thread(target=rec.disconnect, name="vantage-rerun-disconnect", daemon=True)
    done.start()
    done.join(timeout_s)
    if done.is_alive():
        log.warning("live Rerun stream: the disconnect did not finish within %g s; left to finish alone", timeout_s)


def _placement_key(session: SessionData, placement: Placement) -> tuple[object, ...]:
    """What the re-logged entities depend on, comparable (numpy arrays are not)."""
    frames = tuple((lb, r.tobytes(), t.tobytes()) for lb, (r, t) in sorted(placement.world_from_cam.items()))
    locations = tuple((loc.label, loc.camera is not None, loc.delta_y_mean_mm, loc.overall_error_mm)
                      for loc in session.locations)
    return placement.world, placement.world_label, frames, locations, tuple(session.stops)


def _live_blueprint(session: SessionData, placement: Placement) -> Any:
    # The live tree keeps unplaced locations under world/, so name them as placed for the layout.
    shown = Placement(placement.world, placement.world_label,
                      {loc.label: placement.world_from_cam.get(loc.label, (np.eye(3), np.zeros(3)))
                       for loc in session.locations}, placement.how, placement.unplaced)
    return blueprint(session, shown)
