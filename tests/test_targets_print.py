"""Kalibr target files read as Vantage targets, and the printable SVG: rasterised here (its rects and
circles, at a known scale) and read back by OpenCV, so the print is the declared board (ids, corner
positions in mm, origin); the CLI command and the API route serve it."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from vantage.cli.main import cli
from vantage.core.board import Board
from vantage.core.targets import AprilGrid, Charuco, CircleGrid, detect_charuco
from vantage.core.targets.kalibr import read_target
from vantage.core.targets.svg import target_svg
from vantage.errors import InvalidInputError

PX_PER_MM = 8.0
NS = "{http://www.w3.org/2000/svg}"


def _raster(svg: str) -> tuple[np.ndarray, np.ndarray]:
    """(grey uint8 image at PX_PER_MM, page position (2,) mm of the pattern's (0, 0)) of a target SVG."""
    root = ET.fromstring(svg)
    w_mm, h_mm = (float(v) for v in root.get("viewBox").split()[2:])
    assert root.get("width") == f"{w_mm:.4f}mm" and root.get("height") == f"{h_mm:.4f}mm"
    s = 4  # supersampling
    img = np.full((int(round(h_mm * PX_PER_MM * s)), int(round(w_mm * PX_PER_MM * s))), 255, np.uint8)
    group = root.find(f"{NS}g[@id='pattern']")
    ox, oy = (float(v) for v in re.findall(r"[-\d.]+", group.get("transform")))
    k = PX_PER_MM * s
    for el in group:
        if el.tag == f"{NS}rect":
            x, y, w, h = (float(el.get(a)) for a in ("x", "y", "width", "height"))
            x0, y0 = int(round((x + ox) * k)), int(round((y + oy) * k))
            img[y0:int(round((y + oy + h) * k)), x0:int(round((x + ox + w) * k))] = 0
        else:
            cx, cy, r = (float(el.get(a)) for a in ("cx", "cy", "r"))
            cv2.circle(img, (int(round((cx + ox) * k)), int(round((cy + oy) * k))), int(round(r * k)), 0, -1)
    small = cv2.resize(img, None, fx=1 / s, fy=1 / s, interpolation=cv2.INTER_AREA)
    return cv2.GaussianBlur(small, (0, 0), 0.7), np.array([ox, oy])


def _px(points_mm: np.ndarray, origin: np.ndarray) -> np.ndarray:
    return (points_mm[:, :2] + origin) * PX_PER_MM - 0.5  # pixel centres: OpenCV's convention


def test_the_printed_charuco_board_is_read_back_as_declared() -> None:
    board = Charuco(cols=8, rows=6, square_mm=20.0, marker_mm=15.0, dictionary="DICT_4X4_50")
    svg = target_svg(board)
    assert "ChArUco 8x6 inner corners, 20 mm squares, 15 mm DICT_4X4_50 markers" in svg
    assert "pattern 180 × 140 mm" in svg
    img, origin = _raster(svg)
    o = detect_charuco(img, board)
    assert o.found and len(o.ids) == board.n_corners, o.message
    err = o.corners_px - _px(board.object_points()[o.ids], origin)
    assert np.abs(err).max() < 0.25  # px at 8 px/mm: 0.03 mm


def test_the_printed_chessboard_has_its_corners_where_declared() -> None:
    board = Board(9, 6, 12.5)
    img, origin = _raster(target_svg(board))
    ok, corners = cv2.findChessboardCorners(img, board.pattern_size)
    assert ok
    truth = _px(board.object_points(), origin)
    found = corners.reshape(-1, 2)
    if np.linalg.norm(found[0] - truth[0]) > np.linalg.norm(found[-1] - truth[0]):
        found = found[::-1]
    assert np.abs(found - truth).max() < 0.6
    # the colour rule of vantage.core.detection: the square diagonally outside corner 0 is dark
    p = np.round(truth[0] - 0.5 * board.square_mm * PX_PER_MM).astype(int)
    assert img[p[1], p[0]] < 60


def test_the_printed_aprilgrid_is_kalibrs_layout() -> None:
    grid = read_target("target_type: 'aprilgrid'\ntagCols: 4\ntagRows: 3\ntagSize: 0.04\ntagSpacing: 0.3\n")
    assert isinstance(grid, AprilGrid) and (grid.tag_cols, grid.tag_rows, grid.tag_mm) == (4, 3, 40.0)
    img, origin = _raster(target_svg(grid))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.markerBorderBits = 2  # Kalibr's tags
    d = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36H11), params)
    corners, ids, _ = d.detectMarkers(img)
    assert sorted(ids.ravel().tolist()) == list(range(12))
    height = grid.height_mm
    for c, i in zip(corners, ids.ravel(), strict=True):
        row, col = divmod(int(i), grid.tag_cols)
        # Kalibr: tag 0 at the bottom left (its frame has y up); the page has y down
        x0, y0 = col * grid.tag_mm * 1.3, height - row * grid.tag_mm * 1.3 - grid.tag_mm
        np.testing.assert_allclose(c.reshape(4, 2)[0], _px(np.array([[x0, y0]]), origin)[0], atol=1.0)


