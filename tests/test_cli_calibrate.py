"""`vantage calibrate` through click's CliRunner: real images, correspondences files, bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from tests.conftest import shared_path
from vantage.cli.main import cli
from vantage.core.board import Board

BOARD = Board(9, 6, 25.0)


def _left() -> list[str]:
    return [str(p) for p in sorted(shared_path("datasets", "opencv-left").glob("left*.jpg"))]


def test_calibrate_real_images_json() -> None:
    res = CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25",
                                   "--fix-aspect-ratio", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    for key in ("fx", "fy", "cx", "cy", "skew", "dist", "dist_model", "rms_px", "image_size", "views", "std",
                "verdict", "not_found"):
        assert key in doc
    assert doc["image_size"] == [640, 480] and len(doc["views"]) == 13 and doc["not_found"] == []
    assert doc["fx"] == doc["fy"] and abs(doc["fx"] - 535.9) < 0.01 * 535.9
    v = doc["views"][0]
    assert v["name"] == "left01" and len(v["rvec"]) == 3 and len(v["tvec"]) == 3
    R = cv2.Rodrigues(np.array(v["rvec"]))[0]
    assert abs(v["delta_y_mm"] + 2 * BOARD.width_mm * R[1, 0]) < 1e-6  # DESIGN.md: Δy = −2W·R[1,0]
    assert set(doc["verdict"]["checks"]) >= {"rms_px", "conf_fx", "conf_cx", "coverage", "n_views"}
    assert np.array(doc["verdict"]["coverage_counts"]).shape == (10, 10)


def test_exclude_and_table_output() -> None:
    res = CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25",
                                   "--exclude", "left02.jpg", "--exclude", "left03", "--model", "k1k2"])
    assert res.exit_code == 0, res.output
    assert "11 views" in res.output and "verdict:" in res.output and "left02 " not in res.output


def test_not_an_image_names_the_file(tmp_path: Path) -> None:
    fake = tmp_path / "fake.jpg"
    fake.write_text("this is a text file, not a photo\n")
    res = CliRunner().invoke(cli, ["calibrate", *_left()[:3], str(fake), "--board", "9x6", "--square-mm", "25"])
    assert res.exit_code != 0
    assert "fake.jpg: not an image" in res.output and len(res.output.strip().splitlines()) == 1


def test_board_size_matching_no_image_fails(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["calibrate", *_left()[:3], "--board", "7x5", "--square-mm", "25"])
    assert res.exit_code != 0 and "7x5" in res.output and "none of the 3 images" in res.output


def test_a_view_without_the_board_is_reported_not_fatal(tmp_path: Path) -> None:
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    images = [shutil.copy(p, tmp_path) for p in _left()[:5]]
    res = CliRunner().invoke(cli, ["calibrate", *images, str(blank), "--board", "9x6", "--square-mm", "25",
                                   "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["not_found"][0]["name"] == "blank" and doc["not_found"][0]["reason"] == "not_found"
    assert len(doc["views"]) == 5


def _correspondences(tmp_path: Path, views: list[dict], **extra: object) -> Path:
    path = tmp_path / "corr.json"
    doc = {"image_size": [640, 480], "board": {"cols": 9, "rows": 6, "square_mm": 25.0}, "views": views}
    path.write_text(json.dumps({"corner_order": "as_given", **doc, **extra}))
    return path


def _synthetic_views(n: int) -> list[dict]:
    rng = np.random.default_rng(0)
    K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
    out = []
    for i in range(n):
        rvec = rng.normal(0, 0.3, 3)
        tvec = np.array([-100, -60, 500.0]) + rng.normal(0, 30, 3)
        p = cv2.projectPoints(BOARD.object_points(), rvec, tvec, K, None)[0].reshape(-1, 2)
        out.append({"name": f"{i:02d}", "image_points": (p + rng.normal(0, 0.05, p.shape)).tolist()})
    return out


def test_correspondences_file(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(_correspondences(tmp_path,
                                   _synthetic_views(8))), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert abs(doc["fx"] - 700) < 3 and len(doc["views"]) == 8 and doc["views"][0]["delta_y_mm"] is not None


def test_correspondences_nan_and_wrong_count_fail_with_the_view_named(tmp_path: Path) -> None:
    views = _synthetic_views(3)
    views[1]["image_points"][4][0] = float("nan")
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(_correspondences(tmp_path, views))])
    assert res.exit_code != 0 and "corr.json" in res.output and "'01'" in res.output and "NaN" in res.output
    views = _synthetic_views(3)
    views[2]["image_points"] = views[2]["image_points"][:50]
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(_correspondences(tmp_path, views))])
    assert res.exit_code != 0 and "'02' has 50 image points, board 9x6 needs 54" in res.output


def test_exclude_naming_no_image_is_an_error_and_excluded_images_are_never_read(tmp_path: Path) -> None:
    images = [shutil.copy(p, tmp_path) for p in _left()[:6]]
    res = CliRunner().invoke(cli, ["calibrate", *images, "--board", "9x6", "--square-mm", "25", "--exclude", "left99"])
    assert res.exit_code != 0 and "--exclude left99: no such image" in res.output and "left01" in res.output
    # An image of another size no longer aborts the command once it is excluded (it is not even read).
    odd = tmp_path / "odd.png"
    cv2.imwrite(str(odd), cv2.resize(cv2.imread(images[0], 0), (320, 240)))
    refused = CliRunner().invoke(cli, ["calibrate", *images, str(odd), "--board", "9x6", "--square-mm", "25"])
    assert refused.exit_code != 0 and "different image sizes" in refused.output
    res = CliRunner().invoke(cli, ["calibrate", *images, str(odd), "--board", "9x6", "--square-mm", "25",
                                   "--exclude", "odd.png", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["excluded"] == ["odd"] and len(doc["views"]) == 6


def test_exclude_in_a_correspondences_file_names_the_missing_view(tmp_path: Path) -> None:
    path = _correspondences(tmp_path, _synthetic_views(4))
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(path), "--exclude", "07"])
    assert res.exit_code != 0 and "--exclude 07: no such view" in res.output
    ok = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(path), "--exclude", "01", "--json"])
    assert ok.exit_code == 0 and json.loads(ok.output)["excluded"] == ["01"]


def test_help_shows_the_correspondences_format() -> None:
    res = CliRunner().invoke(cli, ["calibrate", "--help"])
    assert res.exit_code == 0
    for text in ('"image_size": [width, height]', '"image_points": [[u, v], ...]', '"corner_order"',
                 "canonical order", '"as_given"'):
        assert text in res.output, text


def _sb_views(tmp_path: Path, with_image: bool) -> list[dict]:
    """Views with OpenCV SB's corners of the real images, in SB's own order."""
    views = []
    for p in _left():
        ok, c = cv2.findChessboardCornersSB(cv2.imread(p, 0), (9, 6), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        assert ok
        view = {"name": Path(p).stem, "image_points": c.reshape(-1, 2).tolist()}
        if with_image:
            view["image"] = shutil.copy(p, tmp_path)
        views.append(view)
    return views


def test_correspondences_get_the_canonical_order_of_the_detector(tmp_path: Path) -> None:
    detected = json.loads(CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25",
                                                   "--json"]).output)
    dy = {v["name"]: v["delta_y_mm"] for v in detected["views"]}
    given = _sb_views(tmp_path, with_image=True)
    doc = {"image_size": [640, 480], "board": {"cols": 9, "rows": 6, "square_mm": 25.0}, "views": given}
    (tmp_path / "sb.json").write_text(json.dumps(doc))
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(tmp_path / "sb.json"), "--json"])
    assert res.exit_code == 0, res.output
    for v in json.loads(res.output)["views"]:
        # SB's corners are refined otherwise and the intrinsics differ a little: Δy agrees to 1.5 mm (0.7 mm
        # seen); a flipped view is off by 2|Δy|, ≥ 28 mm on these views
        assert v["delta_y_mm"] == pytest.approx(dy[v["name"]], abs=1.5), v["name"]
    # Taken as given, SB's order flips Δy where it starts at the other end of the board.
    (tmp_path / "as_given.json").write_text(json.dumps({**doc, "corner_order": "as_given"}))
    raw = json.loads(CliRunner().invoke(cli, ["calibrate", "--correspondences", str(tmp_path / "as_given.json"),
                                              "--json"]).output)
    flipped = [v["name"] for v in raw["views"] if np.sign(v["delta_y_mm"]) != np.sign(dy[v["name"]])]
    assert flipped, "SB's order equals the canonical one on every view: this test no longer shows the flip"


def test_correspondences_of_a_colour_ordered_board_without_images_are_refused(tmp_path: Path) -> None:
    doc = {"image_size": [640, 480], "board": {"cols": 9, "rows": 6, "square_mm": 25.0},
           "views": _sb_views(tmp_path, with_image=False)}
    (tmp_path / "c.json").write_text(json.dumps(doc))
    res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(tmp_path / "c.json")])
    assert res.exit_code != 0
    assert "needs the image" in res.output and '"image": "FILE"' in res.output and '"as_given"' in res.output


def test_correspondences_of_a_square_board_are_ordered_from_the_points(tmp_path: Path) -> None:
    board = Board(7, 7, 20.0)
    K = np.array([[700.0, 0, 320], [0, 700, 240], [0, 0, 1]])
    rng = np.random.default_rng(3)
    views, turned = [], []
    for i in range(6):
        p = cv2.projectPoints(board.object_points(), rng.normal(0, 0.2, 3), np.array([-60, -60, 450.0]), K,
                              None)[0].reshape(-1, 2)
        views.append({"name": f"{i:02d}", "image_points": p.tolist()})
        turned.append({"name": f"{i:02d}", "image_points": np.rot90(p.reshape(7, 7, 2)).reshape(-1, 2).tolist()})
    out = []
    for vs in (views, turned):
        path = tmp_path / "sq.json"
        path.write_text(json.dumps({"image_size": [640, 480], "board": {"cols": 7, "rows": 7, "square_mm": 20.0},
                                    "views": vs}))
        res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(path), "--json"])
        assert res.exit_code == 0, res.output
        out.append([v["delta_y_mm"] for v in json.loads(res.output)["views"]])
    assert out[0] == pytest.approx(out[1], abs=1e-6)  # a quarter-turned labelling gives the same Δy


def test_rational_model_on_ordinary_data_warns_that_it_is_degenerate() -> None:
    res = CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25", "--model",
                                   "rational", "--json"])
    assert res.exit_code == 0, res.output
    warnings = json.loads(res.output)["verdict"]["warnings"]
    degenerate = [w for w in warnings if "σ larger than their value" in w]
    assert len(degenerate) == 1 and "try the simpler model k1k2p1p2k3" in degenerate[0] and "k5" in degenerate[0]
    plain = CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25", "--json"])
    assert not [w for w in json.loads(plain.output)["verdict"]["warnings"] if "σ larger" in w]  # p2 ≈ 0 is fine


@pytest.mark.slow  # set-up > 3 CPU-s (the edit loop's budget); `make test` and CI run it
def test_board_declared_one_row_short_is_named(tmp_path: Path) -> None:
    res = CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "8x6", "--square-mm", "25", "--json"])
    assert res.exit_code == 0, res.output
    warnings = json.loads(res.output)["verdict"]["warnings"]
    assert any("likely has 9x6 inner corners" in w for w in warnings), warnings
    none = CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x5", "--square-mm", "25"])
    assert none.exit_code != 0 and "likely has 9x6 inner corners" in none.output
def test_resampled_sigma_on_real_images_and_resample_off() -> None:
    """On OpenCV's left*.jpg the leave-one-view-out jackknife σ is larger than the analytic σ (the analytic
    one is optimistic on real data), and the verdict's σ checks then use it and say so."""
    res = CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    rs = doc["std_resampled"]
    assert rs["method"] == "jackknife" and rs["n"] == len(_left()) == rs["n_views"]  # ≤ 20 views: delete-one
    for key in ("fx", "fy", "cx", "cy"):
        assert rs[key] > doc["std"][key], key
        assert "resampled σ, larger than the analytic" in doc["verdict"]["checks"][f"conf_{key}"]["message"]
    assert doc["verdict"]["checks"]["conf_cx"]["value"] == pytest.approx(3 * rs["cx"] / doc["cx"])
    grouped = json.loads(CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25",
                                                  "--resample", "5", "--json"]).output)
    assert grouped["std_resampled"]["n"] == 5
    off = json.loads(CliRunner().invoke(cli, ["calibrate", *_left(), "--board", "9x6", "--square-mm", "25",
                                              "--resample", "0", "--json"]).output)
    assert off["std_resampled"] is None
    assert "(3σ, analytic σ)" in off["verdict"]["checks"]["conf_fx"]["message"]
