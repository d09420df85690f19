"""Stored sessions with known geometry, inserted row by row (no import pipeline needed).

`make_synthetic_session` builds a tracker (world) frame with z up, a board carried to a few robot stops on
a non-collinear path, and cameras on a rail 1 m away looking at the path. Poses are exact; detected
corners carry seeded pixel noise and tracker readings seeded mm noise. Images are rendered with
cv2.warpPerspective from the true pose and stored through `ImageStore` like an import does.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session, sessionmaker

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.result import LocationResult, ViewResult
from vantage.core.rotation import matrix_from_rvec, rvec_from_matrix, zyx_from_matrix
from vantage.services import handeye as handeye_svc
from vantage.services.analysis import with_displacement
from vantage.store.files import ImageStore
from vantage.store.models import (
    BoardSpec,
    Camera,
    CameraLocation,
    EdgePairing,
    Registration,
    RobotPose,
    TrackerReading,
)
from vantage.store.models import Image as ImageRow
from vantage.store.models import Session as SessionRow
from vantage.store.results import poses, put_location_result

Rigid = tuple[NDArray[np.float64], NDArray[np.float64]]

BOARD = Board(cols=9, rows=6, square_mm=25.0)
WIDTH, HEIGHT = 640, 480
K = np.array([[800.0, 0.0, 319.5], [0.0, 800.0, 239.5], [0.0, 0.0, 1.0]])
DIST = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
CORNER_NOISE_PX = 0.1
TRACKER_NOISE_MM = 0.05
#: Camera centres in the tracker frame (mm) and the point they look at.
CAMERA_CENTRES = {"LOC1": (0.0, 0.0, 400.0), "LOC2": (300.0, 0.0, 450.0), "LOC3": (-300.0, 0.0, 350.0)}
LOOK_AT = np.array([0.0, 1000.0, 200.0])
#: Stops each location saw: LOC3 shares none with the others (so it cannot be placed without a registration).
STOPS = {"LOC1": ["01", "02", "03", "04", "05", "06"], "LOC2": ["02", "03", "04", "05", "06", "07"],
         "LOC3": ["08", "09", "10"]}


def add_robot_poses(session: SessionRow, base_from_flange: dict[str, NDArray[np.float64]]) -> None:
    """Store a robot pose (axis-angle, rad; position mm) per stop: `base_from_flange` maps stop → 4×4 (mm)."""
    session.robot_rotation = "axis_angle_rad"
    for stop, T in base_from_flange.items():
        rvec = cv2.Rodrigues(T[:3, :3])[0].ravel().tolist()
        session.robot_poses.append(RobotPose(stop_id=stop, x_mm=float(T[0, 3]), y_mm=float(T[1, 3]),
                                             z_mm=float(T[2, 3]), rvec=rvec))


def solve_stored_handeye(location: CameraLocation, board: Board, model: CameraModel) -> None:
    """Solve the hand-eye calibration of a stored `location` from its stored views (camera frame, mm) and its
    session's robot poses and tracker readings under `model` (px), and write it into the location's rows, as a
    session seeded by these factories would have it after an import."""
    session = location.session
    tracker = {t.stop_id: np.array([t.x_mm, t.y_mm, t.z_mm]) for t in session.tracker_readings}
    std = location.calibration.std if location.calibration is not None else None
    robot = handeye_svc.robot_of(session)
    # the stored poses are in mm already; a pose file's units note (how they were read) stays with the result
    before = location.hand_eye.result.get("pose_units") if location.hand_eye is not None else None
    robot.units_note = before.get("note") if isinstance(before, dict) else None
    # stored as read: a detected unit the motions rescaled at import is rescaled the same way again
    robot.units_declared = not (isinstance(before, dict) and before.get("rescaled_by", 1.0) != 1.0)
    handeye_svc.apply(location, handeye_svc.solve(board, model, handeye_svc.views_of_location(location), robot,
                                                  tracker, std))


def flanges_seeing(truth: SyntheticSession, flange_from_board: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """stop → base_from_flange (4×4, mm) of a robot holding the board at `flange_from_board` (4×4, mm), the
    synthetic world frame taken as the robot base."""
    out = {}
    for stop in sorted(truth.world_from_board):
        W = np.eye(4)
        W[:3, :3], W[:3, 3] = truth.world_from_board[stop]
        out[stop] = W @ np.linalg.inv(flange_from_board)
    return out


def _rot(axis: Sequence[float], angle: float) -> NDArray[np.float64]:
    a = np.asarray(axis, dtype=np.float64)
    return matrix_from_rvec(a / np.linalg.norm(a) * angle)


def look_at(centre: Sequence[float], target: NDArray[np.float64]) -> Rigid:
    """world_from_cam of an OpenCV camera (x right, y down, z forward) at `centre` looking at `target`, z up."""
    z = target - np.asarray(centre)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z]), np.asarray(centre, dtype=np.float64)


def world_from_board(k: int, board: Board = BOARD) -> Rigid:
    """Board pose at stop k (tracker frame): centre on a curved path, facing the rail, tilted a little."""
    centre = np.array([-250.0 + 90.0 * k, 1000.0 + 60.0 * np.sin(k), 200.0 + 50.0 * np.cos(1.3 * k)])
    facing = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # board x right, y down, z away
    r = facing @ _rot([0.3, 1.0, 0.2], 0.15 * np.sin(0.9 * k + 0.4)) @ _rot([1.0, 0.0, 0.3], 0.1 * np.cos(k))
    return r, centre - r @ board.centre_board()


def render_board(board: Board, cam_from_board: Rigid, px_per_mm: float = 4.0) -> NDArray[np.uint8]:
    """A grey image (HEIGHT, WIDTH) of the printed board at the pose, by warping a flat texture through K."""
    s, margin = board.square_mm, board.square_mm
    x0 = y0 = -s - margin
    w_mm, h_mm = (board.cols + 1) * s + 2 * margin, (board.rows + 1) * s + 2 * margin
    tex = np.full((int(h_mm * px_per_mm), int(w_mm * px_per_mm)), 255, np.uint8)
    for j in range(-1, board.rows):
        for i in range(-1, board.cols):
            if (i + j) % 2 == 0:
                u0, v0 = int(round((i * s - x0) * px_per_mm)), int(round((j * s - y0) * px_per_mm))
                tex[v0:v0 + int(s * px_per_mm), u0:u0 + int(s * px_per_mm)] = 20
    r, t = cam_from_board
    board_from_tex = np.array([[1 / px_per_mm, 0, x0 + 0.5 / px_per_mm], [0, 1 / px_per_mm, y0 + 0.5 / px_per_mm],
                               [0, 0, 1]])
    img_from_board = K @ np.column_stack([r[:, 0], r[:, 1], t])
    return cv2.warpPerspective(tex, img_from_board @ board_from_tex, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR,
                               borderValue=128)


#: The encoded image of BOARD at each exact pose, by (extension, r, t): a view's image depends on nothing else,
#: and the sessions' true poses repeat (constant cameras and path), so each is rendered and encoded once per
#: process (≈ 3 ms a view, 15 views a session) and every session stores the bytes it would have rendered.
_ENCODED: dict[tuple[str, bytes, bytes], bytes] = {}


def _encoded_view(ext: str, r: NDArray[np.float64], t: NDArray[np.float64]) -> bytes:
    """The PNG/JPEG (`ext`) bytes of BOARD seen at cam_from_board = (r, t), t in mm (OpenCV camera frame)."""
    key = (ext, r.tobytes(), t.tobytes())
    if key not in _ENCODED:
        ok, buf = cv2.imencode(ext, render_board(BOARD, (r, t)))
        assert ok
        _ENCODED[key] = buf.tobytes()
    return _ENCODED[key]


@dataclass
class SyntheticSession:
    session_id: int
    board: Board
    world_from_cam: dict[str, Rigid]
    world_from_board: dict[str, Rigid]
    cam_from_board: dict[tuple[str, str], Rigid]
    tracker_mm: dict[str, NDArray[np.float64]]
    registered: tuple[str, ...]
    image_paths: dict[tuple[str, str], Path] = field(default_factory=dict)

    def all_stops(self) -> list[str]:
        return sorted({s for stops in STOPS.values() for s in stops} | set(self.tracker_mm))


def make_synthetic_session(factory: sessionmaker[Session], data_dir: Path, *, register: Sequence[str] = ("LOC1",),
                           locations: Sequence[str] = ("LOC1", "LOC2", "LOC3"), seed: int = 7,
                           name: str = "synthetic rail") -> SyntheticSession:
    """Insert a ready session; LOC1 is the reference. Locations in `register` get their true tracker_from_cam."""
    rng = np.random.default_rng(seed)
    board = BOARD
    store = ImageStore(data_dir)
    stops_all = sorted({s for lb in locations for s in STOPS[lb]})
    world_from_board_all = {s: world_from_board(int(s), board) for s in stops_all}
    tracker = {s: world_from_board_all[s][0] @ board.centre_board() + world_from_board_all[s][1]
               + rng.normal(0, TRACKER_NOISE_MM, 3) for s in stops_all if int(s) <= 7}
    truth = SyntheticSession(0, board, {}, world_from_board_all, {}, tracker, tuple(register))
    scratch = Path(tempfile.mkdtemp(dir=data_dir.parent if data_dir.parent.exists() else None))
    with factory() as db, db.begin():
        session = SessionRow(
            name=name, board_spec=BoardSpec(name="9x6", cols=board.cols, rows=board.rows, square_mm=board.square_mm,
                                            pairing=EdgePairing.X_EDGES),
            camera=Camera(name="synthetic 640x480", width_px=WIDTH, height_px=HEIGHT),
        )
        db.add(session)
        for stop, p in tracker.items():
            session.tracker_readings.append(TrackerReading(stop_id=stop, x_mm=p[0], y_mm=p[1], z_mm=p[2]))
        for i, label in enumerate(locations):
            w_from_c = look_at(CAMERA_CENTRES[label], LOOK_AT)
            truth.world_from_cam[label] = w_from_c
            loc = CameraLocation(label=label, d_mm=300.0 * i, is_reference=(i == 0))
            session.locations.append(loc)
            views: list[ViewResult] = []
            images: dict[str, ImageRow] = {}
            for stop in STOPS[label]:
                r_wc, t_wc = w_from_c
                r_wb, t_wb = world_from_board_all[stop]
                r = r_wc.T @ r_wb
                t = r_wc.T @ (t_wb - t_wc)
                truth.cam_from_board[(label, stop)] = (r, t)
                rvec = rvec_from_matrix(r)
                projected = cv2.projectPoints(board.object_points(), rvec, t, K, DIST)[0].reshape(-1, 2)
                detected = projected + rng.normal(0, CORNER_NOISE_PX, projected.shape)
                residuals = projected - detected
                rms = float(np.sqrt(np.mean(np.sum(residuals**2, axis=1))))
                views.append(ViewResult(stop=stop, corners_px=detected, rvec=rvec, tvec_mm=t, rms_px=rms,
                                        residuals_px=residuals))
                ext = ".png" if label != "LOC2" else ".jpg"
                tmp = scratch / f"{label}-{stop}{ext}"
                tmp.write_bytes(_encoded_view(ext, r, t))
                info = store.put(tmp)
                truth.image_paths[(label, stop)] = store.absolute(info.rel_path)
                images[stop] = db.query(ImageRow).filter_by(sha256=info.sha256).one_or_none() or ImageRow(
                    sha256=info.sha256, size_bytes=info.size_bytes, path=info.rel_path, media_type=info.media_type,
                    width=WIDTH, height=HEIGHT)
            rms_all = float(np.sqrt(np.mean(np.square([v.rms_px for v in views]))))
            model = CameraModel(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], dist=DIST, dist_model="k1k2p1p2k3",
                                image_size=(WIDTH, HEIGHT), rms_px=rms_all, views=poses(views))
            # ΔY (per view and of the location) by the analysis' own function from the exact poses
            put_location_result(loc, with_displacement(board, LocationResult(
                label=label, image_size=(WIDTH, HEIGHT), model=model, source="images", views=tuple(views),
                delta_y_sum_mm=0.0, delta_y_mean_mm=0.0, n_views=0)))
            for row in loc.views:
                row.image = images[row.stop_id]
            if label in register:
                loc.registrations.append(_registration(board, w_from_c, truth, label))
                loc.overall_error_mm = loc.registrations[0].overall_mm
        db.flush()
        truth.session_id = session.id
    for f in scratch.iterdir():
        f.unlink()
    scratch.rmdir()
    return truth


def _registration(board: Board, tracker_from_cam: Rigid, truth: SyntheticSession, label: str) -> Registration:
    r, t = tracker_from_cam
    per_stop, errors = [], []
    for stop in STOPS[label]:
        if stop not in truth.tracker_mm:
            continue
        rb, tb = truth.cam_from_board[(label, stop)]
        e = r @ (rb @ board.centre_board() + tb) + t - truth.tracker_mm[stop]
        errors.append(e)
        per_stop.append({"stop": stop, "ex_mm": float(e[0]), "ey_mm": float(e[1]), "ez_mm": float(e[2]),
                         "norm_mm": float(np.linalg.norm(e)), "loo_mm": None})
    err = np.array(errors)
    norms = np.linalg.norm(err, axis=1)
    a, b, g = zyx_from_matrix(r)
    return Registration(
        n_frames=1, method="svd", alpha_rad=a, beta_rad=b, gamma_rad=g, x_mm=float(t[0]), y_mm=float(t[1]),
        z_mm=float(t[2]), ex_mm=float(np.mean(np.abs(err[:, 0]))), ey_mm=float(np.mean(np.abs(err[:, 1]))),
        ez_mm=float(np.mean(np.abs(err[:, 2]))), overall_mm=float(norms.mean()),
        rms_mm=float(np.sqrt(np.mean(norms**2))), max_mm=float(norms.max()), degenerate=False,
        singular_values=[], per_stop=per_stop,
    )
