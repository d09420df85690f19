"""`vantage predict` and `vantage register` through click's CliRunner, good input and bad."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tests.conftest import shared_path
from vantage.cli.main import cli
from vantage.core.rotation import matrix_from_zyx

R_TRUE = matrix_from_zyx(np.radians(30.0), np.radians(-10.0), np.radians(100.0))
T_TRUE = np.array([1200.0, -300.0, 450.0])


def _run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(cli, list(args))
    return result.exit_code, result.output


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _points_csv(path: Path, stops: list[str], pts: np.ndarray) -> Path:
    lines = ["stop,x_mm,y_mm,z_mm"] + [f"{s},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}" for s, p in zip(stops, pts, strict=True)]
    return _write(path, "\n".join(lines) + "\n")


def _pair(tmp_path: Path, n: int = 6, sigma: float = 0.2) -> tuple[Path, Path, np.ndarray]:
    rng = np.random.default_rng(42)
    c = rng.uniform([-400.0, -250.0, 1300.0], [400.0, 250.0, 1700.0], (n, 3))
    p = c @ R_TRUE.T + T_TRUE + rng.normal(0.0, sigma, c.shape)
    stops = [f"{i + 1:02d}" for i in range(n)]
    cam = _points_csv(tmp_path / "camera.csv", stops, c)
    # Tracker rows in another order: matching is by stop id.
    trk = _points_csv(tmp_path / "tracker.csv", stops[::-1], p[::-1])
    return cam, trk, c


def test_predict_paper_table_v_two_point_json() -> None:
    table = shared_path("paper", "table5_prediction.csv")
    code, out = _run("predict", str(table), "--reference", "REF", "--with", "LOC2", "--json")
    assert code == 0, out
    doc = json.loads(out)
    assert round(doc["f_mm_per_cm"], 3) == -0.717 and round(doc["d0_cm"], 1) == 117.5
    rows = {r["location"]: r for r in doc["rows"]}
    assert round(rows["LOC5"]["predicted_delta_y_mm"], 4) == -51.2594
    assert rows["LOC3"]["measured_delta_y_mm"] == 12.125 and rows["LOC3"]["d_cm"] == 114.5


def test_predict_simple_table_given_f_and_lstsq(tmp_path: Path) -> None:
    table = _write(tmp_path / "loc.csv", "location,d_cm,dY_mm\nLOC1,0,53.75\nLOC3,43.7,11\nLOC4,85.5,-21.125\n"
                   "LOC5,148,-78.625\nOPTIMUM,62.5,0.375\n")
    code, out = _run("predict", str(table), "--reference", "LOC1", "--f-mm-per-cm", "-0.88", "--json")
    assert code == 0, out
    rows = {r["location"]: r for r in json.loads(out)["rows"]}
    assert round(rows["LOC3"]["predicted_delta_y_mm"], 3) == 15.294
    assert round(rows["OPTIMUM"]["predicted_delta_y_mm"], 2) == -1.25
    code, out = _run("predict", str(table), "--lstsq", "--json")  # reference = the row at d = 0
    assert code == 0, out
    doc = json.loads(out)
    d = np.array([0, 43.7, 85.5, 148, 62.5])
    y = np.array([53.75, 11, -21.125, -78.625, 0.375])
    slope, intercept = np.polyfit(d, y, 1)
    assert doc["f_mm_per_cm"] == pytest.approx(slope, rel=1e-9)
    assert doc["d0_cm"] == pytest.approx(-intercept / slope, rel=1e-9)
    lo, hi = doc["d0_ci_cm"]
    assert lo < doc["d0_cm"] < hi and doc["f_se_mm_per_cm"] > 0 and 0.9 < doc["r2"] <= 1
    assert all(r["pi_low_mm"] < r["predicted_delta_y_mm"] < r["pi_high_mm"] for r in doc["rows"])
    code, out = _run("predict", str(table), "--reference", "LOC1", "--with", "LOC4")
    assert code == 0 and "d0 =" in out and "LOC5" in out


@pytest.mark.parametrize(
    ("content", "args", "expected"),
    [
        ("location,dY_mm\nA,1\n", [], r"loc\.csv line 1: missing column\(s\) d_cm"),
        ("location,d_cm,dY_mm\nA,0,1\nB,x,2\n", [], r"loc\.csv line 3 \(location 'B'\): d_cm 'x' is not a number"),
        ("location,d_cm,dY_mm\nA,0,1\nB,5,nan\n", [], r"loc\.csv line 3 \(location 'B'\): dY_mm is 'nan'"),
        ("location,d_cm,dY_mm\nA,0,1\nA,5,2\n", [], r"loc\.csv line 3: location 'A' repeats line 2"),
        ("location,d_cm,dY_mm\nA,0,1\nB,5,2\n", ["--reference", "Z", "--with", "B"], "reference location 'Z'"),
        ("location,d_cm,dY_mm\nA,1,1\nB,5,2\n", [], "pass --reference"),
        ("location,d_cm,dY_mm\nA,0,1\nB,5,2\n", ["--with", "B", "--lstsq"], "choose one of"),
    ],
)
def test_predict_bad_input_exits_with_one_line(tmp_path: Path, content: str, args: list[str], expected: str) -> None:
    table = _write(tmp_path / "loc.csv", content)
    code, out = _run("predict", str(table), *args)
    assert code != 0
    message = out.strip().splitlines()
    assert len(message) == 1 and message[0].startswith("Error: ")
    assert re.search(expected, message[0]), message[0]


def test_register_json_recovers_the_transform(tmp_path: Path) -> None:
    cam, trk, _ = _pair(tmp_path)
    code, out = _run("register", str(cam), str(trk), "--json")
    assert code == 0, out
    doc = json.loads(out)
    R = matrix_from_zyx(*np.radians([doc["alpha_deg"], doc["beta_deg"], doc["gamma_deg"]]))
    angle = np.degrees(np.arccos(np.clip((np.trace(R @ R_TRUE.T) - 1) / 2, -1, 1)))
    assert angle < 0.1
    assert np.linalg.norm(np.array([doc["x_mm"], doc["y_mm"], doc["z_mm"]]) - T_TRUE) < 5.0
    for key in ("ex_mm", "ey_mm", "ez_mm", "overall_mm", "rms_mm", "max_mm", "loo_overall_mm"):
        assert 0 < doc[key] < 2.0, key
    assert doc["degenerate"] is False and [s["stop"] for s in doc["per_stop"]] == [f"{i:02d}" for i in range(1, 7)]
    code, nm = _run("register", str(cam), str(trk), "--method", "simplex", "--json")
    assert code == 0
    assert json.loads(nm)["rms_mm"] == pytest.approx(doc["rms_mm"], abs=1e-6)
    code, text = _run("register", str(cam), str(trk))
    assert code == 0 and "overall" in text and "leave-one-out" in text


def test_register_collinear_stops(tmp_path: Path) -> None:
    x = np.linspace(-500, 500, 6)
    c = np.column_stack([x, 0.1 * x, 1500 + 0 * x])
    stops = [str(i) for i in range(6)]
    cam = _points_csv(tmp_path / "camera.csv", stops, c)
    trk = _points_csv(tmp_path / "tracker.csv", stops, c @ R_TRUE.T + T_TRUE)
    code, out = _run("register", str(cam), str(trk))
    assert code != 0 and "collinear" in out and "singular values" in out and len(out.strip().splitlines()) == 1
    code, out = _run("register", str(cam), str(trk), "--allow-degenerate", "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["degenerate"] is True and "arbitrary" in doc["reason"]


def test_register_bad_input(tmp_path: Path) -> None:
    cam, trk, c = _pair(tmp_path)
    cases = {
        "stop,x_mm,y_mm\n01,1,2\n": r"tracker\.csv line 1: missing column\(s\) z_mm",
        "stop,x_mm,y_mm,z_mm\n01,1,2,abc\n": r"tracker\.csv line 2 \(stop '01'\): z_mm 'abc' is not a number",
        "stop,x_mm,y_mm,z_mm\n01,1,2,3\n01,4,5,6\n": r"tracker\.csv line 3: stop '01' repeats line 2",
        "stop,x_mm,y_mm,z_mm\n01,1,inf,3\n": r"tracker\.csv line 2 \(stop '01'\): y_mm is 'inf'",
        "stop,x_mm,y_mm,z_mm\n01,1,2\n": r"tracker\.csv line 2: 3 cells, the header has 4",
        "stop,x_mm,y_mm,z_mm\n": r"tracker\.csv: no data rows",
    }
    for content, expected in cases.items():
        _write(trk, content)
        code, out = _run("register", str(cam), str(trk))
        lines = out.strip().splitlines()
        assert code != 0 and len(lines) == 1 and re.search(expected, lines[0]), (content, out)
    # Unmatched stops name both files and the ids.
    _points_csv(trk, ["01", "02", "03", "04", "05", "99"], c @ R_TRUE.T + T_TRUE)
    code, out = _run("register", str(cam), str(trk))
    assert code != 0 and "camera.csv vs tracker.csv: unmatched stops: camera only ['06'], tracker only ['99']" in out
    # Tracker readings in metres instead of mm.
    _points_csv(trk, [f"{i:02d}" for i in range(1, 7)], (c @ R_TRUE.T + T_TRUE) / 1000.0)
    code, out = _run("register", str(cam), str(trk))
    assert code != 0 and "look like metres, expected millimetres" in out
    code, out = _run("register", str(cam), str(tmp_path / "absent.csv"))
    assert code != 0 and "absent.csv: cannot read the file" in out
    _points_csv(trk, ["01", "02"], c[:2])
    _points_csv(cam, ["01", "02"], c[:2])
    code, out = _run("register", str(cam), str(trk))
    assert code != 0 and "at least 3 stops, got 2" in out


def test_table_readers_directly() -> None:
    from vantage.core.tables import looks_like_metres, read_locations, read_points
    from vantage.errors import InvalidInputError

    paper = "location,reference_dY_mm,d_cm,f_mm_per_cm,predicted_dY_mm,measured_dY_mm\nA,10,5,-1,5,4\nB,11,9,-1,1,2\n"
    with pytest.raises(InvalidInputError, match=r"t\.csv line 3: reference_dY_mm 11.0 differs from 10.0 on line 2"):
        read_locations("t.csv", paper)
    locs = read_locations("t.csv", "\ufefflocation,d_cm,dY_mm\r\nA,0,1\r\n\r\nB,2.5,-3\r\n")
    assert [(x.label, x.d_mm, x.delta_y_mm) for x in locs] == [("A", 0.0, 1.0), ("B", 25.0, -3.0)]
    metres = np.array([[1.2, 0.3, 0.9], [1.5, 0.2, 0.9], [1.1, 0.6, 1.0]])
    assert looks_like_metres(metres) and not looks_like_metres(metres * 1000.0)
    assert not looks_like_metres(np.array([[0.0, 0.0, 0.0], [8.0, 0.0, 0.0], [0.0, 6.0, 0.0]]))  # spread ≥ 5 mm
    pts = read_points("m.csv", "stop,x_mm,y_mm,z_mm\n1,1.2,0.3,0.9\n2,1.5,0.2,0.9\n3,1.1,0.6,1.0\n",
                      check_metres=False)
    assert pts.stops == ("1", "2", "3") and pts.lines == (2, 3, 4)
