"""The recording's file reads and the undistortion cache's keys, against the plain forms they replace."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from vantage_viewer.undistort import UndistortCache, cache_key, read_file, stored_sha256


def test_read_file_is_the_whole_file(tmp_path) -> None:
    for size in (0, 1, 4095, 3 * 2**20 + 7):
        path = tmp_path / f"f{size}"
        path.write_bytes(os.urandom(size))
        assert read_file(path) == path.read_bytes()
        assert read_file(os.fspath(path)) == path.read_bytes()


def test_each_camera_model_keys_its_own_copy(tmp_path) -> None:
    """One cache, two images and two models, the model's arrays reused and then rebuilt: every copy lands under
    `cache_key` of its own image and model (the key's camera bytes are made once per model, never mixed)."""
    ok, png = cv2.imencode(".png", np.random.default_rng(3).integers(0, 255, (48, 64), dtype=np.uint8))
    assert ok
    images = [png.tobytes(), cv2.imencode(".png", np.zeros((48, 64), np.uint8))[1].tobytes()]
    K = np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]])
    models = [(K, np.zeros(5)), (K, np.array([-0.1, 0.01, 0, 0, 0])), (K.copy(), np.zeros(5))]
    cache = UndistortCache(tmp_path)
    for contents in images:
        for k, dist in models:
            cache.get(contents, k, dist)
    keys = {(i, m): cache_key(contents, k, dist) for i, contents in enumerate(images)
            for m, (k, dist) in enumerate(models)}
    assert len(set(keys.values())) == 4  # models 0 and 2 are the same model
    cached = {p.stem for p in (tmp_path / "undistorted").rglob("*.jpg")}
    assert cached == set(keys.values()) and cache.misses == 4 and cache.hits == 2


def test_stored_sha256_reads_the_name_on_relative_and_absolute_paths(tmp_path) -> None:
    digest = "ab" + "cd" + "0" * 60
    for path in (tmp_path / "images" / "ab" / "cd" / f"{digest}.png", Path("ab") / "cd" / f"{digest}.png"):
        assert stored_sha256(path) == digest
    assert stored_sha256(tmp_path / "ab" / "cd" / f"{digest.upper()}.png") is None  # not lower-case hex
    assert stored_sha256(tmp_path / "cd" / "ab" / f"{digest}.png") is None  # folders swapped
