"""Inputs the benchmarks build: simulated sessions, a placements store of 10 000 sessions, a stored
session for the Rerun recording (adapted from tests/factories.py), scratch data dirs.
"""

from __future__ import annotations

import gc
import json
import random
import shutil
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from vantage.settings import Settings


def data_dir(root: Path, name: str, workers: int = 2) -> Settings:
    """Settings for a fresh, migrated data dir `root/name-XXXX`, with the migration's garbage collected.

    A migration leaves ≈ 22 000 objects in reference cycles (Alembic's and SQLAlchemy's schema objects, for the
    demo's schema); left to the collector they bring a full collection (≈ 0.1 s over the process's objects) into
    whatever the caller times next. A server migrates once at start; a benchmark that migrates before every round
    collects them here, untimed, so its timed jobs pay only for their own garbage."""
    from vantage.store import migrate

    d = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=root))
    s = Settings(data_dir=d, workers=workers)
    s.ensure_data_dir()
    migrate.upgrade(s.resolved_database_url)
    gc.collect()
    return s


def simulated(root: Path, name: str, *, locations: int, stops: int, burst: int | None = None,
              image_size: tuple[int, int] | None = None, path: str = "pickplace", partial: float = 0.0,
              seed: int = 4) -> tuple[Path, Path]:
    """(folder, zip) of a simulated session under `root` (rendered once; reused if present)."""
    from vantage.core.simulate import Scenario, simulate_session, with_overrides
    from vantage.core.simulate.scenario import scenario_from_dict

    folder = root / name
    zip_path = folder.with_name(folder.name + ".zip")
    if zip_path.exists():
        return folder, zip_path
    shutil.rmtree(folder, ignore_errors=True)
    scenario = with_overrides(Scenario(), locations=locations, stops=stops, burst=burst, path=path,
                              image_size=image_size)
    if partial:
        d = scenario.to_dict()
        d["render"]["partial_fraction"] = partial
        scenario = scenario_from_dict(d)
    simulate_session(scenario, folder, seed, zip_output=True)
    return folder, zip_path


def partial_stops(folder: Path) -> dict[str, set[str]]:
    """Location label → stop ids rendered partly out of frame (from ground_truth.json)."""
    gt = json.loads((folder / "ground_truth.json").read_text())
    return {loc["label"]: {v["stop"] for v in loc["views"] if v["partial"]} for loc in gt["locations"]}


# --- the placements store -------------------------------------------------------------------------------------


def bulk_placements(settings: Settings, sessions: int, locations: int = 6, seed: int = 9) -> None:
    """Insert `sessions` ready sessions × `locations` locations with SQLAlchemy Core `insert()`.

    Each session has its own camera and board rows (as an import makes them): 30 camera models, 3 boards,
    created over the last 365 days, errors log-normal around 0.5 mm, ΔY (mean) uniform in ±3 mm.
    """
    from sqlalchemy import insert

    from vantage.store.db import make_engine
    from vantage.store.models import BoardSpec, Camera, CameraLocation, EdgePairing, SessionStatus
    from vantage.store.models import Session as SessionRow

    rng = random.Random(seed)
    now = datetime(2026, 12, 1, tzinfo=UTC)
    boards = [(11, 8, 15.0), (9, 6, 25.0), (7, 5, 30.0)]
    cams, bds, sess, locs = [], [], [], []
    for i in range(1, sessions + 1):
        cols, rows, sq = boards[i % 3]
        cams.append({"id": i, "name": f"cam-{i % 30:02d} 1.23 MP", "width_px": 1280, "height_px": 960})
        bds.append({"id": i, "name": f"{cols}x{rows}", "cols": cols, "rows": rows, "square_mm": sq,
                    "pairing": EdgePairing.X_EDGES, "use_outline": False})
        sess.append({"id": i, "name": f"run {i:05d}", "notes": "bench", "created_at":
                     now - timedelta(seconds=rng.uniform(0, 365 * 86400)), "is_demo": False,
                     "status": SessionStatus.READY, "analysis": {}, "board_spec_id": i, "camera_id": i})
        for k in range(locations):
            dy = rng.uniform(-3.0, 3.0)
            locs.append({"session_id": i, "label": f"LOC{k + 1}", "d_mm": 266.0 * k, "is_reference": k == 0,
                         "board_cols": cols, "board_rows": rows, "board_square_mm": sq,  # as the store copies it
                         "delta_y_mean_mm": dy, "delta_y_sum_mm": 8 * dy, "n_views": 8,
                         "overall_error_mm": rng.lognormvariate(np.log(0.5), 0.6), "rms_px": rng.uniform(0.05, 0.4)})
    engine = make_engine(settings.resolved_database_url)
    try:
        with engine.begin() as conn:
            conn.execute(insert(Camera.__table__), cams)
            conn.execute(insert(BoardSpec.__table__), bds)
            conn.execute(insert(SessionRow.__table__), sess)
            conn.execute(insert(CameraLocation.__table__), locs)
    finally:
        engine.dispose()


