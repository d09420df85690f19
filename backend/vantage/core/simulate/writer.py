"""Writing a synthetic session in the import layout, deterministically.

    OUT_DIR/session.json, LOCk/<stop>.png, LOCk/bursts/<stop>/<frame>.png, tracker.csv, ground_truth.json
    (and OUT_DIR.zip with fixed timestamps and sorted entries, on request)

Images are rendered by a `spawn` process pool (docs/opencv-notes.md: fork hangs once cv2 has threads); each
image's noise comes from its own seed, so the pool writes the same bytes as a plain loop.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import zipfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.simulate import render
from vantage.core.simulate.scenario import BoardSpec, RenderSpec
from vantage.core.simulate.scene import TAG_BURST, TAG_IMAGE, Scene, burst_pose, measured_stops, rng_for
from vantage.core.targets import kind_of, target_fields

SESSION_FORMAT = "vantage-session/1"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def default_name(scene: Scene) -> str:
    """A name that tells simulated sessions apart: 'Simulated pickplace path, 6 locations × 8 stops, seed 4'."""
    s = scene.scenario
    bursts = f", bursts of {s.burst.frames}" if s.burst.frames else ""
    return (f"Simulated {s.path.kind} path, {len(scene.labels)} locations × {len(scene.stop_ids)} stops"
            f"{bursts}, seed {scene.seed}")


def session_json(scene: Scene) -> dict[str, Any]:
    """The session.json contents: board, camera and locations (positions in the world frame, mm); the
    scenario's name, or `default_name` when it has none."""
    s, b = scene.scenario, scene.board
    return {
        "format": SESSION_FORMAT, "name": s.name.strip() or default_name(scene), "notes": s.notes,
        "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm, "pairing": b.pairing,
                  "use_outline": False, "outline_width_mm": b.outline_width_mm,
                  "outline_height_mm": b.outline_height_mm, **_target_fields(b)},
        "camera": {"name": s.camera.name, "width_px": s.camera.width_px, "height_px": s.camera.height_px,
                   "pixel_size_um": s.camera.pixel_size_um, "lens_mm": s.camera.lens_mm},
        "locations": [{"label": label, "d_mm": float(scene.d_mm[k]), "reference": k == 0,
                       "position_mm": scene.world_from_cam[k][:3, 3].tolist()}
                      for k, label in enumerate(scene.labels)],
    }


def _target_fields(board: Board) -> dict[str, Any]:
    """The `board.type` fields of a ChArUco board (none for a chessboard, whose session.json is as before)."""
    return target_fields(board) if kind_of(board) != "chessboard" else {}


def tracker_csv(scene: Scene) -> str:
    """tracker.csv: `stop,x_mm,y_mm,z_mm`, the measured SMR per stop in the tracker frame, mm (`measured_stops`)."""
    rows = ["stop,x_mm,y_mm,z_mm"]
    rows += [f"{scene.stop_ids[i]},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f}"
             for i, p in ((i, scene.smr_tracker[i]) for i in measured_stops(scene))]
    return "\n".join(rows) + "\n"


#: One image to render: (path, camera, cam_from_board (4, 4) mm, board, render spec, seed, noise key).
RenderJob = tuple[Path, CameraModel, NDArray[np.float64], BoardSpec, RenderSpec, int, tuple[int, ...]]


def _render_job(job: RenderJob) -> None:
    """Worker: render one image and write it as PNG. `job` = (path, model, pose, board, spec, seed, key)."""
    path, model, pose, board, spec, seed, key = job
    image = render.render_image(model, pose, board, spec, rng_for(seed, *key))
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


def _worker_init() -> None:
    cv2.setNumThreads(1)  # one process per core; OpenCV threads would oversubscribe


def image_jobs(scene: Scene, out_dir: Path) -> list[RenderJob]:
    """Every image of the session as a picklable render job (stop images, then burst frames)."""
    s = scene.scenario
    jobs: list[RenderJob] = []
    for k, label in enumerate(scene.labels):
        for i, sid in enumerate(scene.stop_ids):
            view = scene.views[k][i]
            jobs.append((out_dir / label / f"{sid}.png", scene.model, view.cam_from_board, s.board, s.render,
                         scene.seed, (TAG_IMAGE, k, i)))
            for f, fid in enumerate(scene.frame_ids()):
                jobs.append((out_dir / label / "bursts" / sid / f"{fid}.png", scene.model,
                             burst_pose(scene, view, f), s.board, s.render, scene.seed, (TAG_BURST, k, i, f)))
    return jobs


def render_all(jobs: list[RenderJob], workers: int | None = None) -> None:
    """Run render jobs, in a spawn pool of `workers` processes.

    Default: in this process up to 200 images (a 1280×960 image renders in ~0.1 s, less than a
    spawned worker takes to start), else the CPU count, at most 4.
    """
    for job in jobs:
        job[0].parent.mkdir(parents=True, exist_ok=True)
    n = workers if workers is not None else (1 if len(jobs) <= 200 else min(4, os.cpu_count() or 1))
    if n <= 1 or len(jobs) < 8:
        for job in jobs:
            _render_job(job)
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init) as pool:
        for _ in pool.map(_render_job, jobs, chunksize=max(1, len(jobs) // (4 * n))):
            pass


def _json_default(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def write_json(path: Path, data: dict[str, Any]) -> None:
    path.write_text(json.dumps(data, indent=2, ensure_ascii=False, default=_json_default) + "\n", encoding="utf-8")


def write_zip(folder: Path, zip_path: Path) -> None:
    """Zip `folder` (entries relative to it, sorted, fixed timestamps and permissions): same input → same bytes."""
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    with zipfile.ZipFile(zip_path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for p in files:
            info = zipfile.ZipInfo(p.relative_to(folder).as_posix(), date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, p.read_bytes())
