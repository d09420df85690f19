"""The Rerun recording of a stored session, read back with rerun.chunk.RrdReader, against known geometry.

Rerun stores Transform3D, Pinhole and point positions as float32, so those are compared with the stored
float64 value rounded to float32 (exactly); the recording also carries the float64 transforms as
AnyValues, compared to 1e-9.
"""

from __future__ import annotations

import hashlib
import os
import re
import signal
import socket
import subprocess
import time
import warnings
from collections import defaultdict
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import cv2
import numpy as np
import pytest
import rerun_cli
from click.testing import CliRunner
from rerun.blueprint.components import PanelState, PlayState
from rerun.chunk import RrdReader
from rerun.error_utils import RerunWarning

from tests.factories import STOPS, K, make_synthetic_session
from vantage.cli.main import cli
from vantage.core.rotation import matrix_from_rvec
from vantage.errors import NotFoundError
from vantage_viewer import web_assets
from vantage_viewer.geometry import board_mesh, compose, invert, mean_transform
from vantage_viewer.live import LiveStream
from vantage_viewer.reader import read_session, stop_sort_key
from vantage_viewer.recording import recording_bytes
from vantage_viewer.scene import ERROR_MAGNIFICATION
from vantage_viewer.undistort import JPEG_QUALITY, UndistortCache, cache_key, stored_sha256, undistorted_jpeg


class Rrd:
    """Every chunk of a recording, by entity: column name → list of (time or None, value)."""

    def __init__(self, path: Path) -> None:
        reader = RrdReader(path)
        self.recordings = reader.recordings()
        self.blueprints = reader.blueprints()
        self.blueprint_chunks = reader.stream(store=self.blueprints[0]).to_chunks() if self.blueprints else []
        self.columns: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
        for chunk in reader.stream().to_chunks():
            batch = chunk.to_record_batch()
            timed = "stop" in chunk.timeline_names
            times = batch.column("stop").to_pylist() if timed else [None] * batch.num_rows
            for name in batch.schema.names:
                if (timed and name == "stop") or name == "rerun.controls.RowId":
                    continue
                for t, value in zip(times, batch.column(name).to_pylist(), strict=True):
                    if value is not None:
                        self.columns[chunk.entity_path][name].append((t, value))

    def static(self, entity: str, column: str) -> list:
        values = [v for t, v in self.columns[entity][column] if t is None]
        assert len(values) == 1, f"{entity} {column}: {len(values)} static values"
        return values[0]

    def entities_with(self, column: str) -> set[str]:
        return {e for e, cols in self.columns.items() if column in cols}


def f32(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).astype(np.float64)


#: Relative rounding of a float64 → float32 conversion (half an ulp) plus the float64 arithmetic behind it.
F32_ULP = float(np.finfo(np.float32).eps)


@pytest.fixture
def synthetic(db_factory, migrated):
    return make_synthetic_session(db_factory, migrated.data_dir)


def _recording(db_factory, migrated, session_id: int, tmp_path: Path, **kw) -> tuple[Rrd, bytes, float]:
    with db_factory() as db:
        session = read_session(db, session_id, migrated.data_dir)
    t0 = time.perf_counter()
    data = recording_bytes(session, **kw)
    seconds = time.perf_counter() - t0
    path = tmp_path / "s.rrd"
    path.write_bytes(data)
    return Rrd(path), data, seconds