# --- a stored session for the Rerun recording -----------------------------------------------------------------


def stored_session(settings: Settings, n_locations: int, n_views: int, *, width: int = 320,
                   height: int = 240, seed: int = 7) -> int:
    """Insert a ready session of `n_locations` × `n_views` posed views with small PNG images; LOC1 registered.

    Geometry as tests/factories.py: tracker frame z up, cameras on a rail 1 m from a curved board path.
    """
    import cv2

    from vantage.core.board import Board
    from vantage.core.camera_model import CameraModel
    from vantage.core.result import LocationResult, ViewResult
    from vantage.core.rotation import matrix_from_rvec, rvec_from_matrix
    from vantage.core.simulate.geometry import look_at
    from vantage.services.analysis import register_location, with_displacement
    from vantage.store.db import make_engine, make_session_factory
    from vantage.store.files import ImageStore
    from vantage.store.models import (
        BoardSpec,
        Camera,
        CameraLocation,
        EdgePairing,
        TrackerReading,
    )
    from vantage.store.models import Image as ImageRow
    from vantage.store.models import Session as SessionRow
    from vantage.store.results import apply_registration, poses, put_location_result

    rng = np.random.default_rng(seed)
    board = Board(cols=9, rows=6, square_mm=25.0)
    f = 800.0 * width / 640
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    dist = np.array([-0.05, 0.01, 0.0, 0.0, 0.0])
    target = np.array([0.0, 1000.0, 200.0])
    facing = np.column_stack([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    stops = [f"{k + 1:02d}" for k in range(n_views)]
    w_from_b = {}
    for k, s in enumerate(stops):
        centre = np.array([-200.0 + 400.0 * k / max(n_views - 1, 1), 1000.0 + 60 * np.sin(k),
                           200 + 50 * np.cos(1.3 * k)])
        r = facing @ matrix_from_rvec(np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
                                      * 0.15 * np.sin(0.9 * k + 0.4))
        w_from_b[s] = (r, centre - r @ board.centre_board())
    tracker = {s: w_from_b[s][0] @ board.centre_board() + w_from_b[s][1] + rng.normal(0, 0.05, 3) for s in stops}
    store = ImageStore(settings.data_dir)
    scratch = Path(tempfile.mkdtemp(dir=settings.data_dir))
    # texture of the board, warped per view
    px_mm, s_mm = 2.0, board.square_mm
    x0 = -2 * s_mm
    w_mm, h_mm = (board.cols + 1) * s_mm + 2 * s_mm, (board.rows + 1) * s_mm + 2 * s_mm
    tex = np.full((int(h_mm * px_mm), int(w_mm * px_mm)), 255, np.uint8)
    for j in range(-1, board.rows):
        for i in range(-1, board.cols):
            if (i + j) % 2 == 0:
                u0, v0 = int(round((i * s_mm - x0) * px_mm)), int(round((j * s_mm - x0) * px_mm))
                tex[v0:v0 + int(s_mm * px_mm), u0:u0 + int(s_mm * px_mm)] = 20
    board_from_tex = np.array([[1 / px_mm, 0, x0], [0, 1 / px_mm, x0], [0, 0, 1]])
    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    try:
        with factory() as db, db.begin():
            session = SessionRow(name="bench recording", board_spec=BoardSpec(
                name="9x6", cols=9, rows=6, square_mm=25.0, pairing=EdgePairing.X_EDGES),
                camera=Camera(name=f"bench {width}x{height}", width_px=width, height_px=height))
            db.add(session)
            for s, p in tracker.items():
                session.tracker_readings.append(TrackerReading(stop_id=s, x_mm=p[0], y_mm=p[1], z_mm=p[2]))
            for li in range(n_locations):
                label = f"LOC{li + 1}"
                centre = np.array([-950.0 + 1900.0 * li / max(n_locations - 1, 1), 0.0, 400.0])
                world_from_cam = look_at(centre, target)
                r_wc, t_wc = world_from_cam[:3, :3], world_from_cam[:3, 3]
                loc = CameraLocation(label=label, d_mm=100.0 * li, is_reference=li == 0)
                session.locations.append(loc)
                views, images = [], {}
                for s in stops:
                    r_wb, t_wb = w_from_b[s]
                    r, t = r_wc.T @ r_wb, r_wc.T @ (t_wb - t_wc)
                    rvec = rvec_from_matrix(r)
                    proj = cv2.projectPoints(board.object_points(), rvec, t, K, dist)[0].reshape(-1, 2)
                    det = proj + rng.normal(0, 0.1, proj.shape)
                    views.append(ViewResult(stop=s, corners_px=det, rvec=rvec, tvec_mm=t, rms_px=0.1,
                                            residuals_px=proj - det))
                    img = cv2.warpPerspective(tex, K @ np.column_stack([r[:, 0], r[:, 1], t]) @ board_from_tex,
                                              (width, height), borderValue=128)
                    tmp = scratch / f"{label}-{s}.png"
                    cv2.imwrite(str(tmp), img)
                    info = store.put(tmp)
                    images[s] = ImageRow(sha256=info.sha256, size_bytes=info.size_bytes, path=info.rel_path,
                                         media_type=info.media_type, width=width, height=height)
                model = CameraModel(fx=f, fy=f, cx=K[0, 2], cy=K[1, 2], dist=dist, dist_model="k1k2p1p2k3",
                                    image_size=(width, height), rms_px=0.1, views=poses(views))
                result = with_displacement(board, LocationResult(
                    label=label, image_size=(width, height), model=model, source="images", views=tuple(views),
                    delta_y_sum_mm=0.0, delta_y_mean_mm=0.0, n_views=0))
                put_location_result(loc, result)
                for row in loc.views:
                    row.image = images[row.stop_id]
                if li == 0:  # registered to the (noisy) tracker readings as an import does
                    apply_registration(loc, register_location(board, result, tracker))
            db.flush()
            sid = session.id
    finally:
        engine.dispose()
        shutil.rmtree(scratch, ignore_errors=True)
    return sid


def timed_import(settings: Settings, zip_path: Path) -> tuple[float, float]:
    """(wall s, CPU s of this process) of start_import + run_import of `zip_path` into the fresh migrated
    data dir of `settings`, which is removed afterwards (setup untimed)."""
    from vantage.services import importer
    from vantage.store.db import make_engine, make_session_factory

    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    upload = importer.new_upload_path(settings)
    shutil.copyfile(zip_path, upload)
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        with factory() as db, db.begin():
            ticket = importer.start_import(db, settings, upload)
        importer.run_import(factory, settings, ticket, lambda *a, **k: None)
        return time.perf_counter() - t0, time.process_time() - c0
    finally:
        engine.dispose()
        shutil.rmtree(settings.data_dir, ignore_errors=True)
