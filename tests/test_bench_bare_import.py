"""Benchmark 1's bare loop computes what the import computes: its jackknife σ equals Vantage's, and its
pinned child runs on the cores it was given (the benchmark's timings themselves are not asserted)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from bench.bare_import import _calibrate, _jackknife

from vantage.core.calibration import CalibrationOptions, ViewCorrespondence, calibrate
from vantage.core.resampling import resample_calibration


def _views(n: int = 12, seed: int = 3) -> tuple[np.ndarray, list[np.ndarray], tuple[int, int]]:
    """Object points (board frame, mm), n noisy projections (px) of an 11x8 board (15 mm) 0.5–0.9 m before a
    1280×960 camera, and the image size."""
    rng = np.random.default_rng(seed)
    obj = np.zeros((88, 3), np.float32)
    obj[:, :2] = np.mgrid[0:11, 0:8].T.reshape(-1, 2) * 15.0
    K = np.array([[1100.0, 0, 640], [0, 1100.0, 480], [0, 0, 1]])
    dist = np.array([-0.12, 0.05, 0.001, -0.001, 0.0])
    imgs = []
    for _ in range(n):
        rvec = rng.uniform(-0.4, 0.4, 3)
        tvec = np.array([rng.uniform(-60, 60) - 75, rng.uniform(-40, 40) - 52, rng.uniform(500, 900)])
        px, _ = cv2.projectPoints(obj.astype(np.float64), rvec, tvec, K, dist)
        imgs.append((px + rng.normal(0, 0.2, px.shape)).astype(np.float32))
    return obj, imgs, (1280, 960)


def test_bare_jackknife_matches_vantage_resampling() -> None:
    obj, imgs, size = _views()
    options = CalibrationOptions(dist_model="k1k2p1p2k3")
    bare = _calibrate(obj, imgs, size, options.cv_flags())
    views = [ViewCorrespondence(f"s{i}", img.reshape(-1, 2).astype(np.float64), obj.astype(np.float64))
             for i, img in enumerate(imgs)]
    ours = resample_calibration(calibrate(views, size, options), 20)
    assert ours is not None and len(bare["reps"]) == ours.n == 12
    for key, (i, j) in {"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}.items():
        sigma = _jackknife([float(Kk[i, j]) for Kk, _ in bare["reps"]])
        assert ours.std[key] is not None
        assert abs(sigma - ours.std[key]) <= 1e-3 * ours.std[key], (key, sigma, ours.std[key])


def test_pinned_child_answers_on_its_cores(tmp_path: Path) -> None:
    from bench.import_child import PinnedImporter

    (tmp_path / "session.json").write_text(json.dumps({"board": {"cols": 11, "rows": 8, "square_mm": 15.0},
                                                        "locations": [{"label": "LOC1"}]}))
    (tmp_path / "LOC1").mkdir()
    child = PinnedImporter(1)
    try:
        assert len(child.cores) == 1
        child.ask(op="detect", folder=str(tmp_path))  # raises unless the child answered from child.cores
        with pytest.raises(RuntimeError, match="exited with code 1"):
            child.ask(op="nonsense")
    finally:
        child.close()


def test_detect_service_runs_the_imports_detection(simulated) -> None:
    """Benchmark 2's `detection_alone`: the import's own detection of every location image of a session folder,
    in this process (1 worker) and on the detection pool (2), each image's corners the same."""
    from bench.import_child import detect_service

    from vantage.core import targets
    from vantage.services import analysis
    from vantage.services.manifest import parse_manifest

    folder, _ = simulated()
    for workers in (1, 2):  # it runs on either side and answers (wall s, CPU s): a shape, not a speed
        answer = detect_service(folder, workers)
        assert len(answer) == 2 and bool(np.all(np.isfinite(answer)))
    manifest = parse_manifest((folder / "session.json").read_bytes())
    images = {(loc.label, p.stem): p for loc in manifest.locations for p in sorted((folder / loc.label).glob("*.png"))}
    board = targets.target_from_fields(manifest.board.model_dump())
    one, two = (analysis.detect_many(images, board, workers=w) for w in (1, 2))
    assert len(images) == 18 and one.keys() == two.keys() == images.keys()
    assert all(one[k].found and np.array_equal(one[k].corners_px, two[k].corners_px) for k in images)