def test_recording_structure_matches_the_stored_extrinsics(db_factory, migrated, synthetic, tmp_path) -> None:
    rrd, data, seconds = _recording(db_factory, migrated, synthetic.session_id, tmp_path)
    print(f"\n.rrd of the synthetic session: {len(data) / 1e3:.0f} kB, built in {seconds:.2f} s")
    assert data[:4] == b"RRF2"
    assert [r.recording_id for r in rrd.recordings] == [f"vantage-session-{synthetic.session_id}"]
    # One pinhole per location in the world tree (LOC3 shares no stop and is unregistered: logged apart).
    pinholes = {e for e in rrd.entities_with("Pinhole:image_from_camera") if not e.startswith("/pattern")}
    assert pinholes == {"/world/locations/LOC1/camera", "/world/locations/LOC2/camera", "/unplaced/LOC3/camera"}
    for entity in pinholes:
        k_cols = np.array(rrd.static(entity, "Pinhole:image_from_camera")[0]).reshape(3, 3, order="F")
        assert np.array_equal(k_cols, f32(K))
        assert rrd.static(entity, "Pinhole:resolution")[0] == [640.0, 480.0]
    # Every posed view's board: one batch per location, with the exact stored cam_from_board per stop.
    batches = {e for e in rrd.entities_with("cam_from_board_t_mm")}
    assert batches == {"/world/locations/LOC1/boards", "/world/locations/LOC2/boards", "/unplaced/LOC3/boards"}
    with db_factory() as db:
        stored = read_session(db, synthetic.session_id, migrated.data_dir)
    board = synthetic.board
    mesh = board_mesh(board)
    for loc in stored.locations:
        root = "world/locations" if loc.label != "LOC3" else "unplaced"
        entity = f"/{root}/{loc.label}/boards"
        assert rrd.static(entity, "stop_id") == [v.stop for v in loc.views] == STOPS[loc.label]
        rs = np.reshape(rrd.static(entity, "cam_from_board_R"), (-1, 3, 3))
        ts = np.reshape(rrd.static(entity, "cam_from_board_t_mm"), (-1, 3))
        centres = np.array(rrd.static(entity, "Points3D:positions"))
        corners = np.array(rrd.static(f"{entity}/corners", "Points3D:positions")).reshape(-1, 4, 3)
        vertices = np.array(rrd.static(f"{entity}/mesh", "Mesh3D:vertex_positions")).reshape(
            -1, len(mesh.vertex_positions), 3)
        outlines = rrd.static(f"{entity}/outline", "LineStrips3D:strips")
        assert len(centres) == len(corners) == len(vertices) == len(outlines) == len(loc.views)
        assert rrd.static(entity, "Points3D:labels") == STOPS[loc.label]
        assert rrd.static(f"{entity}/corners", "Points3D:labels") == ["p1", "p2", "p3", "p4"] * len(loc.views)
        for i, view in enumerate(loc.views):
            r = matrix_from_rvec(view.rvec)
            assert np.allclose(ts[i], view.tvec_mm, rtol=0, atol=1e-9)
            assert np.allclose(rs[i], r, rtol=0, atol=1e-12)
            truth_r, truth_t = synthetic.cam_from_board[(loc.label, view.stop)]
            assert np.allclose(view.tvec_mm, truth_t, atol=1e-9) and np.allclose(r, truth_r, atol=1e-9)
            # The drawn board (camera frame, float32) is the board's own geometry at the truth pose.
            for drawn, points in ((centres[i][None], board.centre_board()[None]),
                                  (corners[i], board.labelled_corners_board()), (vertices[i], mesh.vertex_positions),
                                  (np.array(outlines[i]), mesh.outline)):
                expected = points @ truth_r.T + truth_t
                assert np.max(np.abs(drawn - expected)) <= F32_ULP * np.max(np.abs(expected)), loc.label
    # The current board: its pose at each stop of the location (float32 as Transform3D stores it).
    board_poses = dict(rrd.columns["/world/locations/LOC2/board"]["Transform3D:translation"])
    # On the `stop` timeline a stop is its own number: stop "03" is #3, as the session page names it.
    assert sorted(board_poses) == [int(s) for s in STOPS["LOC2"]]
    for view in stored.locations[1].views:
        assert np.array_equal(board_poses[int(view.stop)][0], f32(view.tvec_mm))
    # Pattern-centric: per location a frustum at board_from_cam for every stop, apex = the optical centre.
    apexes = np.array(rrd.static("/pattern/LOC1/centres", "Points3D:positions"))
    strips = rrd.static("/pattern/LOC1/frustums", "LineStrips3D:strips")
    assert len(apexes) == len(strips) == len(STOPS["LOC1"])
    for i, stop in enumerate(STOPS["LOC1"]):
        truth_r, truth_t = synthetic.cam_from_board[("LOC1", stop)]
        centre_board = -truth_r.T @ truth_t
        # Every vertex of the frustum strip, mapped back into the camera frame, is the optical centre or an image
        # corner at the drawn depth (back-projecting to the pixel corners (0, 0) … (640, 480)).
        rounding_mm = 2 * F32_ULP * np.max(np.abs(centre_board))  # float32 positions in the board frame
        strip_cam = np.array(strips[i]) @ truth_r.T + truth_t
        assert np.max(np.abs(apexes[i] - centre_board)) <= rounding_mm
        apex, image_corners = strip_cam[5], strip_cam[[0, 1, 2, 3]]
        assert np.linalg.norm(apex) <= rounding_mm
        uv = image_corners @ K.T
        tolerance_px = K[0, 0] * rounding_mm / image_corners[:, 2].min()
        assert np.allclose(uv[:, :2] / uv[:, 2:], [[0, 0], [640, 0], [640, 480], [0, 480]], rtol=0, atol=tolerance_px)
    # The layout travels with the recording and names the three 3D tabs.
    assert rrd.blueprints, "no blueprint in the .rrd"
    texts = str([c.to_record_batch().to_pydict() for c in rrd.blueprint_chunks])
    for name in ("World (tracker frame)", "Camera-centric (LOC1)", "Pattern-centric (board frame)",
                 "Reprojection RMS per view (px)"):
        assert name in texts


