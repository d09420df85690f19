"""Calibration files as other tools really write them (tests/data/formats/, synthetic files of those
layouts): refused where Vantage would misread them, read where it can, and nothing dropped silently."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from tests.conftest import shared_path
from vantage.cli.main import cli
from vantage.core.formats import _yaml, detect_format, differences, read_model, write_model
from vantage.core.formats.opencv import modern_keys
from vantage.errors import InvalidInputError

DATA = Path(__file__).parent / "data" / "formats"


def test_opencv_tutorial_fisheye_output_is_refused_naming_the_field() -> None:
    # Read as pinhole, its k1..k4 would be taken for k1 k2 p1 p2.
    with pytest.raises(InvalidInputError, match="'fisheye_model' is 1.*fisheye"):
        read_model(DATA / "opencv_tutorial_fisheye.yml")
    text = (DATA / "opencv_tutorial_fisheye.yml").read_text().replace("fisheye_model: 1", "fisheye_model: 0")
    model = read_model(text.encode(), "opencv")  # the tutorial's pinhole output (nr_of_frames) reads
    # flags 14: zero tangential distortion, 4 coefficients
    assert model.dist_model == "k1k2" and len(model.views) == 3 and model.image_size == (1280, 720)


def test_opencv_tutorial_layout_before_3_0_is_read() -> None:
    path = DATA / "opencv_tutorial_old.xml"
    assert detect_format(path.read_bytes(), path.name) == "opencv"
    model = read_model(path)
    assert model.fx == pytest.approx(535.91573396163199) and model.cy == pytest.approx(235.57082909788173)
    assert model.image_size == (640, 480) and model.rms_px == pytest.approx(0.392590982509533)
    assert model.dist[4] == pytest.approx(0.23839153080878486) and model.dist_model == "k1k2p1p2k3"
    assert len(model.views) == 2 and model.views[1].rms_px == pytest.approx(1.18204820)
    from vantage.core.formats import read_file_board

    board = read_file_board(path.read_bytes(), "opencv")
    assert board is not None and (board.cols, board.rows, board.square_mm) == (9, 6, 25.0)


def test_modern_keys_leaves_a_modern_file_alone_and_renames_only_keys() -> None:
    text = (shared_path("datasets", "opencv-left") / "left_intrinsics.yml").read_text()
    assert modern_keys(text) == text
    old = "%YAML:1.0\nimage_Width: 640\nnote: \"image_Width is a key\"\n"
    assert modern_keys(old) == "%YAML:1.0\nimage_width: 640\nnote: \"image_Width is a key\"\n"


def test_opencv_stereo_files_are_refused_saying_what_they_are() -> None:
    with pytest.raises(InvalidInputError, match="stereo intrinsics file .M1 D1 M2 D2"):
        read_model(DATA / "opencv_stereo_intrinsics.yml")
    extr = "%YAML:1.0\nR: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [1,0,0,0,1,0,0,0,1]\n" \
           "T: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [-3.3, 0, 0]\n" \
           "Q: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n   data: [1,0,0,0,0,1,0,0,0,0,0,1,0,0,1,0]\n"
    with pytest.raises(InvalidInputError, match="stereo extrinsics file"):
        read_model(extr.encode(), "opencv")


def _rectify_maps(model):
    return cv2.initUndistortRectifyMap(model.K, model.dist, model.rectification_or_identity(),
                                       model.projection_or_own()[:, :3], model.image_size, cv2.CV_32FC1)


def test_ros_to_ros_carries_r_p_and_the_name(tmp_path: Path) -> None:
    src = DATA / "ros_stereo_left.yaml"
    model = read_model(src)
    assert model.camera_name == "narrow_stereo/left"
    assert model.rectification is not None and model.rectification[0, 1] == pytest.approx(0.01873)
    assert model.projection is not None and model.projection[0, 0] == pytest.approx(365.31232)
    out = tmp_path / "out.yaml"
    res = CliRunner().invoke(cli, ["convert", str(src), str(out), "--to", "ros", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["not_carried"] == []
    again = read_model(out)
    written = _yaml.loads(out.read_text(), "out")
    assert written["camera_name"] == "narrow_stereo/left"
    for a, b in zip(_rectify_maps(model), _rectify_maps(again), strict=True):
        assert np.abs(a - b).max() == 0.0  # rectified pixels do not move
    # What dropping them would do (the old behaviour): rectified pixels move by tens of px.
    plain = read_model(out)
    plain.rectification = plain.projection = None
    shift = max(float(np.abs(a - b).max()) for a, b in zip(_rectify_maps(model), _rectify_maps(plain), strict=True))
    assert shift > 20


def test_ros_to_other_formats_reports_r_p_and_the_name_as_dropped(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["convert", str(DATA / "ros_stereo_left.yaml"), str(tmp_path / "o.yml"),
                                   "--to", "opencv", "--json"])
    assert res.exit_code == 0, res.output
    lost = json.loads(res.output)["not_carried"]
    assert any(x.startswith("rectification matrix R") for x in lost)
    assert any(x.startswith("projection matrix P") for x in lost)
    assert "camera name 'narrow_stereo/left'" in lost
    table = CliRunner().invoke(cli, ["convert", str(DATA / "ros_stereo_left.yaml"), str(tmp_path / "o.yml"),
                                     "--to", "mrcal"])
    assert "not carried by OUT" in table.output and "rectification matrix R" in table.output


def test_ros_monocular_file_to_opencv_drops_nothing(tmp_path: Path) -> None:
    # R = I and P = [K | 0] are what every format implies: not reported as lost.
    res = CliRunner().invoke(cli, ["convert", str(DATA / "ros_no_model.yaml"), str(tmp_path / "o.yml"),
                                   "--to", "opencv", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["not_carried"] == ["camera name 'mv_25000432'"]


def test_ros_rational_polynomial_with_five_coefficients_reads_as_ros_does() -> None:
    model = read_model(DATA / "ros_rational5.yaml")
    assert model.dist_model == "rational" and model.dist.size == 8
    assert model.dist[:5].tolist() == [-0.291, 0.0832, 0.00041, -0.00022, -0.0101]
    assert not np.any(model.dist[5:])
    text = (DATA / "ros_rational5.yaml").read_text().replace("cols: 5", "cols: 6").replace("-0.0101]", "-0.0101, 0.1]")
    with pytest.raises(InvalidInputError, match="distortion_coefficients"):
        read_model(text.encode(), "ros")


def test_ros_without_distortion_model_is_plumb_bob() -> None:
    path = DATA / "ros_no_model.yaml"
    assert detect_format(path.read_bytes(), path.name) == "ros"
    model = read_model(path)
    assert model.dist_model == "k1k2p1p2k3" and model.dist[0] == pytest.approx(-0.28340811)


def test_mrcal_legacy_lens_model_key() -> None:
    path = DATA / "mrcal_legacy.cameramodel"
    assert detect_format(path.read_bytes()) == "mrcal"  # also without the file name
    model = read_model(path)
    assert model.dist_model == "rational" and model.image_size == (4000, 2200)
    assert model.fx == pytest.approx(1761.181055) and model.dist[7] == pytest.approx(0.4816226343)


def test_kalibr_output_names_its_rostopic() -> None:
    model = read_model(DATA / "ros_no_model.yaml")
    text = write_model(model, "kalibr")
    chain = _yaml.loads(text, "kalibr")
    assert chain["cam0"]["rostopic"] == "/cam0/image_raw"
    assert differences(model, read_model(text.encode(), "kalibr"))[-1] == "camera name 'mv_25000432'"
