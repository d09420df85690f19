"""A stored session as a zip in the import layout, so export → import reproduces the same report."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path, PurePosixPath
from typing import Any

from sqlalchemy.orm import Session

from vantage.core.formats import write_model
from vantage.core.robot_pose import header_for
from vantage.services import analysis
from vantage.services.calibrations import model_of
from vantage.services.manifest import FORMAT_TAG
from vantage.services.sessions import get_session
from vantage.store.models import CalibrationSource
from vantage.store.models import Session as SessionRow

_EXT = {"image/png": ".png", "image/jpeg": ".jpg", "image/tiff": ".tif", "image/bmp": ".bmp"}


def manifest_of(session: SessionRow) -> dict[str, Any]:
    b, c = session.board_spec, session.camera
    return {
        "format": FORMAT_TAG, "name": session.name, "notes": session.notes,
        "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm, "pairing": b.pairing.value,
                  "use_outline": b.use_outline, "outline_width_mm": b.outline_width_mm,
                  "outline_height_mm": b.outline_height_mm},
        "camera": {"name": c.name, "width_px": c.width_px, "height_px": c.height_px,
                   "pixel_size_um": c.pixel_size_um, "lens_mm": c.lens_mm, "serial": c.serial},
        "locations": [
            {"label": loc.label, "d_mm": loc.d_mm, "reference": loc.is_reference,
             "position_mm": ([loc.position_x_mm, loc.position_y_mm, loc.position_z_mm]
                             if loc.position_x_mm is not None else None),
             "exclude": sorted(v.stop_id for v in loc.views if v.excluded)}
            for loc in session.locations
        ],
        # Sessions stored before analysis.intrinsics existed were analysed per location: say so, or the
        # re-import would take today's default.
        "analysis": {"intrinsics": "per_location", **(session.analysis or {})},
        **({"robot": {"rotation": "axis_angle_rad", "name": session.robot_name or "",
                      **({"mount": session.robot_mount} if session.robot_mount else {}),
                      **({"repeatability": session.robot_repeatability} if session.robot_repeatability else {})}}
           if session.robot_poses else {}),
        **({"tracker": {"sigma_mm": session.tracker_sigma_mm}}
           if session.tracker_sigma_mm is not None and session.tracker_readings else {}),
    }


def _file_model_yaml(session: SessionRow) -> str | None:
    """The stored camera model of a `file`-mode session as OpenCV YAML (the intrinsics/ images are not kept)."""
    from vantage.services.intrinsics import SharedModel

    if (session.analysis or {}).get("intrinsics") != "file":
        return None
    stored = next(((loc.uncertainty or {}).get("shared_intrinsics") for loc in session.locations
                   if (loc.uncertainty or {}).get("shared_intrinsics")), None)
    return None if stored is None else write_model(SharedModel.from_dict(stored).model, "opencv", kind="yaml")


def write_session_zip(db: Session, data_dir: Path, session_id: int, dest: Path) -> Path:
    """Write session `session_id` to the zip `dest` (images by content from the store)."""
    session = get_session(db, session_id)
    board = analysis.board_from_spec(session.board_spec)
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_STORED) as z:  # images are compressed already
        z.writestr("session.json", json.dumps(manifest_of(session), indent=2))
        intrinsics = _file_model_yaml(session)
        if intrinsics is not None:
            z.writestr("intrinsics.yml", intrinsics)
        for loc in session.locations:
            folder = PurePosixPath(loc.label)
            cal = loc.calibration
            if cal is not None and cal.source == CalibrationSource.IMPORTED:
                z.writestr(str(folder / "calibration.yml"), write_model(model_of(loc), "opencv", board=board))
            for view in loc.views:
                if view.image is not None:
                    z.write(data_dir / view.image.path, str(folder / f"{view.stop_id}{_EXT[view.image.media_type]}"))
            for frame in loc.burst_frames:
                name = folder / "bursts" / frame.stop_id / f"{frame.frame_index:03d}{_EXT[frame.image.media_type]}"
                z.write(data_dir / frame.image.path, str(name))
        if session.tracker_readings:
            rows = ["stop,x_mm,y_mm,z_mm"] + [f"{t.stop_id},{t.x_mm!r},{t.y_mm!r},{t.z_mm!r}"
                                               for t in sorted(session.tracker_readings, key=lambda t: t.stop_id)]
            z.writestr("tracker.csv", "\n".join(rows) + "\n")
        if session.robot_poses:  # written in one convention whatever the upload's (the manifest says which)
            z.writestr("robot.csv", robot_csv_of(session))
    return dest


def robot_csv_of(session: SessionRow) -> str:
    """robot.csv of the stored flange poses (base frame; position mm, rotation vector rad) in `axis_angle_rad`,
    each number as the shortest text that reads back to the same float: the re-import stores the very rows (its
    reader keeps a rotation vector as written), so its hand-eye and report are the same to the bit."""
    rows = [",".join(header_for("axis_angle_rad"))]
    for p in session.robot_poses:
        cells = [repr(float(v)) for v in (p.x_mm, p.y_mm, p.z_mm, *p.rvec)]
        rows.append(",".join([p.stop_id, *cells]))
    return "\n".join(rows) + "\n"
