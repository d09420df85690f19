"""`vantage convert`: files in, files out, what is not carried, and one-line errors naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tests.conftest import shared_path
from vantage.cli.main import cli
from vantage.core.formats import read_model

LEFT = ("datasets", "opencv-left", "left_intrinsics.yml")


def run(*args: str | Path) -> object:
    return CliRunner().invoke(cli, ["convert", *map(str, args)])


def test_opencv_sample_to_matlab_json_in_mm(tmp_path: Path) -> None:
    src = shared_path(*LEFT)
    out = tmp_path / "left.json"
    result = run(src, out, "--to", "matlab", "--length-unit", "m")
    assert result.exit_code == 0, result.output
    struct = json.loads(out.read_text())
    original = read_model(src, length_unit="m")
    assert struct["WorldUnits"] == "mm"
    assert struct["K"][0][2] == pytest.approx(original.cx + 1.0, rel=1e-15)  # MATLAB's (1, 1) origin
    np.testing.assert_allclose(struct["TranslationVectors"][0], original.views[0].tvec_mm, rtol=1e-12)
    assert np.linalg.norm(struct["TranslationVectors"][0]) > 100.0  # mm, not the file's 0.4 m
    assert "not carried by OUT" in result.output and "overall RMS reprojection error" in result.output


def test_json_summary_lists_what_the_target_cannot_carry(tmp_path: Path) -> None:
    result = run(shared_path(*LEFT), tmp_path / "left.yaml", "--to", "ros", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["views"] == 13 and summary["to"] == "ros"
    assert summary["not_carried"] == ["overall RMS reprojection error", "13 per-view extrinsics",
                                      "board geometry (board_width 9, board_height 6, square_size 0.025 mm)"]
    assert read_model(tmp_path / "left.yaml").fx == summary["fx"]


def test_a_chain_through_every_format_keeps_the_intrinsics(tmp_path: Path) -> None:
    src = shared_path(*LEFT)
    steps = [("mrcal", "a.cameramodel"), ("ros", "b.yaml"), ("matlab", "c.csv"), ("opencv", "d.xml")]
    current = src
    for fmt, name in steps:
        nxt = tmp_path / name
        result = run(current, nxt, "--to", fmt)  # each input's format is detected from its content
        assert result.exit_code == 0, (fmt, result.output)
        current = nxt
    assert current.read_text().startswith("<?xml")
    a, b = read_model(src), read_model(current)
    np.testing.assert_allclose([b.fx, b.fy, b.cx, b.cy, *b.dist], [a.fx, a.fy, a.cx, a.cy, *a.dist], rtol=1e-12)


def test_a_coefficient_the_target_lacks_is_an_error_naming_out(tmp_path: Path) -> None:
    out = tmp_path / "chain.yaml"
    result = run(shared_path(*LEFT), out, "--to", "kalibr")
    assert result.exit_code != 0
    assert result.output.strip().splitlines() == [
        f"Error: {out}: Kalibr radtan cannot carry distortion coefficient(s) k3=0.238392 of model k1k2p1p2k3; "
        "it carries only k1 k2 p1 p2"
    ]
    assert not out.exists()


def test_missing_and_undetectable_inputs_name_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.yml"
    result = run(missing, tmp_path / "x.yaml", "--to", "ros")
    assert result.exit_code != 0 and f"{missing}: cannot be read" in result.output
    odd = tmp_path / "odd.txt"
    odd.write_text("hello: world\n")
    result = run(odd, tmp_path / "x.yaml", "--to", "ros")
    assert result.exit_code != 0
    assert "odd.txt: could not tell its camera-model format" in result.output and "--from" in result.output


def test_a_field_error_names_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "cam.yaml"
    bad.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, "
                   "0, 0, 1]}\ndistortion_model: equidistant\ndistortion_coefficients: {rows: 1, cols: 4, "
                   "data: [0, 0, 0, 0]}\n")
    result = run(bad, tmp_path / "x.json", "--to", "opencv")
    assert result.exit_code != 0
    assert "cam.yaml: ROS camera_info file: field 'distortion_model' is 'equidistant'" in result.output


def test_matlab_world_units_conflict_with_length_unit(tmp_path: Path) -> None:
    mat = tmp_path / "m.json"
    assert run(shared_path(*LEFT), mat, "--to", "matlab", "--length-unit", "m").exit_code == 0
    result = run(mat, tmp_path / "back.yml", "--to", "opencv", "--length-unit", "m")
    assert result.exit_code != 0 and "'WorldUnits' says 'mm'" in result.output
    result = run(mat, tmp_path / "back.yml", "--to", "opencv", "--out-length-unit", "m")
    assert result.exit_code == 0, result.output
    back = read_model(tmp_path / "back.yml", length_unit="m")
    original = read_model(shared_path(*LEFT), length_unit="m")
    np.testing.assert_allclose(back.views[4].tvec_mm, original.views[4].tvec_mm, rtol=1e-12)


def test_kalibr_camera_option(tmp_path: Path) -> None:
    src = tmp_path / "camchain.yaml"
    src.write_text("cam0:\n  camera_model: pinhole\n  intrinsics: [458.6, 457.3, 367.2, 248.4]\n"
                   "  distortion_model: radtan\n  distortion_coeffs: [-0.28, 0.07, 0.0002, 0.00002]\n"
                   "  resolution: [752, 480]\ncam1:\n  camera_model: pinhole\n"
                   "  intrinsics: [457.6, 456.1, 380.0, 255.2]\n"
                   "  distortion_model: radtan\n  distortion_coeffs: [-0.28, 0.07, -0.0001, -0.00003]\n"
                   "  resolution: [752, 480]\n")
    assert run(src, tmp_path / "o.yml", "--to", "opencv").exit_code != 0
    result = run(src, tmp_path / "o.yml", "--to", "opencv", "--camera", "cam1")
    assert result.exit_code == 0, result.output
    assert read_model(tmp_path / "o.yml").fx == 457.6