def test_world_is_the_tracker_frame_when_registered(db_factory, migrated, synthetic, tmp_path) -> None:
    rrd, _, _ = _recording(db_factory, migrated, synthetic.session_id, tmp_path)
    readme = rrd.static("/world/README", "TextDocument:text")[0]
    assert "laser-tracker frame" in readme and "LOC3**: could not be placed" in readme
    assert f"×{ERROR_MAGNIFICATION}" in readme
    # Registered LOC1: world_from_cam = tracker_from_cam (exact in the float64 copy).
    for label in ("LOC1", "LOC2"):
        r_true, t_true = synthetic.world_from_cam[label]
        t = np.array(rrd.static(f"/world/locations/{label}", "world_from_cam_t_mm"))
        r = np.reshape(rrd.static(f"/world/locations/{label}", "world_from_cam_R"), (3, 3))
        # LOC1 through angles stored in the Registration row, LOC2 through 5 shared exact board poses.
        assert np.allclose(t, t_true, rtol=0, atol=1e-9), label
        assert np.allclose(r, r_true, rtol=0, atol=1e-12), label
    # Tracker points, camera-derived centres, errors magnified ×50 from the tracker point to the centre.
    points = np.array(rrd.static("/world/tracker/points", "Points3D:positions"))
    assert len(points) == len(synthetic.tracker_mm)
    origins = np.array(rrd.static(f"/world/tracker/errors_x{ERROR_MAGNIFICATION}/LOC1", "Arrows3D:origins"))
    vectors = np.array(rrd.static(f"/world/tracker/errors_x{ERROR_MAGNIFICATION}/LOC1", "Arrows3D:vectors"))
    centres = np.array(rrd.static("/world/tracker/centres/LOC1", "Points3D:positions"))
    stops = [s for s in STOPS["LOC1"] if s in synthetic.tracker_mm]
    truth_centres = []
    for s in stops:
        r, t = compose(synthetic.world_from_cam["LOC1"], synthetic.cam_from_board[("LOC1", s)])
        truth_centres.append(r @ synthetic.board.centre_board() + t)
    p = np.array([synthetic.tracker_mm[s] for s in stops])
    assert np.allclose(centres, truth_centres, atol=1e-3)
    assert np.allclose(origins, p, atol=1e-3)
    assert np.allclose(vectors, ERROR_MAGNIFICATION * (np.array(truth_centres) - p), atol=ERROR_MAGNIFICATION * 1e-3)
    # The tracker noise is 0.05 mm per axis: the drawn arrows are that ×50, not zero, not metres.
    assert 0.3 < np.median(np.linalg.norm(vectors, axis=1)) < 10


def test_world_is_the_reference_camera_without_registration(db_factory, migrated, tmp_path) -> None:
    synthetic = make_synthetic_session(db_factory, migrated.data_dir, register=())
    rrd, _, _ = _recording(db_factory, migrated, synthetic.session_id, tmp_path)
    assert "camera frame of LOC1" in rrd.static("/world/README", "TextDocument:text")[0]
    assert rrd.static("/world", "ViewCoordinates:xyz") == rrd.static("/pattern", "ViewCoordinates:xyz")  # RDF
    ref_from_world = invert(synthetic.world_from_cam["LOC1"])
    r_true, t_true = compose(ref_from_world, synthetic.world_from_cam["LOC2"])
    assert np.allclose(rrd.static("/world/locations/LOC1", "world_from_cam_t_mm"), 0, atol=0)
    assert np.allclose(rrd.static("/world/locations/LOC2", "world_from_cam_t_mm"), t_true, atol=1e-9)
    assert np.allclose(np.reshape(rrd.static("/world/locations/LOC2", "world_from_cam_R"), (3, 3)), r_true,
                       atol=1e-12)
    assert "/world/tracker/points" not in rrd.columns  # readings exist, but no frame to draw them in


