"""The four use cases of the analysis (import, extension, re-solve after an exclusion, added calibration) are
orchestrations of one pipeline (`vantage.services.pipeline`): on the same inputs they give the same figures.

`tests/pipeline_figures.py` runs them through the API on a demo-like session and a robot session; here they
are checked against each other. The study stage is one filter study; its averaging table is that study's
mean×N rows.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.pipeline_figures import DEMO_LIKE, figures, run_flows
from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.tables import read_points
from vantage.services import analysis, pipeline
from vantage.store.results import filter_study_dict

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def flows(simulated, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from fastapi.testclient import TestClient

    from tests.conftest import SCRIPT_HEADERS
    from vantage.api.app import create_app
    from vantage.settings import Settings
    from vantage.store import migrate

    root = tmp_path_factory.mktemp("flows")
    settings = Settings(data_dir=root / "data", database_url=None)
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    with TestClient(create_app(settings), headers=dict(SCRIPT_HEADERS)) as client:
        return run_flows(client, simulated)


def _by_label(report: dict[str, Any]) -> dict[str, Any]:
    return {loc["label"]: loc for loc in report["locations"]}


def test_a_re_solve_that_restores_the_exclusions_gives_the_import_back(flows) -> None:
    """Exclude a stop, include it again: every figure of every location is the import's (shared intrinsics:
    each re-solve recomputes all locations, registrations and burst studies included)."""
    assert flows["resolve"]["locations"] != flows["import"]["locations"]  # the exclusion did change them
    assert flows["resolve_back"]["locations"] == flows["import"]["locations"]
    robot, back = flows["robot_import"]["locations"], flows["robot_resolve_back"]["locations"]
    assert flows["robot_resolve"]["locations"] != robot
    assert all(loc["handeye"] is not None and "base_from_cam" in loc["handeye"] for loc in robot)
    assert [{k: v for k, v in loc.items() if k != "handeye"} for loc in back] == \
        [{k: v for k, v in loc.items() if k != "handeye"} for loc in robot]
    # The hand-eye solvers of the re-solve agree with the import's to ~1e-9 of their values (the last digits of
    # OpenCV's solvers move with the order of the operations), far inside any meaningful mm or degree.
    for a, b in zip(back, robot, strict=True):
        flat_a, flat_b = _flat(a["handeye"]), _flat(b["handeye"])
        assert flat_a.keys() == flat_b.keys()
        for key, value in flat_b.items():
            if key.startswith("/exports/"):  # text renderings (URDF, 4×4 CSV, …) of the floats compared here
                continue
            if isinstance(value, float):
                assert flat_a[key] == pytest.approx(value, rel=1e-6, abs=1e-5), key
            else:
                assert flat_a[key] == value, key


def _flat(doc: Any, path: str = "") -> dict[str, Any]:
    """path → leaf of a nested JSON document."""
    if isinstance(doc, dict):
        return {k: v for key, value in doc.items() for k, v in _flat(value, f"{path}/{key}").items()}
    if isinstance(doc, list):
        return {k: v for i, value in enumerate(doc) for k, v in _flat(value, f"{path}[{i}]").items()}
    return {path: doc}


def test_an_extension_gives_the_figures_of_one_import(flows) -> None:
    """Two locations imported without the tracker, then the third and the tracker added: the same locations,
    calibrations, ΔY, registrations and studies as importing the whole session at once."""
    extended, whole = _by_label(flows["extend"]), _by_label(flows["import"])
    assert sorted(extended) == sorted(whole) == ["LOC1", "LOC2", "LOC3"]
    for label in whole:
        assert extended[label] == whole[label], label


def test_an_added_calibration_measures_as_the_location_it_came_from(flows) -> None:
    """LOC9, added from LOC1's exported model and extrinsics, registers to the tracker as LOC1 does (to the
    export's text precision), and the other locations are left as they were."""
    added, source = _by_label(flows["add_calibration"]), _by_label(flows["resolve_back"])
    assert {k: v for k, v in added.items() if k != "LOC9"} == source
    a, b = added["LOC9"], source["LOC1"]
    assert (a["calibration"]["source"], b["calibration"]["source"]) == ("imported", "images")
    assert a["overall_error_mm"] == pytest.approx(b["overall_error_mm"], abs=1e-4)
    assert a["delta_y_mean_mm"] == pytest.approx(b["delta_y_mean_mm"], abs=1e-4)


def _burst_files(folder: Path) -> dict[str, list[Path]]:
    return {d.name: sorted(d.glob("*.png")) for d in sorted((folder / "LOC1" / "bursts").iterdir())}


def test_the_study_is_the_filter_study_and_its_averaging_rows_are_the_mean_family(simulated) -> None:
    """The study stage runs one frame-processing study, the filter study run apart on the same files; its
    averaging table is the mean×N rows of that study (same figures, same criterion), not a second study."""
    folder, _ = simulated(**DEMO_LIKE)
    bursts = _burst_files(folder)
    manifest = json.loads((folder / "session.json").read_text())
    truth = json.loads((folder / "ground_truth.json").read_text())["intrinsics"]
    board = Board(**{k: manifest["board"][k] for k in ("cols", "rows", "square_mm", "pairing")})
    model = CameraModel(fx=truth["fx"], fy=truth["fy"], cx=truth["cx"], cy=truth["cy"],
                        dist=np.asarray(truth["dist"], dtype=np.float64), dist_model=truth["dist_model"],
                        image_size=tuple(truth["image_size"]))
    pts = read_points(folder / "tracker.csv", strict_columns=True)
    tracker = {s: pts.points_mm[i] for i, s in enumerate(pts.stops)}

    both = pipeline.study(board, model, bursts, tracker, method="svd", workers=1)
    apart_filters = analysis.filter_study(board, model, bursts, tracker, method="svd")
    assert _figures_of(both.filters) == _figures_of(apart_filters)
    family = sorted((r for r in apart_filters.results if r.spec.is_plain_mean), key=lambda r: r.spec.n_frames)
    assert len(family) >= 2
    assert [(lv.n_frames, lv.registration.overall_mm if lv.registration else None, lv.corner_scatter_px,
             lv.pose_scatter_mm, lv.detected) for lv in both.averaging.levels] == \
        [(r.spec.n_frames, r.registration.overall_mm if r.registration else None, r.corner_scatter_px,
          r.pose_scatter_mm, r.detected) for r in family]
    assert both.averaging.criterion == apart_filters.criterion
    best = apart_filters.best
    assert both.averaging.best_n == (best.n_frames if best is not None and best.is_plain_mean else None)


def _figures_of(study: Any) -> dict[str, Any]:
    """The filter study's stored JSON without what its measured costs decide (timings of this machine, not
    figures of the data): the costs, and the recommendation `best` (the cheapest within the leader's noise)."""
    return figures(filter_study_dict(study))
