"""The viewer's undistorted copy of a skewed model's image follows the skew-aware map, with its own cache key."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np

from tests.conftest import shared_path
from vantage.core.calibration import undistort_maps
from vantage.core.camera_model import CameraModel
from vantage_viewer.undistort import JPEG_QUALITY, UndistortCache, cache_key, undistorted_jpeg

DIST = np.array([-0.28, 0.09, 0.001, -0.0005, 0.0])  # OpenCV distortion of a wide lens, as opencv-left's


def _jpeg_decoded(img: np.ndarray) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)


def _v1_key(contents: bytes, K: np.ndarray, dist: np.ndarray) -> str:
    """The key every copy was cached under before skew was honoured (written out, not imported)."""
    h = hashlib.sha256(b"undistort-v1")
    h.update(hashlib.sha256(contents).digest())
    h.update(np.ascontiguousarray(K, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(DIST, dtype="<f8").tobytes())
    h.update(str(JPEG_QUALITY).encode())
    return h.hexdigest()


def test_skewed_model_is_undistorted_by_the_skew_aware_map_under_a_new_key(tmp_path) -> None:
    contents = (shared_path("datasets", "opencv-left") / "left01.jpg").read_bytes()
    img = cv2.imdecode(np.frombuffer(contents, np.uint8), cv2.IMREAD_UNCHANGED)
    h, w = img.shape[:2]
    K0 = np.array([[530.0, 0.0, 340.0], [0.0, 532.0, 235.0], [0.0, 0.0, 1.0]])  # px
    K = K0.copy()
    K[0, 1] = 5.0  # γ, px
    # γ = 0: exactly cv2.undistort, under the old key — the copies cached before stay valid.
    plain = undistorted_jpeg(contents, K0, DIST)
    assert np.array_equal(cv2.imdecode(np.frombuffer(plain, np.uint8), cv2.IMREAD_UNCHANGED),
                          _jpeg_decoded(cv2.undistort(img, K0, DIST)))
    assert cache_key(contents, K0, DIST) == _v1_key(contents, K0, DIST)
    # γ = 5 px: the skew-aware map's remap, which cv2.undistort (blind to K[0, 1] of the source) is not.
    camera = CameraModel(fx=530.0, fy=532.0, cx=340.0, cy=235.0, skew=5.0, dist=DIST,
                         dist_model="k1k2p1p2k3", image_size=(w, h))
    map1, map2 = undistort_maps(camera)
    truth = _jpeg_decoded(cv2.remap(img, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT))
    skewed = cv2.imdecode(np.frombuffer(undistorted_jpeg(contents, K, DIST), np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(skewed, truth)
    blind = _jpeg_decoded(cv2.undistort(img, K, DIST))
    assert np.abs(blind.astype(int) - truth.astype(int)).mean() > 1.0  # the old output is visibly other
    # Its key is not the one a copy made by the old code sits under, so that copy is never served.
    assert cache_key(contents, K, DIST) != _v1_key(contents, K, DIST)
    cache = UndistortCache(tmp_path)
    stale = cache.path(hashlib.sha256(contents).hexdigest(), _v1_key(contents, K, DIST))
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"old output")
    assert np.array_equal(cv2.imdecode(np.frombuffer(cache.get(contents, K, DIST), np.uint8),
                                       cv2.IMREAD_UNCHANGED), truth)
    assert (cache.hits, cache.misses) == (0, 1)
    assert cache.get(contents, K, DIST) == undistorted_jpeg(contents, K, DIST) and cache.hits == 1