def test_images_corners_undistorted_and_scalars_on_the_stop_timeline(db_factory, migrated, synthetic,
                                                                    tmp_path) -> None:
    rrd, _, _ = _recording(db_factory, migrated, synthetic.session_id, tmp_path)
    order = sorted(synthetic.all_stops(), key=stop_sort_key)
    at = {s: int(s) for s in order}  # the timeline value of each stop: its own number
    with db_factory() as db:
        stored = {loc.label: loc for loc in read_session(db, synthetic.session_id, migrated.data_dir).locations}
    cam = "/world/locations/LOC2/camera"
    blobs = dict(rrd.columns[f"{cam}/image"]["EncodedImage:blob"])
    media = dict(rrd.columns[f"{cam}/image"]["EncodedImage:media_type"])
    for view in stored["LOC2"].views:
        k = at[view.stop]
        # The stored file's bytes, not re-encoded:
        assert bytes(blobs[k][0]) == synthetic.image_paths[("LOC2", view.stop)].read_bytes()
        assert media[k][0] == "image/jpeg"
        detected = np.array(dict(rrd.columns[f"{cam}/corners/detected"]["Points2D:positions"])[k])
        reprojected = np.array(dict(rrd.columns[f"{cam}/corners/reprojected"]["Points2D:positions"])[k])
        assert np.array_equal(detected, f32(view.corners_px))
        assert np.array_equal(reprojected, f32(view.corners_px + view.residuals_px))
        # Reprojected = the model's projection of the stored pose: check independently with OpenCV.
        projected = cv2.projectPoints(synthetic.board.object_points(), view.rvec, view.tvec_mm, K,
                                      stored["LOC2"].camera.dist)[0].reshape(-1, 2)
        assert np.max(np.abs(reprojected - projected)) < 1e-3
    und = dict(rrd.columns[f"{cam}/undistorted"]["EncodedImage:blob"])
    first = bytes(und[at[STOPS["LOC2"][0]]][0])
    assert first[:3] == b"\xff\xd8\xff"
    assert cv2.imdecode(np.frombuffer(first, np.uint8), cv2.IMREAD_UNCHANGED).shape[:2] == (480, 640)
    # At stop 01 LOC2 saw nothing: its rows there are empty (nothing drawn), not left over from another stop;
    # the current board vanishes there too (latest row at or before 01 is empty).
    k01 = at["01"]
    assert blobs[k01] == [] and und[k01] == []
    assert dict(rrd.columns[f"{cam}/corners/detected"]["Points2D:positions"])[k01] == []
    mesh_rows = dict(rrd.columns["/world/locations/LOC2/board/mesh"]["Mesh3D:vertex_positions"])
    n_vertices = len(board_mesh(synthetic.board).vertex_positions)
    for stop, k in at.items():  # what the viewer shows at stop k: the latest row at or before k
        latest = [mesh_rows[j] for j in sorted(mesh_rows) if j <= k][-1:] or [[]]
        assert len(latest[0]) == (n_vertices if stop in STOPS["LOC2"] else 0), stop
    for name, attr in (("rms_px", "rms_px"), ("delta_y_mm", "delta_y_mm")):
        series = dict(rrd.columns[f"/metrics/{name}/LOC1"]["Scalars:scalars"])
        assert sorted(series) == [at[s] for s in STOPS["LOC1"]]
        for view in stored["LOC1"].views:
            assert series[at[view.stop]][0] == pytest.approx(getattr(view, attr), rel=1e-12)


