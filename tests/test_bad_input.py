"""Bad input through the real API: every case gets a 4xx (or a failed job) that names the problem, and
nothing is left behind — no session, image or location rows, no stored or staged files, no job still
queued or running. A failed job's own row stays: it is how the user reads the reason."""

from __future__ import annotations

import io
import json
import stat
import zipfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from tests.conftest import SCRIPT_HEADERS
from tests.sessions_support import wait_for_job
from vantage.api.app import create_app
from vantage.store.models import BoardSpec, Camera, CameraLocation, Image, Job, JobStatus, Session, TrackerReading

pytestmark = [pytest.mark.slow, pytest.mark.postgres]

Files = dict[str, bytes]


def _read(folder: Path) -> Files:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _zip(files: Files, extra: list[tuple[zipfile.ZipInfo, bytes]] = ()) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
        for info, data in extra:
            z.writestr(info, data)
    return buf.getvalue()


def _manifest(files: Files, change: Callable[[dict], None]) -> Files:
    m = json.loads(files["session.json"])
    change(m)
    return {**files, "session.json": json.dumps(m).encode()}


def _tracker(files: Files, text: str) -> Files:
    return {**files, "tracker.csv": text.encode()}


def _tracker_rows(files: Files) -> list[str]:
    return files["tracker.csv"].decode().strip().splitlines()


def _png(shape: tuple[int, int], value: int = 128) -> bytes:
    return cv2.imencode(".png", np.full(shape, value, np.uint8))[1].tobytes()


def _drop_stops(files: Files, keep: int) -> Files:
    """Keep only the first `keep` images of every location (and their tracker rows)."""
    out = {k: v for k, v in files.items() if "/" not in k or int(Path(k).stem) <= keep}
    rows = _tracker_rows(files)
    out["tracker.csv"] = "\n".join([rows[0]] + [r for r in rows[1:] if int(r.split(",")[0]) <= keep]).encode()
    return out


def _symlink(name: str, target: bytes) -> tuple[zipfile.ZipInfo, bytes]:
    info = zipfile.ZipInfo(name)
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    return info, target


def _raw_name(files: Files, raw_name: bytes) -> bytes:
    """A zip whose last entry has a cp1252 (not UTF-8) name, flag bit 11 clear."""
    data = bytearray(_zip({**files, "LOC1/placeholder.png": files["LOC1/01.png"]}))
    old = b"LOC1/placeholder.png"
    assert len(raw_name) == len(old)
    return bytes(data.replace(old, raw_name))


def _incompressible_yaml(size: int) -> bytes:
    """`size` bytes of YAML comments that deflate cannot shrink much (seeded random hex)."""
    text = np.random.default_rng(3).bytes(size // 2).hex().encode()
    return b"\n".join(b"# " + text[k:k + 77] for k in range(0, len(text), 80))[:size].ljust(size, b"#")


def _calibration_yml(size: tuple[int, int], board: tuple[int, int, float]) -> bytes:
    """An OpenCV calibration file of `size` (w, h) px and board (cols, rows, square mm) with 4 views."""
    from vantage.core.board import Board
    from vantage.core.camera_model import CameraModel, ViewPose
    from vantage.core.formats import write_model

    w, h = size
    views = [ViewPose(f"0{i}", np.array([0.1 * i, -0.2, 0.05]), np.array([-80.0, -60.0, 500.0 + 20 * i]))
             for i in range(1, 5)]
    model = CameraModel(fx=1.1 * w, fy=1.1 * w, cx=(w - 1) / 2, cy=(h - 1) / 2, dist=np.zeros(5),
                        dist_model="k1k2p1p2k3", image_size=size, views=views)
    return write_model(model, "opencv", board=Board(*board)).encode()


def _calibration_location(files: Files, data: bytes, label: str = "LOC3") -> Files:
    kept = {k: v for k, v in files.items() if not k.startswith(f"{label}/")}
    return {**kept, f"{label}/calibration.yml": data}


def _file_mode(files: Files, extra: Files) -> Files:
    """`analysis.intrinsics: "file"` with `extra` files (an intrinsics file or intrinsics/ images)."""
    return {**_manifest(files, lambda m: m.setdefault("analysis", {}).update(intrinsics="file")), **extra}


def _intrinsics_yml(width: int, height: int) -> bytes:
    from vantage.core.camera_model import CameraModel
    from vantage.core.formats import write_model

    model = CameraModel(fx=1650.0, fy=1650.0, cx=width / 2, cy=height / 2, dist=[-0.1, 0.05, 0, 0, 0],
                        dist_model="k1k2p1p2k3", image_size=(width, height))
    return write_model(model, "opencv", kind="yaml").encode()


def _with_bursts(files: Files, frames: int, frame: Callable[[bytes], bytes] = lambda image: image,
                 filters: list[dict] | None = None) -> Files:
    """Every image of LOC1 also as a burst of `frames` frames (`frame(image)`), with `analysis.filters`."""
    images = {k: v for k, v in files.items() if k.startswith("LOC1/") and k.count("/") == 1}
    out = {**files, **{f"LOC1/bursts/{Path(k).stem}/{i:03d}{Path(k).suffix}": frame(v) for k, v in images.items()
                       for i in range(frames)}}
    return _manifest(out, lambda m: m.setdefault("analysis", {}).update(filters=filters)) if filters else out


def _png_header(width: int, height: int) -> bytes:
    """Only the signature and IHDR chunk of a `width` × `height` PNG: what the work bound reads."""
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))


