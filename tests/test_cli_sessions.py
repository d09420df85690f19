"""The CLI on stored sessions: `vantage sessions`, `vantage report ID` (table), `vantage view` without a display,
`vantage simulate --help` and its note on linear paths. Two simulated sessions are imported once, through
`vantage import`, into a module database: one on a 3D pick-and-place path, one on a line (degenerate)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from click.testing import CliRunner

from vantage.cli.main import cli
from vantage.cli.report_table import render_report, with_uncertainty
from vantage.core.simulate import Scenario
from vantage.services.report_model import Report
from vantage.settings import get_settings


@dataclass(frozen=True)
class Stored:
    env: dict[str, str]
    spatial_id: int  # pick-and-place path
    linear_id: int  # collinear stops


#: Tests on the module's two CLI imports with bursts: ≈ 23 CPU-s of set-up, past the edit loop's budget.
_ON_STORED = pytest.mark.slow


def _invoke(args: list[str]) -> str:
    result = CliRunner().invoke(cli, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def stored(tmp_path_factory: pytest.TempPathFactory, simulated) -> Iterator[Stored]:
    data_dir = tmp_path_factory.mktemp("cli-sessions") / "data"
    env = {"VANTAGE_DATA_DIR": str(data_dir)}
    if os.environ.get("VANTAGE_TEST_DATABASE_URL"):
        pytest.skip("these CLI tests use the SQLite file of their own data dir")
    with pytest.MonkeyPatch.context() as mp:
        for key, value in env.items():
            mp.setenv(key, value)
        mp.delenv("VANTAGE_DATABASE_URL", raising=False)
        get_settings.cache_clear()
        try:
            ids = []
            for path in ("pickplace", "linear"):
                _, zip_path = simulated(locations=3, stops=6, burst=2, path=path)
                out = _invoke(["import", str(zip_path)])
                ids.append(int(re.search(r"session (\d+) imported", out).group(1)))
            yield Stored(env, *ids)
        finally:
            get_settings.cache_clear()


@pytest.fixture
def in_env(stored: Stored, monkeypatch: pytest.MonkeyPatch) -> Iterator[Stored]:
    for key, value in stored.env.items():
        monkeypatch.setenv(key, value)
    monkeypatch.delenv("VANTAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    yield stored
    get_settings.cache_clear()


def _report_json(session_id: int) -> dict:
    return json.loads(_invoke(["report", str(session_id), "--json"]))


@_ON_STORED
def test_sessions_lists_ids_names_and_answers(in_env: Stored) -> None:
    rows = json.loads(_invoke(["sessions", "--json"]))
    assert [r["id"] for r in rows] == [in_env.linear_id, in_env.spatial_id]  # newest first
    for row in rows:
        report = _report_json(row["id"])
        assert row["name"] == report["session"]["name"]
        assert row["locations"] == len(report["locations"]) == 3
        assert row["status"] == "ready" and row["camera"] == report["camera"]["name"]
        assert row["board"] == f"{report['board']['cols']}x{report['board']['rows']}@{report['board']['square_mm']:g}"
        assert row["answer"] == (report["prediction"].get("sentence") or report["prediction"]["message"])
        assert row["created_at"] == report["session"]["created_at"]
    table = _invoke(["sessions"]).splitlines()
    assert table[0].split()[:3] == ["id", "name", "created"]
    for row, line in zip(rows, table[1:], strict=True):
        assert line.split()[0] == str(row["id"]) and row["name"] in line and row["answer"] in line


def test_sessions_on_an_empty_database_says_how_to_add_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(tmp_path / "empty"))
    monkeypatch.delenv("VANTAGE_DATABASE_URL", raising=False)
    get_settings.cache_clear()
    try:
        assert "no sessions stored yet" in _invoke(["sessions"])
        assert json.loads(_invoke(["sessions", "--json"])) == []
    finally:
        get_settings.cache_clear()


@_ON_STORED
def test_report_table_shows_what_the_page_shows(in_env: Stored) -> None:
    data = _report_json(in_env.spatial_id)
    text = _invoke(["report", str(in_env.spatial_id)])
    p = data["prediction"]
    assert p["sentence"] in text
    ls = p["lstsq"]
    if ls["d0_interval_mm"]:
        lo, hi = ls["d0_interval_mm"]
        assert f"95 % interval {lo / 10:.1f} … {hi / 10:.1f} cm" in text
    else:
        assert "the data do not bound it at 95 %" in text
    assert with_uncertainty(ls["d0_cm"], ls["d0_se_mm"] / 10, "cm") in text
    if p.get("bracket"):
        assert f"between {p['bracket']['between'][0]} and {p['bracket']['between'][1]}" in text
    lines = text.splitlines()
    for loc in data["locations"]:
        row = next(line for line in lines if line.strip().startswith(loc["label"]) and "/" in line)
        for key in ("ex_mm", "ey_mm", "ez_mm", "overall_error_mm"):
            assert f"{loc[key]:.3f}" in row, (key, row)
        assert f"{loc['delta_y_mean_mm']:.3f}" in row and f"{loc['rms_px']:.3f}" in row
        assert f"{loc['n_views']}/{loc['n_images']}" in row
        failing = [c["name"] for c in loc["calibration"]["verdict"]["checks"] if c["status"] == "bad"]
        assert (f"check {', '.join(failing)}" if failing else "good") in row
        for check in loc["calibration"]["verdict"]["checks"]:
            if check["status"] == "bad":
                assert check["message"] in text
        reg = loc["registration"]
        assert f"α {reg['alpha_deg']:.3f}°" in text and f"x {reg['x_mm']:.2f}" in text
        assert f"leave-one-out {reg['loo_overall_mm']:.3f} mm" in text
        best = next(t for t in loc["averaging"] if t["is_best"])
        assert re.search(rf"^\s+{best['n_frames']}\s+{best['overall_mm']:.3f}.*recommended$", text, re.M)
    assert "DEGENERATE" not in text
    for statement in data["evidence"]["statements"]:
        assert statement in text


@_ON_STORED
def test_report_table_warns_of_a_degenerate_registration(in_env: Stored) -> None:
    data = _report_json(in_env.linear_id)
    assert all(loc["registration"]["degenerate"] for loc in data["locations"])
    text = _invoke(["report", str(in_env.linear_id)])
    assert text.count("DEGENERATE: the stops are (nearly) collinear") == 3
    sv = data["locations"][0]["registration"]["singular_values_mm"]
    assert ", ".join(f"{s:.2f}" for s in sv) in text


@_ON_STORED
def test_report_table_renders_a_recommendation_when_the_report_has_one(in_env: Stored) -> None:
    """The `recommendation` key (added by the report's owner) is shown when present, absent otherwise."""
    data = _report_json(in_env.spatial_id)
    assert data["recommendation"]["summary"] in render_report(Report.model_validate(data))  # the stored session's own
    assert "Recommendation" not in render_report(Report.model_validate({**data, "recommendation": None}))
    frames = {"filter": "mean×4", "kind": "mean", "params": {"n": 4}, "n_frames": 4, "within_noise": [],
              "from_locations": ["LOC2"], "decisive": True, "basis": "at LOC2, the studied location nearest the spot"}
    data["recommendation"] = {  # a typed document: the stored one with every figure the block prints replaced
        **data["recommendation"],
        "d_mm": 812.4, "interval_mm": [700.2, 930.9], "confidence": 0.95, "basis": "bracket",
        "nearest_location": "LOC2", "move_mm": 146.1, "from_location": "LOC2", "averaging": frames,
        "conflicts": ["the least error is at LOC1, not at the least |ΔY|"], "summary": "Mount the camera at d = 81 cm.",
    }
    text = render_report(Report.model_validate(data))
    block = text[text.index("Recommendation"):text.index("Answer")]
    assert "Mount the camera at d = 81 cm." in block
    assert "d = 812 mm from the reference, 95 % interval 700 … 931 mm (basis: bracket)" in block
    assert "move 146 mm from LOC2; nearest measured location LOC2" in block
    assert "averaging: N = 4 frames" in block and "! the least error is at LOC1" in block


def test_with_uncertainty_rounds_to_two_significant_digits_of_sigma() -> None:
    assert with_uncertainty(74.0123, 9.53, "cm") == "74.0 ± 9.5 cm"
    assert with_uncertainty(-0.616059, 0.117120) == "-0.62 ± 0.12"
    assert with_uncertainty(812.4, 95.3, "mm") == "812 ± 95 mm"
    assert with_uncertainty(1.0, None, "mm") == "1.000 mm"


@_ON_STORED
def test_view_without_a_display_fails_at_once_suggesting_save(in_env: Stored) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")} | in_env.env
    # A timeout only to keep a regression (a hang waiting for the viewer) from stalling the suite.
    done = subprocess.run([sys.executable, "-m", "vantage.cli.main", "view", str(in_env.spatial_id)], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done
    assert "no display" in done.stderr and f"vantage view {in_env.spatial_id} --save FILE.rrd" in done.stderr
    assert "Traceback" not in done.stderr


def test_simulate_help_shows_every_default() -> None:
    text = " ".join(_invoke(["simulate", "--help"]).split())
    s = Scenario()
    options = re.findall(r"(--[a-z-]+)", text)
    assert {"--seed", "--locations", "--stops", "--burst", "--path", "--image-size", "--scenario", "--zip",
            "--workers", "--json"} <= set(options)
    expected = {"--seed": "4", "--locations": str(s.rail.locations), "--stops": str(s.path.stops),
                "--burst": f"{s.burst.frames}, no bursts", "--path": s.path.kind,
                "--image-size": f"{s.camera.width_px}x{s.camera.height_px}", "--zip": "off", "--json": "off",
                "--workers": "auto", "--scenario": "the built-in scenario"}
    for option, default in expected.items():
        start = text.index(f"{option} ")
        section = text[start:text.index("--", start + len(option) + 1)] if option != "--json" else text[start:]
        assert re.search(rf"\[default: \(?{re.escape(default)}", section), (option, section)
    assert f"{s.rail.length_mm:g} mm rail" in text


def test_simulate_says_why_a_linear_session_is_degenerate(tmp_path: Path) -> None:
    out = _invoke(["simulate", str(tmp_path / "lin"), "--locations", "2", "--stops", "4", "--image-size",
                   "320x240", "--workers", "1"])
    assert "flagged degenerate" in out and "--path pickplace" in out
    out = _invoke(["simulate", str(tmp_path / "arc"), "--locations", "2", "--stops", "4", "--image-size",
                   "320x240", "--workers", "1", "--path", "pickplace"])
    assert "degenerate" not in out


def test_report_table_of_a_session_with_unregistered_locations(db_factory, migrated) -> None:
    """Locations without a registration or a calibration verdict print dashes and say why, never fail."""
    from tests.factories import make_synthetic_session
    from vantage.services.report import build_report
    from vantage.services.report_model import EvidenceMessage

    session_id = make_synthetic_session(db_factory, migrated.data_dir, register=("LOC1",)).session_id
    with db_factory() as db:
        data = build_report(db, session_id)
    text = render_report(data)
    assert text.count("no tracker registration") == 2  # LOC2 and LOC3
    row = next(line for line in text.splitlines() if line.strip().startswith("LOC2"))
    assert row.split()[4:8] == ["—", "—", "—", "—"]  # error, Ex, Ey, Ez
    assert isinstance(data.evidence, EvidenceMessage) and data.evidence.message in text