def test_undistorted_images_are_cached_by_content_and_camera_model(db_factory, migrated, synthetic,
                                                                   tmp_path) -> None:
    with db_factory() as db:
        stored = read_session(db, synthetic.session_id, migrated.data_dir)
    assert stored.cache_dir == migrated.data_dir / "cache"
    recording_bytes(stored)
    n_images = sum(1 for loc in stored.locations if loc.camera is not None for v in loc.views if v.image_path)
    cached = sorted((stored.cache_dir / "undistorted").rglob("*.jpg"))
    assert len(cached) == n_images > 0
    loc = stored.locations[1]
    view = loc.views[0]
    contents = view.image_path.read_bytes()
    cache = UndistortCache(stored.cache_dir)
    first = cache.get(contents, loc.camera.K, loc.camera.dist)
    # The recording read each image's hash off its stored name: the same key as hashing the bytes (a hit).
    assert (cache.hits, cache.misses) == (1, 0)
    assert stored_sha256(view.image_path) == hashlib.sha256(contents).hexdigest()
    assert stored_sha256(tmp_path / "ab" / "cd" / ("ab" + "0" * 62 + ".png")) is None  # not ab/cd/abcd…
    assert stored_sha256(tmp_path / "image.png") is None
    assert first == undistorted_jpeg(contents, loc.camera.K, loc.camera.dist)  # the cache holds what it would compute
    # The undistorted copy decodes to exactly cv2.undistort of the stored image (same K as new camera matrix)
    # JPEG-encoded at JPEG_QUALITY — and undistorting does change this image, so the raw one would not pass.
    image = cv2.imdecode(np.frombuffer(contents, np.uint8), cv2.IMREAD_UNCHANGED)
    truth = cv2.undistort(image, loc.camera.K, loc.camera.dist)
    assert not np.array_equal(image, truth)
    decoded = cv2.imdecode(np.frombuffer(first, np.uint8), cv2.IMREAD_UNCHANGED)
    ok, buf = cv2.imencode(".jpg", truth, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    assert ok and np.array_equal(decoded, cv2.imdecode(buf, cv2.IMREAD_UNCHANGED))
    # A new calibration is a new key: never a stale copy.
    other = loc.camera.dist + np.array([0.01, 0, 0, 0, 0])
    assert cache_key(contents, loc.camera.K, other) != cache_key(contents, loc.camera.K, loc.camera.dist)
    cache.get(contents, loc.camera.K, other)
    assert (cache.hits, cache.misses) == (1, 1)
    assert len(list((stored.cache_dir / "undistorted").rglob("*.jpg"))) == n_images + 1
    # Without a cache folder every call computes (the live stream and SessionData built by hand).
    none = UndistortCache(None)
    assert none.get(contents, loc.camera.K, loc.camera.dist) == first and none.misses == 1


def test_placement_averages_the_shared_stops() -> None:
    rng = np.random.default_rng(3)
    r0 = matrix_from_rvec([0.1, -0.2, 0.3])
    estimates = [(matrix_from_rvec(cv2.Rodrigues(r0)[0].ravel() + rng.normal(0, 1e-3, 3)),
                  np.array([10.0, 20.0, 30.0]) + rng.normal(0, 0.1, 3)) for _ in range(200)]
    mean = mean_transform(estimates)
    assert np.linalg.norm(mean.transform[1] - [10, 20, 30]) < 4 * 0.1 * np.sqrt(3 / 200)
    angle = np.arccos(np.clip((np.trace(mean.transform[0].T @ r0) - 1) / 2, -1, 1))
    assert angle < 4 * 1e-3 * np.sqrt(3 / 200)
    assert 0.1 < mean.spread_mm < 1.0


def test_missing_session_raises_not_found(db_factory, migrated) -> None:
    with db_factory() as db, pytest.raises(NotFoundError, match="session 9999"):
        read_session(db, 9999, migrated.data_dir)


def test_recording_route_and_viewer_files(client, db_factory, migrated) -> None:
    synthetic = make_synthetic_session(db_factory, migrated.data_dir)
    app = client.app
    r = client.get(app.url_path_for("session_recording", session_id=synthetic.session_id))
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    assert r.content[:4] == b"RRF2"
    missing = client.get(app.url_path_for("session_recording", session_id=synthetic.session_id + 99))
    assert missing.status_code == 404 and "does not exist" in missing.json()["detail"]
    wasm = client.get(app.url_path_for("viewer_asset", name="re_viewer_bg.wasm"))
    assert wasm.status_code == 200 and wasm.headers["content-type"] == "application/wasm"
    assert web_assets.wasm_length(wasm.content, 0) == len(wasm.content) > 1_000_000
    js = client.get(app.url_path_for("viewer_asset", name="re_viewer.js"))
    assert js.headers["content-type"].startswith("text/javascript") and b"wasm_bindgen" in js.content
    rrd_url = f"http://testserver/api/v1/sessions/{synthetic.session_id}/recording.rrd"
    index = client.get(app.url_path_for("viewer_index"), params={"url": rrd_url})
    assert index.headers["content-type"].startswith("text/html") and b'src="re_viewer.js"' in index.content
    alone = client.get(app.url_path_for("viewer_index"))  # no recording named: what to open, not a blank canvas
    assert alone.status_code == 200 and b"re_viewer.js" not in alone.content
    link = re.search(r'<a href="([^"]+)">sessions list</a>', alone.text)
    assert link and urlsplit(link.group(1)).path == app.url_path_for("sessions_page"), alone.text
    assert client.get(app.url_path_for("viewer_asset", name="secrets.txt")).status_code == 404
    page = client.get(app.url_path_for("session_viewer_page", session_id=synthetic.session_id))
    assert page.status_code == 200
    src = page.text.split('id="rerun-viewer"')[1].split('src="')[1].split('"')[0].replace("&amp;", "&")
    query = parse_qs(urlsplit(src).query)
    assert urlsplit(src).path == "/viewer/" and query["renderer"] == ["webgl"]
    assert query["url"] == [rrd_url]
    # a status line stands over the viewer until it has the recording (viewer.js hides it), shown from the start
    status = page.text.split('class="rerun-loading"')[1].split("</p>")[0]
    assert 'role="status"' in status and " hidden" not in status.split(">")[0] and "Loading the 3D viewer" in status
    assert f'data-recording="{rrd_url}"' in page.text and "/static/viewer.js" in page.text
    assert client.get(app.url_path_for("session_viewer_page", session_id=12345)).status_code == 404


def test_cli_view_saves_a_recording(db_factory, migrated, tmp_path, monkeypatch) -> None:
    synthetic = make_synthetic_session(db_factory, migrated.data_dir)
    from vantage.settings import get_settings

    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    if migrated.database_url:
        monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.database_url)
    get_settings.cache_clear()
    try:
        out = tmp_path / "cli.rrd"
        result = CliRunner().invoke(cli, ["view", str(synthetic.session_id), "--save", str(out)])
        assert result.exit_code == 0, result.output
        assert "wrote" in result.output and Rrd(out).recordings
        bad = CliRunner().invoke(cli, ["view", "4242", "--save", str(tmp_path / "x.rrd")])
        assert bad.exit_code != 0 and "session 4242 does not exist" in bad.output
    finally:
        get_settings.cache_clear()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _saved_last_boards(path: Path, label: str) -> bool:
    """Does the recording being written at `path` already hold `label`'s boards batch with every stop of it?"""
    if not path.exists() or path.stat().st_size == 0:
        return False
    with warnings.catch_warnings():  # a recording still being written has no footer yet
        warnings.filterwarnings("ignore", category=RerunWarning)
        try:
            batches = Rrd(path).columns[f"/world/locations/{label}/boards"]["stop_id"]
        except Exception:  # noqa: BLE001  (a message cut at the file's end: not all of it written yet)
            return False
    return bool(batches) and batches[-1][1] == STOPS[label]


