"""Every job has a bound on its total work, computed before it starts (issue 31 item 4): an import, an
extension and a re-solve past `VANTAGE_JOB_MAX_WORK_S` or `VANTAGE_JOB_MAX_MEGAPIXELS` are refused with a
422 naming the limit and the figure found, and nothing is created — no session, job, image row or staged file.

The images are the OpenCV sample views (640 × 480 JPEG); the 50-megapixel ones are PNG headers only (the
bound reads headers, and the job never runs).
"""

from __future__ import annotations

import io
import json
import struct
import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from tests.conftest import SCRIPT_HEADERS, shared_path
from vantage.api.app import create_app
from vantage.core import filters as filt
from vantage.services import job_work
from vantage.services.archive import ZipLimits
from vantage.services.import_plan import index_source, plan_session_source
from vantage.settings import Settings
from vantage.store.models import Image, Job, Session

Files = dict[str, bytes]


@pytest.fixture(scope="module")
def views() -> list[bytes]:
    folder = shared_path("datasets", "opencv-left")
    return [p.read_bytes() for p in sorted(folder.glob("left*.jpg"))]


def _png_header(width: int, height: int) -> bytes:
    """The signature and IHDR chunk of a `width` × `height` 8-bit grey PNG (no pixel data follows)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
            + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))


def _session(images: list[bytes], bursts: dict[str, list[bytes]], filters: list[dict] | None = None,
             suffix: str = ".jpg") -> Files:
    manifest = {"format": "vantage-session/1", "name": "opencv left", "camera": {"name": "opencv sample"},
                "board": {"cols": 9, "rows": 6, "square_mm": 25.0},
                "locations": [{"label": "LOC1", "d_mm": 0, "reference": True}]}
    if filters is not None:
        manifest["analysis"] = {"filters": filters}
    files = {"session.json": json.dumps(manifest).encode()}
    files |= {f"LOC1/{k + 1:02d}{suffix}": data for k, data in enumerate(images)}
    files |= {f"LOC1/bursts/{stop}/{k:03d}{suffix}": data for stop, frames in bursts.items()
              for k, data in enumerate(frames)}
    return files


def _zip(files: Files, method: int = zipfile.ZIP_DEFLATED) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", method) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def _nlmeans(k: int, search_px: int = 51, template_px: int = 7) -> dict:
    return {"kind": "nlmeans", "h_dn": 1.0 + k, "template_px": template_px, "search_px": search_px}


#: 20 legal candidates (non-local means, search window 51 px) on small 640 × 480 bursts.
TWENTY_NLMEANS = [_nlmeans(k) for k in range(20)]


def _opencv_bursts(views: list[bytes], stops: int, frames: int) -> dict[str, list[bytes]]:
    return {f"{s + 1:02d}": [views[(s + k) % len(views)] for k in range(frames)] for s in range(stops)}


def _cases(views: list[bytes]) -> list[tuple[str, Files, str]]:
    """(case, upload, the limit its 422 names)"""
    fifty_mp = _png_header(8660, 5774)
    return [
        ("20 filter candidates on 640x480 bursts",
         _session(views[:8], _opencv_bursts(views, 8, 4), TWENTY_NLMEANS), "VANTAGE_JOB_MAX_WORK_S"),
        ("50 MP bursts with the default filters",
         _session([fifty_mp] * 8, {f"{s:02d}": [fifty_mp] * 8 for s in range(1, 21)}, suffix=".png"),
         "VANTAGE_JOB_MAX_WORK_S"),
        ("401 images of 50 MP", _session([fifty_mp] * 401, {}, suffix=".png"), "VANTAGE_JOB_MAX_MEGAPIXELS"),
    ]


def _assert_nothing_created(db_factory, data_dir: Path) -> None:
    with db_factory() as db:
        for model in (Session, Job, Image):
            assert db.scalar(select(func.count()).select_from(model)) == 0, model.__name__
    staged = [p for p in (data_dir / "staging").rglob("*") if p.is_file()] if (data_dir / "staging").exists() else []
    assert staged == []


@pytest.fixture
def client(migrated: Settings):
    with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as c:
        yield c


@pytest.mark.parametrize("case", range(3), ids=["20 nlmeans candidates", "50 MP bursts", "401 images of 50 MP"])
def test_an_import_past_its_work_bound_is_refused_before_it_starts(client: TestClient, db_factory, migrated,
                                                                   views, case: int) -> None:
    name, files, limit = _cases(views)[case]
    response = client.post(client.app.url_path_for("import_session"),
                           files={"archive": ("s.zip", _zip(files), "application/zip")})
    assert response.status_code == 422, (name, response.text)
    detail = response.json()["detail"]
    assert limit in detail, detail
    figure = "megapixels" if limit.endswith("MEGAPIXELS") else "estimated work"
    assert figure in detail, detail
    _assert_nothing_created(db_factory, migrated.data_dir)


def _estimate(tmp_path: Path, files: Files) -> job_work.WorkEstimate:
    path = tmp_path / "s.zip"
    path.write_bytes(_zip(files))
    index = index_source(path, ZipLimits())
    manifest, plan = plan_session_source(index)
    raw = manifest.analysis.filters
    return job_work.estimate_plan(plan, index, 54, filt.DEFAULT_FILTERS if raw is None else filt.parse_filters(raw),
                                  20, 50_000_000)


def test_the_estimate_reads_each_images_pixels_and_the_cost_model(tmp_path: Path, views) -> None:
    bursts = _opencv_bursts(views, 8, 4)
    default = _estimate(tmp_path, _session(views[:8], bursts))
    # non-local means with template 21 / search 51: the cost model's ops per pixel, not a guess
    heavy = _estimate(tmp_path, _session(views[:8], bursts, [_nlmeans(0, 51, 21)]))
    assert default.megapixels == pytest.approx((8 + 8 * 4) * 640 * 480 / 1e6)
    assert heavy.parts_s["filter study"] > 10 * default.parts_s["filter study"]
    one_group_s = filt.cost_reference_ms(filt.parse_filters([_nlmeans(0, 51, 21)])[0]) * 640 * 480 / 1280 / 960e3
    assert heavy.parts_s["filter study"] > 8 * 4 * one_group_s  # 8 stops × 4 groups
    # and a session of today's sizes stays far below the default bound
    assert default.total_s < Settings().job_max_work_s / 10


def test_a_real_robot_session_is_well_inside_the_default_bounds(tmp_path: Path) -> None:
    images = [p.read_bytes() for p in sorted(shared_path("datasets", "rwhe-kuka-2").glob("im_*.png"))]
    # its 28 real 1920 × 1200 views, and the same views again as 7 bursts of 4 frames
    files = _session(images, {f"{s:02d}": images[4 * s:4 * s + 4] for s in range(7)}, suffix=".png")
    path = tmp_path / "s.zip"
    path.write_bytes(_zip(files, zipfile.ZIP_STORED))
    index = index_source(path, ZipLimits())
    _, plan = plan_session_source(index)
    est = job_work.check_plan(plan, index, Settings(), 54, None)
    assert est.megapixels == pytest.approx(2 * 28 * 1920 * 1200 / 1e6)
    assert 0 < est.total_s < Settings().job_max_work_s / 10


@pytest.mark.parametrize(("ext", "shape"), [(".png", (480, 640)), (".bmp", (37, 53)), (".tif", (60, 90)),
                                            (".jpg", (200, 300))])
def test_header_pixels_of_every_image_kind(ext: str, shape: tuple[int, int]) -> None:
    data = cv2.imencode(ext, np.full(shape, 90, np.uint8))[1].tobytes()
    assert job_work.header_pixels(data[:job_work.HEADER_BYTES]) == shape[0] * shape[1]
    assert job_work.header_pixels(b"not an image at all") is None


def test_a_real_jpeg_header_is_read(views) -> None:
    assert job_work.header_pixels(views[0]) == 640 * 480


def test_an_unreadable_header_counts_as_the_largest_image(tmp_path: Path, views) -> None:
    files = _session(views[:3], {})
    files["LOC1/02.jpg"] = b"\xff\xd8" + b"\x00" * 100  # a JPEG start, no frame header
    est = _estimate(tmp_path, files)
    assert est.megapixels == pytest.approx((2 * 640 * 480 + 50_000_000) / 1e6)


def test_the_bounds_are_settings(migrated: Settings, db_factory, views) -> None:
    files = _session(views[:8], _opencv_bursts(views, 8, 4), [_nlmeans(0, 51, 21)])
    strict = migrated.model_copy(update={"job_max_work_s": 30.0})
    with TestClient(create_app(strict), headers=dict(SCRIPT_HEADERS)) as c:
        response = c.post(c.app.url_path_for("import_session"),
                          files={"archive": ("s.zip", _zip(files), "application/zip")})
    assert response.status_code == 422, response.text
    assert "VANTAGE_JOB_MAX_WORK_S = 30" in response.json()["detail"]
    _assert_nothing_created(db_factory, migrated.data_dir)


def test_an_extension_past_its_work_bound_is_refused(db_factory, migrated: Settings, views) -> None:
    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    with db_factory() as db, db.begin():
        db.get(Session, sid).analysis = {"filters": TWENTY_NLMEANS}
    files = {f"LOC1/bursts/{stop}/{k:03d}.jpg": data for stop, frames in _opencv_bursts(views, 8, 4).items()
             for k, data in enumerate(frames)}
    with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as c:
        response = c.post(c.app.url_path_for("extend_session", session_id=sid),
                          files={"archive": ("x.zip", _zip(files), "application/zip")})
    assert response.status_code == 422, response.text
    assert "the extension: estimated work" in response.json()["detail"]
    assert "VANTAGE_JOB_MAX_WORK_S" in response.json()["detail"]
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Job)) == 0


def test_a_resolve_past_its_work_bound_is_refused(db_factory, migrated: Settings) -> None:
    from tests.factories import make_synthetic_session

    sid = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1", "LOC2")).session_id
    strict = migrated.model_copy(update={"job_max_work_s": 0.01})
    with TestClient(create_app(strict), headers=dict(SCRIPT_HEADERS)) as c:
        response = c.put(c.app.url_path_for("set_excluded", session_id=sid, label="LOC1"), json={"stops": ["01"]})
    assert response.status_code == 422, response.text
    assert "the re-solve: estimated work" in response.json()["detail"]
    assert "calibration" in response.json()["detail"]
    with db_factory() as db:
        assert db.scalar(select(func.count()).select_from(Job)) == 0


def test_a_jpeg_whose_frame_header_sits_past_a_large_exif_block_is_read(tmp_path: Path, views) -> None:
    exif = b"\xff\xe1" + struct.pack(">H", 40_002) + b"Exif\0\0" + b"\0" * 39_994  # an APP1 segment of 40 kB
    files = _session([views[0][:2] + exif + views[0][2:], views[1]], {})
    assert _estimate(tmp_path, files).megapixels == pytest.approx(2 * 640 * 480 / 1e6)
