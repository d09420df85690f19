"""Cross-validation (`vantage.core.crossval`, `vantage crossval`): simulated halves against their prediction, a
data problem it must flag, and the real opencv-left set through the CLI."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from click.testing import CliRunner

from tests.conftest import shared_path
from vantage.cli.main import cli
from vantage.core.calibration import CalibrationOptions, ViewCorrespondence
from vantage.core.crossval import MISFIT_RATIO, cross_validate
from vantage.core.simulate import build_scene, geometry, scenario_from_dict
from vantage.errors import InvalidInputError

OPTIONS = CalibrationOptions(dist_model="k1k2")


def _views(seed: int, sigma_px: float, fx_scale_odd: float = 1.0) -> tuple[list[ViewCorrespondence], tuple]:
    sc = build_scene(scenario_from_dict({"path": {"stops": 8, "kind": "pickplace"}, "rail": {"locations": 3}}), seed)
    rng = np.random.default_rng(seed)
    obj = sc.board.object_points()
    out = []
    for k in range(3):
        for v in sc.views[k]:
            n = len(out)
            model = sc.model if n % 2 == 0 else replace(sc.model, fx=sc.model.fx * fx_scale_odd,
                                                        fy=sc.model.fy * fx_scale_odd)
            img = geometry.project(model, v.cam_from_board, obj) + rng.normal(0, sigma_px, (len(obj), 2))
            out.append(ViewCorrespondence(f"L{k}S{v.i}", img, obj))
    return out, sc.model.image_size


def test_halves_of_one_camera_agree_with_their_prediction() -> None:
    ratios = []
    for seed in (1, 2, 3, 4):
        views, size = _views(seed, 0.03)
        cv = cross_validate(views, size, OPTIONS, columns=12)
        assert cv.fits, cv.verdict
        assert cv.difference_px.shape == cv.predicted_px.shape == (12 * cv.grid_shape[0],)
        assert np.all(cv.uncertainty_px > 0) and np.all(cv.uncertainty_px < cv.predicted_px)
        ratios.append(float(np.median(cv.difference_px) / np.median(cv.predicted_px)))
    # The prediction is a σ sum: the difference scatters about it, not orders of magnitude off.
    assert 0.2 < float(np.mean(ratios)) < 2.0, ratios


def test_two_cameras_mixed_in_one_set_do_not_fit() -> None:
    views, size = _views(4, 0.03, fx_scale_odd=1.03)  # every other view through a 3 % longer focal length
    cv = cross_validate(views, size, OPTIONS, columns=12)
    assert not cv.fits
    assert "does not fit" in cv.verdict
    assert np.median(cv.difference_px) > MISFIT_RATIO * np.median(cv.predicted_px)


def test_crossval_cli_on_real_images() -> None:
    images = [str(p) for p in sorted(shared_path("datasets", "opencv-left").glob("left*.jpg"))]
    res = CliRunner().invoke(cli, ["crossval", *images, "--board", "9x6", "--square-mm", "25", "--grid", "16"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    rows, cols = doc["grid"]["shape"]
    assert cols == 16 and rows == 12
    for key in ("difference_map_px", "predicted_map_px", "uncertainty_map_px"):
        assert doc[key]["unit"] == "px" and doc[key]["title"]
        assert np.array(doc[key]["values"]).shape == (rows, cols)
    w = doc["at_working_distance"]
    assert w["difference_median_px"] > 0 and w["predicted_median_px"] > 0
    assert 200 < doc["working_distance_mm"] < 500  # the 25 mm board of 9x6 at ~0.3 m
    assert len(doc["halves"][0]["views"]) + len(doc["halves"][1]["views"]) == 13
    assert not set(doc["halves"][0]["views"]) & set(doc["halves"][1]["views"])


def test_crossval_refuses_too_few_views() -> None:
    views, size = _views(5, 0.03)
    with pytest.raises(InvalidInputError, match="at least 6 views"):
        cross_validate(views[:5], size, OPTIONS)