def test_live_stream_reaches_a_listening_viewer(db_factory, migrated, tmp_path) -> None:
    """rerun's own binary listens on 127.0.0.1 (as the native viewer does) and saves what it receives."""
    synthetic = make_synthetic_session(db_factory, migrated.data_dir)
    with db_factory() as db:
        stored = read_session(db, synthetic.session_id, migrated.data_dir)
    port, out = _free_port(), tmp_path / "live.rrd"
    binary = Path(rerun_cli.__file__).parent / "rerun"
    proc = subprocess.Popen([str(binary), "--bind", "127.0.0.1", "--port", str(port), "--save", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "RUST_LOG": "warn"})
    try:
        deadline = time.monotonic() + 120  # bounds a failure to start (it listens within a second idle)
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "rerun did not start listening"
                time.sleep(0.05)
        with LiveStream(f"rerun+http://127.0.0.1:{port}/proxy", session_id=synthetic.session_id,
                        board=stored.board) as live:
            for loc in stored.locations[:2]:
                live.log_location(loc.label, loc.camera, registration=loc.registration)
                for view in loc.views:
                    live.log_view(loc.label, view)
        # The viewer has saved what it received once the file holds the last thing logged: LOC2's boards with its
        # last view (a pause in its writing is not the end of it, as "the file stopped growing" took it to be).
        deadline = time.monotonic() + 120  # bounds a failure (it is written within a second idle)
        while not _saved_last_boards(out, "LOC2"):
            assert time.monotonic() < deadline, "rerun did not save the stream up to its last view"
            time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:  # seen on a loaded machine; what it saved was seen complete above
            proc.kill()
            proc.wait()
    with warnings.catch_warnings():  # a stream cut by Ctrl-C has no footer; reading it says so
        warnings.filterwarnings("ignore", category=RerunWarning, message=".*no footer.*")
        rrd = Rrd(out)
    assert [r.recording_id for r in rrd.recordings] == [f"vantage-session-{synthetic.session_id}"]
    view = stored.locations[1].views[2]
    batches = rrd.columns["/world/locations/LOC2/boards"]  # re-logged with every view: the last is complete
    stops, ts = batches["stop_id"][-1][1], np.reshape(batches["cam_from_board_t_mm"][-1][1], (-1, 3))
    assert stops == STOPS["LOC2"]
    assert np.allclose(ts[stops.index(view.stop)], view.tvec_mm, atol=1e-9)
    assert "laser-tracker frame" in rrd.columns["/world/README"]["TextDocument:text"][-1][1][0]
    t = np.array(rrd.columns["/world/locations/LOC2"]["world_from_cam_t_mm"][-1][1])
    assert np.allclose(t, synthetic.world_from_cam["LOC2"][1], atol=1e-9)  # placed once LOC1 was registered


@pytest.mark.slow  # rerun waits 5 s for a last connection attempt when the stream closes
def test_live_stream_never_raises_without_a_viewer(db_factory, migrated, caplog) -> None:
    synthetic = make_synthetic_session(db_factory, migrated.data_dir, locations=("LOC1",))
    with db_factory() as db:
        stored = read_session(db, synthetic.session_id, migrated.data_dir)
    live = LiveStream(f"rerun+http://127.0.0.1:{_free_port()}/proxy", board=stored.board, flush_timeout_s=0.5)
    loc = stored.locations[0]
    live.log_location(loc.label, loc.camera, registration=loc.registration)
    live.log_view(loc.label, loc.views[0])
    live.log_view("LOC9", loc.views[0])  # a caller error is reported as a warning, not raised into the import
    live.close()  # returns (rerun waits about 5 s for a last connection attempt); how long is benchmarked, not tested
    assert "live Rerun stream: log_view failed" in caplog.text and "LOC9" in caplog.text


