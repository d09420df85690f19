"""A new camera-model format is one registry entry: registered in a test, it is detected, imported as a
location's `LOCx/calibration.*` file, offered by the API's download and upload and by the CLI's --to and
--format, and listed in the OpenAPI schema; unregistered, all of them refuse it again."""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tests.sessions_support import wait_for_job
from vantage.cli.main import cli
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel, ViewPose
from vantage.core.formats import detect_format, read_model, write_model
from vantage.core.formats.registry import NO, SURE, FileFormat, Probe, format_names, get_format, register, unregister
from vantage.services.manifest import CALIBRATION_SUFFIXES
from vantage.settings import Settings, get_settings

MAGIC = "vantage-test-model 1\n"
BOARD = Board(11, 8, 15.0)


def _read(text: str, *, length_unit: str | None, camera: str | None) -> CameraModel:
    if not text.startswith(MAGIC):
        raise ValueError("not a test model")
    return get_format("opencv").read(text[len(MAGIC):], length_unit=length_unit, camera=camera)


def _write(model: CameraModel, *, variant: str | None, length_unit: str, board: Board | None,
           camera_name: str | None, **options: object) -> str:
    return MAGIC + get_format("opencv").write(model, variant="json", length_unit=length_unit, board=board,
                                              camera_name=camera_name)


#: OpenCV's JSON behind a first line of its own: no other sniffer recognises it (not JSON, not YAML).
TEST_FORMAT = FileFormat(
    "vtest", "a throwaway test format", read=_read, write=_write,
    sniff=lambda p: SURE if p.text.startswith(MAGIC) else NO,
    media_type="application/x-vantage-test", suffixes=(".vcam",), cannot_carry="nothing")


@pytest.fixture
def registered() -> Iterator[FileFormat]:
    register(TEST_FORMAT)
    yield TEST_FORMAT
    if TEST_FORMAT.name in format_names():  # the test may have unregistered it already
        unregister(TEST_FORMAT.name)


def _model(d_mm: float) -> CameraModel:
    """A 1280×960 px model with 4 views of the board, the camera `d_mm` further along x."""
    views = [ViewPose(f"0{i}", np.array([0.1 * i, -0.2, 0.05]), np.array([-80.0 - d_mm, -60.0, 500.0 + 20 * i]))
             for i in range(1, 5)]
    return CameraModel(fx=1400.0, fy=1400.0, cx=639.5, cy=479.5, dist=np.zeros(5), dist_model="k1k2p1p2k3",
                       image_size=(1280, 960), views=views)