#: 20 legal filter candidates: non-local means, search window 51 px (issue 31 item 4).
_NLMEANS_20 = [{"kind": "nlmeans", "h_dn": 1.0 + k, "search_px": 51} for k in range(20)]

# (id, build(files) -> zip bytes, expected: ("http", status, needle) or ("job", needle))
CASES: list[tuple[str, Callable[[Files], bytes], tuple]] = [
    ("zip-slip", lambda f: _zip({**f, "../evil.png": b"x"}), ("http", 422, "contains '..'")),
    ("absolute-name", lambda f: _zip({**f, "/tmp/evil.png": b"x"}), ("http", 422, "absolute path")),
    ("symlink-entry", lambda f: _zip(f, [_symlink("LOC1/09.png", b"/etc/passwd")]), ("http", 422, "symbolic links")),
    ("zip-bomb-ratio", lambda f: _zip({**f, "LOC1/09.png": b"\0" * (16 << 20)}), ("http", 422, "compression ratio")),
    ("truncated-zip", lambda f: _zip(f)[:-200], ("http", 422, "not a readable zip")),
    ("corrupt-zip", lambda f: b"PK\x03\x04" + b"\x13" * 5000, ("http", 422, "not a readable zip")),
    ("empty-zip", lambda f: _zip({}), ("http", 422, "the zip is empty")),
    ("no-manifest", lambda f: _zip({k: v for k, v in f.items() if k != "session.json"}), ("http", 422, "no session.json")),
    ("invalid-json", lambda f: _zip({**f, "session.json": b"{\"name\": "}), ("http", 422, "invalid JSON")),
    ("unknown-field", lambda f: _zip(_manifest(f, lambda m: m.update(colour="red"))), ("http", 422, "colour: unknown field")),
    ("missing-field", lambda f: _zip(_manifest(f, lambda m: m.pop("board"))), ("http", 422, "board: missing required field")),
    ("20-nlmeans-candidates-on-bursts", lambda f: _zip(_with_bursts(f, 4, filters=_NLMEANS_20)),
     ("http", 422, "above VANTAGE_JOB_MAX_WORK_S")),
    ("50-MP-burst-frames", lambda f: _zip(_with_bursts(f, 128, lambda _: _png_header(8660, 5774))),
     ("http", 422, "above VANTAGE_JOB_MAX_MEGAPIXELS")),
    ("negative-d", lambda f: _zip(_manifest(f, lambda m: m["locations"][1].update(d_mm=-10))),
     ("http", 422, "locations.1.d_mm")),
    ("missing-d", lambda f: _zip(_manifest(f, lambda m: m["locations"][1].pop("d_mm"))),
     ("http", 422, "locations.1.d_mm: missing required field")),
    ("non-utf8-name", lambda f: _raw_name(f, b"LOC1/pl\xe4ceholder.png"), ("http", 422, "not UTF-8")),
    # The layout is checked in the request too (on the zip's skeleton: names, no image is unpacked).
    ("duplicate-stop", lambda f: _zip({**f, "LOC2/01.jpg": f["LOC2/01.png"]}), ("http", 422, "two images for stop '01'")),
    ("undeclared-folder", lambda f: _zip({**f, "LOC9/01.png": f["LOC1/01.png"]}),
     ("http", 422, "folder LOC9/ is not a location of session.json")),
    ("missing-location-folder", lambda f: _zip({k: v for k, v in f.items() if not k.startswith("LOC3/")}),
     ("http", 422, "location LOC3: folder LOC3/ is missing")),
    ("unsupported-file", lambda f: _zip({**f, "LOC1/notes.docx": b"PK"}), ("http", 422, "LOC1/notes.docx: unsupported file")),
    ("file-and-folder", lambda f: _zip({**f, "LOC1/01.png/x.png": b"x"}), ("http", 422, "names one path twice")),
    ("exclude-unknown-stop", lambda f: _zip(_manifest(f, lambda m: m["locations"][0].update(exclude=["77"]))),
     ("http", 422, "location LOC1 excludes stop(s) 77, which name no image in LOC1/")),
    ("calibration-of-another-image-size", lambda f: _zip(_calibration_location(
        f, _calibration_yml((640, 480), (11, 8, 15.0)))),
     ("job", "LOC3/calibration.yml is a calibration of 640×480 px images, session.json's camera gives 1280×960")),
    ("calibration-with-another-board", lambda f: _zip(_calibration_location(
        f, _calibration_yml((1280, 960), (9, 6, 25.0)))),
     ("job", "calibrated with a 9x6 board of 25 mm squares, the session's board is 11x8 of 15 mm")),
    ("board-mismatch", lambda f: _zip(_manifest(f, lambda m: m["board"].update(cols=7, rows=5))),
     ("job", "location LOC1: 0 usable view(s)")),
    ("not-an-image", lambda f: _zip({**f, "LOC2/03.png": b"%PDF-1.4 not an image"}),
     ("job", "LOC2, image 03: 03.png: not a PNG, JPEG, TIFF or BMP")),
    ("truncated-jpeg", lambda f: _zip({**f, "LOC1/02.png": cv2.imencode(".jpg", cv2.imdecode(
        np.frombuffer(f["LOC1/02.png"], np.uint8), cv2.IMREAD_GRAYSCALE))[1].tobytes()[:20000]}),
     ("job", "truncated JPEG")),
    ("one-pixel-image", lambda f: _zip({**f, "LOC1/03.png": _png((1, 1))}), ("job", "images of different sizes")),
    ("over-pixel-limit", lambda f: _zip({**f, "LOC1/03.png": _png((4000, 3000))}), ("job", "over the limit of 8 megapixels")),
    ("mixed-sizes", lambda f: _zip({**f, "LOC3/04.png": _png((480, 640))}), ("job", "location LOC3: images of different sizes")),
    ("no-usable-view", lambda f: _zip({**f, **{f"LOC2/0{i}.png": _png((960, 1280)) for i in range(1, 7)}}),
     ("job", "location LOC2: 0 usable view(s)")),
    ("too-few-views", lambda f: _zip(_drop_stops(f, 2)), ("job", "2 usable view(s), at least 3 needed")),
    ("intrinsics-file-missing", lambda f: _zip(_file_mode(f, {})),
     ("http", 422, "analysis.intrinsics is \"file\" but there is no intrinsics.yml")),
    ("intrinsics-without-file-mode", lambda f: _zip({**f, "intrinsics.yml": _intrinsics_yml(1280, 960)}),
     ("http", 422, "intrinsics.yml: intrinsics given but session.json analysis.intrinsics is 'shared'")),
    ("intrinsics-file-and-folder", lambda f: _zip(_file_mode(f, {"intrinsics.yml": _intrinsics_yml(1280, 960),
                                                                 "intrinsics/01.png": f["LOC1/01.png"]})),
     ("http", 422, "give one of intrinsics.yml or intrinsics/")),
    ("intrinsics-file-wrong-size", lambda f: _zip(_file_mode(f, {"intrinsics.yml": _intrinsics_yml(640, 480)})),
     ("job", "intrinsics.yml: the model is for 640×480 px images, the session's images are 1280×960 px")),
    ("intrinsics-folder-too-few", lambda f: _zip(_file_mode(f, {"intrinsics/a.png": f["LOC1/01.png"],
                                                                "intrinsics/b.png": _png((960, 1280))})),
     ("job", "intrinsics/: the board was found in 1 of 2 image(s), at least 3 usable views are needed")),
    ("tracker-missing-column", lambda f: _zip(_tracker(f, "stop,x_mm,y_mm\n01,1,2\n")), ("job", "missing column(s) z_mm")),
    ("tracker-extra-column", lambda f: _zip(_tracker(f, "\n".join(r + ",0" for r in _tracker_rows(f)))),
     ("job", "unexpected column(s)")),
    ("tracker-nan", lambda f: _zip(_tracker(f, _tracker_rows(f)[0] + "\n01,nan,2,3\n02,1,2,3\n")),
     ("job", "tracker.csv line 2 (stop '01'): x_mm is 'nan'")),
    ("tracker-inf", lambda f: _zip(_tracker(f, _tracker_rows(f)[0] + "\n01,1,inf,3\n")), ("job", "y_mm is 'inf'")),
    ("tracker-text", lambda f: _zip(_tracker(f, _tracker_rows(f)[0] + "\n01,1,2,three\n")),
     ("job", "z_mm 'three' is not a number")),
    ("tracker-duplicate-stop", lambda f: _zip(_tracker(f, "\n".join(_tracker_rows(f) + [_tracker_rows(f)[1]]))),
     ("job", "repeats line 2")),
    ("tracker-unmatched-stop", lambda f: _zip(_tracker(f, "\n".join(_tracker_rows(f) + ["77,1,2,3"]))),
     ("job", "stop(s) 77 match no image")),
    ("tracker-in-metres", lambda f: _zip(_tracker(f, "stop,x_mm,y_mm,z_mm\n" + "\n".join(
        f"{r.split(',')[0]},{float(r.split(',')[1]) / 1000},{float(r.split(',')[2]) / 1000},"
        f"{float(r.split(',')[3]) / 1000}" for r in _tracker_rows(f)[1:]))), ("job", "look like metres")),
    # Round two: many small entries of zeros (each under the per-entry ratio check's 1 MiB), a crowded
    # folder, a name the file system refuses, JSON too deep to parse, integers past the database's and
    # numbers that are not finite (Python's JSON reads NaN and Infinity).
    ("many-small-dense-entries", lambda f: _zip({**f, **{f"LOC1/z{i:03d}.png": b"\0" * ((1 << 20) - 1)
                                                        for i in range(40)}}),
     ("http", 422, "40 zip entries (e.g. 'LOC1/z000.png') compress better than 200:1")),
    ("crowded-location", lambda f: _zip({**f, **{f"LOC2/c{i:04d}.png": b"" for i in range(4096)}}),
     ("http", 422, "folder 'LOC2'/ of the zip has 4102 files; at most 4096 per location")),
    ("entry-name-over-255-bytes", lambda f: _zip({**f, "LOC1/" + "a" * 300 + ".png": f["LOC1/01.png"]}),
     ("http", 422, "name too long (304 bytes in one part")),
    ("deeply-nested-manifest", lambda f: _zip({**f, "session.json": b'{"name": ' + b"[" * 100_000 + b"]" * 100_000
                                                 + b"}"}), ("http", 422, "session.json: JSON nested too deeply")),
    ("width-10**30", lambda f: _zip(_manifest(f, lambda m: m["camera"].update(width_px=10**30))),
     ("http", 422, "camera.width_px: Input should be less than or equal to 100000")),
    ("d-infinity", lambda f: _zip(_manifest(f, lambda m: m["locations"][1].update(d_mm=float("inf")))),
     ("http", 422, "locations.1.d_mm: Input should be a finite number")),
    ("position-nan", lambda f: _zip(_manifest(f, lambda m: m["locations"][1].update(
        position_mm=[0.0, float("nan"), 1.0]))), ("http", 422, "locations.1.position_mm.1: Input should be a finite")),
    ("lens-infinity", lambda f: _zip(_manifest(f, lambda m: m["camera"].update(lens_mm=float("inf")))),
     ("http", 422, "camera.lens_mm: Input should be a finite number")),
    ("pixel-size-nan", lambda f: _zip(_manifest(f, lambda m: m["camera"].update(pixel_size_um=float("nan")))),
     ("http", 422, "camera.pixel_size_um: Input should be a finite number")),
    ("outline-infinity", lambda f: _zip(_manifest(f, lambda m: m["board"].update(
        use_outline=True, outline_width_mm=float("inf"), outline_height_mm=200.0))),
     ("http", 422, "board.outline_width_mm: Input should be a finite number")),
    ("calibration-over-8-mib", lambda f: _zip({**{k: v for k, v in f.items() if not k.startswith("LOC3/")},
                                               "LOC3/calibration.yml": _incompressible_yaml(9 << 20)}),
     ("job", "LOC3/calibration.yml: 9437184 bytes; a calibration file may have at most 8 MiB")),
]