def test_stop_timeline_uses_the_stop_ids_and_cameras_carry_short_labels(db_factory, migrated, synthetic,
                                                                         tmp_path) -> None:
    """One stop has one name everywhere (#3 on the timeline is stop 03), the 3D text at a
    camera is its label only (the figures are its properties and in the README), and every location's series
    is named in the charts, whose tab container has the larger share of the column."""
    rrd, _, _ = _recording(db_factory, migrated, synthetic.session_id, tmp_path)
    with db_factory() as db:
        stored = read_session(db, synthetic.session_id, migrated.data_dir)
    readme = rrd.static("/world/README", "TextDocument:text")[0]
    for stop in synthetic.all_stops():
        assert f"| #{int(stop)} | {stop} |" in readme
    times = {t for cols in rrd.columns.values() for values in cols.values() for t, _ in values if t is not None}
    assert times == {int(s) for s in synthetic.all_stops()}
    for loc in stored.locations:
        root = "/world/locations" if loc.label != "LOC3" else "/unplaced"
        assert rrd.static(f"{root}/{loc.label}", "Points3D:labels") == [loc.label]
        assert rrd.static(f"{root}/{loc.label}", "Points3D:show_labels") == [True]  # three cameras: all labelled
        assert rrd.static(f"{root}/{loc.label}", "d_mm") == [loc.d_mm]
        assert rrd.static(f"{root}/{loc.label}", "delta_y_mean_mm") == [pytest.approx(loc.delta_y_mean_mm, rel=1e-12)]
        assert rrd.static(f"{root}/{loc.label}", "rms_px") == [pytest.approx(loc.rms_px, rel=1e-12)]
        if loc.overall_error_mm is not None:
            assert rrd.static(f"{root}/{loc.label}", "overall_error_mm") == [pytest.approx(loc.overall_error_mm)]
        for metric in ("rms_px", "delta_y_mm"):
            assert rrd.static(f"/metrics/{metric}/{loc.label}", "SeriesLines:names") == [loc.label]
    assert f"ΔY (mean) {stored.locations[0].delta_y_mean_mm:+.2f} mm" in readme
    texts = str([c.to_record_batch().to_pydict() for c in rrd.blueprint_chunks])
    assert "Reprojection RMS per view (px)" in texts and "Δy per view (mm)" in texts


def test_stop_sequence_falls_back_to_the_natural_order_for_other_ids() -> None:
    from vantage_viewer.scene import stop_sequence

    assert stop_sequence(["01", "02", "10"]) == {"01": 1, "02": 2, "10": 10}
    assert stop_sequence(["a1", "a2", "a10"]) == {"a1": 1, "a2": 2, "a10": 3}
    assert stop_sequence(["1", "01"]) == {"1": 1, "01": 2}  # the same number twice: positions instead
    assert stop_sequence([]) == {}