def _zip(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def _session_zip() -> bytes:
    manifest = {"format": "vantage-session/1", "name": "vtest session",
                "board": {"cols": BOARD.cols, "rows": BOARD.rows, "square_mm": BOARD.square_mm},
                "camera": {"name": "cam", "width_px": 1280, "height_px": 960},
                "analysis": {"intrinsics": "per_location"},
                "locations": [{"label": "LOC1", "d_mm": 0, "reference": True}, {"label": "LOC2", "d_mm": 400}]}
    return _zip({"session.json": json.dumps(manifest).encode(),
                 "LOC1/calibration.vcam": write_model(_model(0), "vtest", board=BOARD).encode(),
                 "LOC2/calibration.vcam": write_model(_model(400), "vtest", board=BOARD).encode()})


def test_the_built_in_formats_are_detected_as_before() -> None:
    """Each built-in writer's output is detected as its own format (the sniffers' order is the registry's)."""
    model = _model(0)
    for fmt, kinds in {"opencv": ("yaml", "xml", "json"), "matlab": ("json", "csv"), "ros": (None,),
                       "mrcal": (None,)}.items():
        for kind in kinds:
            assert detect_format(write_model(model, fmt, kind=kind)) == fmt, (fmt, kind)
    k1k2p1p2 = CameraModel(fx=1400.0, fy=1400.0, cx=639.5, cy=479.5, dist=np.zeros(4), dist_model="k1k2p1p2",
                           image_size=(1280, 960))
    assert detect_format(write_model(k1k2p1p2, "kalibr")) == "kalibr"
    assert detect_format(write_model(model, "opencv"), "x.cameramodel") == "mrcal"  # the suffix is mrcal's alone
    assert Probe("%YAML:1.0\n", None).head.startswith("%YAML")


def test_a_registered_format_is_read_written_and_detected(registered: FileFormat) -> None:
    text = write_model(_model(0), "vtest")
    assert detect_format(text) == "vtest"
    back = read_model(text.encode())
    assert back.fx == 1400.0 and len(back.views) == 4


def test_a_new_format_is_one_registry_entry_api_cli_and_manifest(
        registered: FileFormat, client, migrated: Settings, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    # The import layout takes LOCx/calibration.vcam, and the job reads it by sniffing.
    archive = _session_zip()
    response = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", archive, "application/zip")})
    assert response.status_code == 202, response.text
    job = wait_for_job(client, response.json()["job_url"])
    assert job["status"] == "done", job
    sid = response.json()["session_id"]
    report = client.get(f"/api/v1/sessions/{sid}/report").json()
    assert [loc["calibration"]["source_format"] for loc in report["locations"]] == ["vtest", "vtest"]

    # The API's download offers it, with its media type and suffix, and the page lists it.
    url = f"/api/v1/sessions/{sid}/locations/LOC2/calibration"
    download = client.get(url, params={"format": "vtest"})
    assert download.status_code == 200, download.text
    assert download.headers["content-type"].startswith("application/x-vantage-test")
    assert download.headers["content-disposition"].endswith('-LOC2-vtest.vcam"')
    assert read_model(download.content, "vtest").views[0].tvec_mm[0] == pytest.approx(-480.0)
    assert 'data-format="vtest"' in client.get(f"/sessions/{sid}").text
    # ... and its upload takes it by name.
    added = client.post(f"/api/v1/sessions/{sid}/locations", data={"label": "LOC3", "d_mm": "800",
                                                                  "format": "vtest"},
                        files={"file": ("c.vcam", write_model(_model(800), "vtest", board=BOARD).encode())})
    assert added.status_code == 201, added.text
    schema = client.get("/openapi.json").json()
    param = next(p for p in schema["paths"]["/api/v1/sessions/{session_id}/locations/{label}/calibration"]["get"]
                 ["parameters"] if p["name"] == "format")
    assert "vtest" in json.dumps(param["schema"])

    # The CLI: convert --to, and export --format.
    src = tmp_path / "in.yml"
    write_model(_model(0), "opencv", src)
    result = CliRunner().invoke(cli, ["convert", str(src), str(tmp_path / "out.vcam"), "--to", "vtest"])
    assert result.exit_code == 0, result.output
    assert detect_format((tmp_path / "out.vcam").read_bytes()) == "vtest"
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(migrated.data_dir))
    if migrated.database_url:
        monkeypatch.setenv("VANTAGE_DATABASE_URL", migrated.database_url)
    else:
        monkeypatch.delenv("VANTAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    try:
        exported = CliRunner().invoke(cli, ["export", str(sid), "LOC1", "--format", "vtest"])
    finally:
        get_settings.cache_clear()
    assert exported.exit_code == 0, exported.output
    assert exported.output.startswith(MAGIC)

    # Unregistered, every one of them refuses it, naming the formats there are.
    unregister("vtest")
    assert 'data-format="vtest"' not in client.get(f"/sessions/{sid}").text
    refused = client.get(url, params={"format": "vtest"})
    assert refused.status_code == 422 and "opencv" in json.dumps(refused.json())
    result = CliRunner().invoke(cli, ["convert", str(src), str(tmp_path / "again.vcam"), "--to", "vtest"])
    assert result.exit_code == 2 and "'vtest' is not one of" in result.output
    assert ".vcam" not in CALIBRATION_SUFFIXES
    again = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", archive, "application/zip")})
    assert again.status_code == 422 and "LOC1/calibration.vcam" in again.json()["detail"], again.text
