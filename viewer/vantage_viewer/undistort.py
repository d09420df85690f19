"""The undistorted copy of a stored image (cv2.undistort, JPEG), cached by content under the data dir.

Undistorting and re-encoding is the one computed image content of the recording (decode, undistort, JPEG:
≈ 1.6 ms per 320×240 PNG, ≈ 20 ms per 1280×960 one, measured here), and the recording is rebuilt on every
page load: a session of 600 full-size views would spend 12 s on it each time. The result depends
only on the image bytes and the camera model, so it is stored once, content-addressed, at
``<cache_dir>/undistorted/<image sha256>/<k>.jpg`` with ``k = sha256(version, image sha256, K, dist, JPEG
quality)``: a re-calibration changes the key, never serves a stale copy. The folder is the image's hash so
that the garbage collection (`vantage.services.cleanup`) can drop the copies of an image that is gone.
Writes go to a temporary file renamed into place (as `vantage.store.files`), so a concurrent reader never
sees half a file. Deleting the cache folder is always safe.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

JPEG_QUALITY = 85
#: Part of every cache key: bump it when the undistortion or its encoding changes.
VERSION = b"undistort-v1"


def undistorted_jpeg(contents: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> bytes:
    """The image `contents` (PNG/JPEG/TIFF/BMP bytes) decoded, undistorted with cv2.undistort (K, OpenCV
    distortion `dist`; K is also the new camera matrix, so pixels keep their scale) and encoded as JPEG."""
    img = cv2.imdecode(np.frombuffer(contents, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("stored image could not be decoded")
    if img.dtype != np.uint8:  # 16-bit PNG/TIFF: scale to 8 bits for JPEG
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1, int(img.max())))
    ok, buf = cv2.imencode(".jpg", cv2.undistort(img, K, dist), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("undistorted image could not be encoded as JPEG")
    return buf.tobytes()


def cache_key(contents: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> str:
    """Hex SHA-256 naming the undistorted copy of `contents` under camera matrix K (3, 3) px and `dist`."""
    return _key(hashlib.sha256(contents).digest(), K, dist)


def _key(image_sha256: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> str:
    h = hashlib.sha256(VERSION)
    h.update(image_sha256)
    h.update(np.ascontiguousarray(K, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(dist, dtype="<f8").ravel().tobytes())
    h.update(str(JPEG_QUALITY).encode())
    return h.hexdigest()


class UndistortCache:
    """`get(contents, K, dist)` → the undistorted JPEG, computed once per (image, model) when `root` is set.

    `root` is the cache folder (e.g. ``<data_dir>/cache``); None computes every time. `hits` and `misses`
    count the calls (the benchmark and the tests read them).
    """

    def __init__(self, root: Path | None) -> None:
        self.folder = None if root is None else root / "undistorted"
        self._prefix = None if self.folder is None else os.fspath(self.folder)
        self.hits = 0
        self.misses = 0

    def path(self, image_sha256: str, key: str) -> Path:
        """Where the copy `key` (`cache_key`) of the image with hex SHA-256 `image_sha256` is cached."""
        assert self._prefix is not None
        return Path(self._path(image_sha256, key))

    def _path(self, image_sha256: str, key: str) -> str:  # plain strings: hundreds of these per build
        return f"{self._prefix}{os.sep}{image_sha256}{os.sep}{key}.jpg"

    def get(self, contents: bytes, K: NDArray[np.float64], dist: NDArray[np.float64],
            image_sha256: str | None = None) -> bytes:
        """The undistorted JPEG of `contents`; `image_sha256`, when given, is the hex SHA-256 of `contents`
        already known (a stored image's file name, `stored_sha256`), so the bytes are not hashed again."""
        if self._prefix is None:
            self.misses += 1
            return undistorted_jpeg(contents, K, dist)
        digest = hashlib.sha256(contents).digest() if image_sha256 is None else bytes.fromhex(image_sha256)
        image_sha256, key = digest.hex(), _key(digest, K, dist)
        try:
            with open(self._path(image_sha256, key), "rb") as f:
                jpeg = f.read()
            self.hits += 1
            return jpeg
        except FileNotFoundError:
            pass
        path = self.path(image_sha256, key)
        self.misses += 1
        jpeg = undistorted_jpeg(contents, K, dist)
        try:
            _write_atomically(path, jpeg)
        except OSError:  # a read-only or full data dir: the recording still gets its image
            pass
        return jpeg


def stored_sha256(path: Path) -> str | None:
    """The hex SHA-256 of a stored image's contents read off its name (the store names every image file by
    it, `vantage.store.files`: ``images/ab/cd/<sha256><ext>``), or None for a file not named so."""
    stem = path.name.partition(".")[0]
    if len(stem) == 64 and path.parent.name == stem[2:4] and path.parent.parent.name == stem[:2] \
            and all(c in "0123456789abcdef" for c in stem):
        return stem
    return None


def _write_atomically(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