def _transform(rrd: Rrd, entity: str, t: int | None) -> np.ndarray:
    """The 4×4 (mm) Transform3D an entity has at `stop` value `t` (None: its static one), from its float32 columns
    (rerun's mat3x3 is column-major)."""
    cols = rrd.columns[entity]
    translation = dict(cols["Transform3D:translation"])[t][0]
    mat = dict(cols["Transform3D:mat3x3"])[t][0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.reshape(mat, (3, 3), order="F"), translation
    return T


@pytest.mark.slow  # renders, detects and imports a simulated eye-in-hand session (shared with the hand-eye tests)
def test_eye_in_hand_camera_rides_on_the_flange(client, simulated, db_factory, migrated, tmp_path) -> None:
    """`vantage simulate --robot --mount eye_in_hand`, imported: the recording's robot tree puts the camera at
    base_from_flange · flange_from_cam at each stop, within 3 mm / 0.2° of the simulator's truth, and the board
    fixed at base_from_board; the robot's frame is the first 3D tab."""
    import io
    import json
    import zipfile

    from tests.sessions_support import wait_for_job
    from vantage.core.handeye import rotation_angle_deg

    folder, _ = simulated(locations=1, stops=8, robot=True, mount="eye_in_hand")
    truth = json.loads((folder / "ground_truth.json").read_text())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.name != "ground_truth.json":
                z.writestr(p.relative_to(folder).as_posix(), p.read_bytes())
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", buf.getvalue(), "application/zip")})
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    rrd, _, _ = _recording(db_factory, migrated, r.json()["session_id"], tmp_path)
    Y_true = np.asarray(truth["locations"][0]["flange_from_cam"]["matrix"])
    B_true = np.asarray(truth["base_from_board"]["matrix"])
    flange_true = {s["stop"]: np.asarray(s["base_from_flange_true"]["matrix"]) for s in truth["robot"]["stops"]}
    Y = _transform(rrd, "/robot/flange/LOC1", None)
    np.testing.assert_allclose(np.reshape(rrd.static("/robot/flange/LOC1", "flange_from_cam"), (4, 4))[:3, :3],
                               Y[:3, :3], atol=1e-6)
    stops = sorted(flange_true)
    for stop in (stops[0], stops[len(stops) // 2]):
        cam = _transform(rrd, "/robot/flange", int(stop)) @ Y
        cam_true = flange_true[stop] @ Y_true
        assert np.linalg.norm(cam[:3, 3] - cam_true[:3, 3]) < 3.0, stop
        assert rotation_angle_deg(cam[:3, :3], cam_true[:3, :3]) < 0.2, stop
    # the camera moves between the stops; the board stays where the hand-eye puts it
    moved = _transform(rrd, "/robot/flange", int(stops[0]))[:3, 3] - _transform(rrd, "/robot/flange",
                                                                                int(stops[-1]))[:3, 3]
    assert np.linalg.norm(moved) > 50.0
    B = _transform(rrd, "/robot/boards/LOC1", None)
    assert np.linalg.norm(B[:3, 3] - B_true[:3, 3]) < 3.0 and rotation_angle_deg(B[:3, :3], B_true[:3, :3]) < 0.2
    assert rrd.static("/robot/boards/LOC1/mesh", "Mesh3D:vertex_positions")
    texts = str([c.to_record_batch().to_pydict() for c in rrd.blueprint_chunks])
    assert "Robot base frame (eye-in-hand: the camera on the flange)" in texts


def _blueprint_columns(rrd: Rrd) -> dict[str, dict[str, list]]:
    """The blueprint's entities: entity path → column name → its values (every row)."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in rrd.blueprint_chunks:
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            out[chunk.entity_path][name] += [v for v in batch.column(name).to_pylist() if v is not None]
    return out


def test_twelve_locations_label_legend_and_pause(migrated, db_factory, tmp_path) -> None:
    """A 12-location session: only the selected camera's label is drawn (all twelve keep it for hover), every
    location has its series in both charts, whose legend is on and whose share of the column grows for twelve
    legend lines, and the timeline opens paused with the time panel collapsed to its one row."""
    from bench.fixtures import stored_session

    sid = stored_session(migrated, 12, 3, width=96, height=72)
    rrd, _, _ = _recording(db_factory, migrated, sid, tmp_path)
    labels = [f"LOC{i + 1}" for i in range(12)]
    shown = {lb: rrd.static(f"/world/locations/{lb}", "Points3D:show_labels") for lb in labels}
    assert {lb for lb, s in shown.items() if s == [True]} == {"LOC1"}, shown  # LOC1, the reference, is selected
    for lb in labels:
        assert rrd.static(f"/world/locations/{lb}", "Points3D:labels") == [lb]
        for metric in ("rms_px", "delta_y_mm"):
            assert rrd.static(f"/metrics/{metric}/{lb}", "SeriesLines:names") == [lb]
            assert len(rrd.columns[f"/metrics/{metric}/{lb}"]["Scalars:scalars"]) == 3
    bp = _blueprint_columns(rrd)
    charts = {cols["ViewBlueprint:display_name"][0][0]: name for name, cols in bp.items()
              if cols.get("ViewBlueprint:class_identifier") == [["TimeSeries"]]}
    assert set(charts) == {"Reprojection RMS per view (px)", "Δy per view (mm)"}
    for view in charts.values():
        assert bp[f"{view}/PlotLegend"]["PlotLegend:visible"] == [[True]]
    chart_tabs = next(name for name, cols in bp.items() if sorted(cols.get("ContainerBlueprint:contents", [[]])[0])
                      == sorted(v.lstrip("/") for v in charts.values()))
    column = next(cols for cols in bp.values() if chart_tabs.lstrip("/") in cols.get("ContainerBlueprint:contents",
                                                                                     [[]])[0])
    images_share, charts_share = column["ContainerBlueprint:row_shares"][0]
    assert charts_share / (images_share + charts_share) >= 0.75  # 2 : 3 (0.6) for up to six locations
    panel = bp["/time_panel"]
    assert panel["TimePanelBlueprint:play_state"] == [[PlayState.Paused.value]]
    assert panel["TimePanelBlueprint:state"] == [[PanelState.Collapsed.value]]
    assert panel["TimePanelBlueprint:timeline"] == [["stop"]]