@pytest.fixture(scope="module")
def base_files(simulated) -> Files:
    folder, _ = simulated()
    return _read(folder)


@pytest.fixture
def strict_client(migrated):
    settings = migrated.model_copy(update={"max_image_megapixels": 8.0, "max_upload_mb": 40.0})
    with TestClient(create_app(settings), headers=dict(SCRIPT_HEADERS)) as c:
        yield c


def _assert_nothing_left(db_factory, data_dir: Path, job_id: str | None) -> None:
    with db_factory() as db:
        for model in (Session, CameraLocation, Image, TrackerReading, BoardSpec, Camera):
            assert db.scalar(select(func.count()).select_from(model)) == 0, model.__name__
        jobs = db.scalars(select(Job)).all()
        assert all(j.status == JobStatus.FAILED for j in jobs)
        assert [j.id for j in jobs] == ([job_id] if job_id else [])
    for sub in ("images", "staging"):
        leftovers = [p for p in (data_dir / sub).rglob("*") if p.is_file()] if (data_dir / sub).exists() else []
        assert leftovers == [], sub


@pytest.mark.parametrize(("build", "expected"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_upload(strict_client, base_files, build, expected, db_factory, migrated) -> None:
    response = strict_client.post("/api/v1/sessions/import",
                                  files={"archive": ("s.zip", build(base_files), "application/zip")})
    job_id = None
    if expected[0] == "http":
        _, status, needle = expected
        assert response.status_code == status, response.text
        assert needle in response.json()["detail"]
    else:
        assert response.status_code == 202, response.text
        job = wait_for_job(strict_client, response.json()["job_url"])
        assert job["status"] == "failed"
        assert expected[1] in job["error"], job["error"]
        assert not job["error"].startswith("internal error")
        job_id = job["id"]
    _assert_nothing_left(db_factory, migrated.data_dir, job_id)


def test_upload_over_the_size_limit_is_stopped_early(strict_client, db_factory, migrated) -> None:
    sent = {"bytes": 0}

    def body():
        chunk = b"\0" * (1 << 20)
        for _ in range(200):  # 200 MiB offered, limit 40 MiB
            sent["bytes"] += len(chunk)
            yield chunk

    response = strict_client.post("/api/v1/sessions/import", content=body(),
                                  headers={"content-type": "application/zip"})
    assert response.status_code == 413
    assert "exceeds the limit of 40 MiB" in response.json()["detail"]
    _assert_nothing_left(db_factory, migrated.data_dir, None)


def test_declared_length_over_the_limit_is_refused_before_reading(strict_client) -> None:
    response = strict_client.post("/api/v1/sessions/import", content=b"x",
                                  headers={"content-type": "application/zip", "content-length": str(100 << 20)})
    assert response.status_code == 413


def test_malformed_multipart_is_a_422(strict_client) -> None:
    response = strict_client.post("/api/v1/sessions/import", content=b"garbage",
                                  headers={"content-type": "multipart/form-data; boundary=XYZ"})
    assert response.status_code == 422 and "malformed multipart" in response.json()["detail"]


def test_a_json_body_that_is_not_text_is_a_422(strict_client) -> None:
    # found by the schema fuzzer: FastAPI answers an undecodable body with a 400 that no route documents
    response = strict_client.post("/api/v1/plan", content=b"]\x13\xff", headers={"content-type": "application/json"})
    assert response.status_code == 422 and "not UTF-8" in response.json()["detail"], response.text


def test_wrong_content_type(strict_client) -> None:
    response = strict_client.post("/api/v1/sessions/import", content=b"x", headers={"content-type": "text/plain"})
    assert response.status_code == 422 and "multipart/form-data" in response.json()["detail"]


@pytest.mark.parametrize("url", ["/api/v1/sessions/999", "/api/v1/sessions/999/report", "/sessions/999",
                                 "/api/v1/jobs/nope", "/api/v1/sessions/999/locations/LOC1/calibration",
                                 "/api/v1/sessions/999/recording.rrd"])
def test_requests_to_missing_things_are_404_json(strict_client, url) -> None:
    response = strict_client.get(url)
    assert response.status_code == 404
    assert "does not exist" in response.json()["detail"]


def test_delete_while_the_job_runs_cancels_it_or_is_refused(strict_client, base_files, db_factory) -> None:
    """A running in-process job is cancelled at its next stage and the session deleted (204); a job still
    queued is named in a 409 and finishes; never a delete that races past the job."""
    response = strict_client.post("/api/v1/sessions/import", files={"archive": ("s.zip", _zip(base_files))})
    assert response.status_code == 202
    session_id = response.json()["session_id"]
    deleted = strict_client.delete(f"/api/v1/sessions/{session_id}")
    job = wait_for_job(strict_client, response.json()["job_url"])
    if deleted.status_code == 204:
        assert job["status"] == "failed" and "cancelled" in job["error"], job
        assert strict_client.get(f"/api/v1/sessions/{session_id}").status_code == 404
        return
    assert deleted.status_code == 409, deleted.text
    assert "wait for it to finish" in deleted.json()["detail"]
    assert job["status"] == "done"
    assert strict_client.delete(f"/api/v1/sessions/{session_id}").status_code == 204