def test_kalibr_checkerboard_and_circlegrid_read_in_mm() -> None:
    b = read_target("target_type: 'checkerboard'\ntargetCols: 6\ntargetRows: 7\nrowSpacingMeters: 0.06\n"
                    "colSpacingMeters: 0.06\n")
    assert type(b) is Board and (b.cols, b.rows, b.square_mm) == (6, 7, 60.0)
    g = read_target("target_type: 'circlegrid'\ntargetCols: 4\ntargetRows: 5\nspacingMeters: 0.02\n"
                    "asymmetricGrid: True\n")
    assert isinstance(g, CircleGrid) and g.asymmetric and g.square_mm == 20.0
    img, origin = _raster(target_svg(g))
    params = cv2.SimpleBlobDetector_Params()
    params.maxArea = 1e5  # circles of 6.7 mm are ≈ 9000 px² at 8 px/mm
    ok, centres = cv2.findCirclesGrid(img, (4, 5), flags=cv2.CALIB_CB_ASYMMETRIC_GRID,
                                      blobDetector=cv2.SimpleBlobDetector_create(params))
    assert ok and len(centres) == 20
    truth = _px(g.object_points(), origin)
    found = centres.reshape(-1, 2)
    assert np.abs(found[:, None] - truth[None]).max(axis=2).min(axis=1).max() < 1.0  # each at a declared centre


@pytest.mark.parametrize(("text", "needle"), [
    ("target_type: 'chessboard'\n", "target_type must be one of aprilgrid, checkerboard, circlegrid, got 'chessboard'"),
    ("target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\n", "needs tagSpacing (missing)"),
    ("target_type: 'aprilgrid'\ntagCols: 6.5\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n",
     "tagCols must be a positive whole number, got 6.5"),
    ("target_type: 'checkerboard'\ntargetCols: 6\ntargetRows: 7\nrowSpacingMeters: 0.06\ncolSpacingMeters: 0.05\n",
     "rowSpacingMeters 0.06 and colSpacingMeters 0.05 differ"),
    ("target_type: 'checkerboard'\ntargetCols: 6\ntargetRows: 7\nrowSpacingMeters: 0.06\ncolSpacingMeters: 0.06\n"
     "tagSize: 1\n", "unknown field(s) tagSize"),
    ("target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\ntagFamily: t9\n",
     "board.family: unknown AprilTag family 't9'"),
])
def test_bad_kalibr_targets_are_named(text: str, needle: str) -> None:
    with pytest.raises(InvalidInputError) as exc:
        read_target(text, "target.yaml")
    assert needle in str(exc.value)


def test_cli_prints_the_session_board_and_the_kalibr_board(tmp_path: Path) -> None:
    (tmp_path / "target.yaml").write_text("target_type: 'checkerboard'\ntargetCols: 6\ntargetRows: 7\n"
                                          "rowSpacingMeters: 0.03\ncolSpacingMeters: 0.03\n")
    r = CliRunner().invoke(cli, ["board", str(tmp_path / "target.yaml"), "--json"])
    assert r.exit_code == 0, r.output
    assert '"square_mm": 30.0' in r.output and '"cols": 6' in r.output
    manifest = {"name": "x", "camera": {"name": "c"}, "locations": [{"label": "LOC1", "d_mm": 0}],
                "board": {"type": "charuco", "cols": 5, "rows": 4, "square_mm": 30, "marker_mm": 22,
                          "dictionary": "DICT_5X5_100"}}
    import json

    (tmp_path / "session.json").write_text(json.dumps(manifest))
    r = CliRunner().invoke(cli, ["board", str(tmp_path / "session.json"), "-o", str(tmp_path / "b.svg")])
    assert r.exit_code == 0, r.output
    assert "ChArUco 5x4 inner corners, 30 mm squares, 22 mm DICT_5X5_100 markers" in r.output
    img, _ = _raster((tmp_path / "b.svg").read_text())
    assert detect_charuco(img, Charuco(cols=5, rows=4, square_mm=30, marker_mm=22, dictionary="DICT_5X5_100")).found
    (tmp_path / "bad.yaml").write_text("target_type: 'aprilgrid'\n")
    r = CliRunner().invoke(cli, ["board", str(tmp_path / "bad.yaml")])
    assert r.exit_code != 0 and "needs tagCols, tagRows, tagSize, tagSpacing (missing)" in r.output
