"""The undistorted copy of a stored image (cv2.undistort, JPEG), cached by content under the data dir.

A skewed camera matrix (K[0, 1] = γ ≠ 0 px) is undistorted through `vantage.core.calibration.undistort_maps`
instead (cv2.undistort reads only fx, fy, cx, cy of the source K: 0.06 px off at Zhang's γ, 1.5 px at 5 px);
γ = 0 keeps cv2.undistort, so its output and cache keys are those of before. A skewed model's key starts
from `SKEW_VERSION` rather than `VERSION`, so a copy cached before skew was honoured is never served.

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
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from vantage.core.calibration import undistort_maps
from vantage.core.camera_model import CameraModel
from vantage_viewer.blobs import Blobs

if TYPE_CHECKING:
    from cv2.typing import MatLike

JPEG_QUALITY = 85
#: Part of every cache key: bump it when the undistortion or its encoding changes.
VERSION = b"undistort-v1"
#: Takes VERSION's place in the key of a skewed camera matrix (K[0, 1] ≠ 0): its output changed with skew.
SKEW_VERSION = b"undistort-v2-skew"


def undistorted_jpeg(contents: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> bytes:
    """The image `contents` (PNG/JPEG/TIFF/BMP bytes) decoded, undistorted with cv2.undistort (K (3, 3) px,
    OpenCV distortion `dist`; K is also the new camera matrix, so pixels keep their scale) and encoded as JPEG.
    A skewed K (K[0, 1] ≠ 0 px) goes through the skew-aware `undistort_maps` and cv2.remap instead."""
    img = cv2.imdecode(np.frombuffer(contents, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError("stored image could not be decoded")
    if img.dtype != np.uint8:  # 16-bit PNG/TIFF: scale to 8 bits for JPEG
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1, int(img.max())))
    ok, buf = cv2.imencode(".jpg", _undistort(img, K, dist), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("undistorted image could not be encoded as JPEG")
    return buf.tobytes()


def _undistort(img: MatLike, K: NDArray[np.float64], dist: NDArray[np.float64]) -> MatLike:
    """`img` (pixel frame) undistorted under K (3, 3) px and `dist`, K also the new camera matrix."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    if not K[0, 1]:
        return cv2.undistort(img, K, dist)  # bit-equal to the copies cached before skew was honoured
    d = np.asarray(dist, dtype=np.float64).ravel()
    camera = CameraModel(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
                         skew=float(K[0, 1]), dist=d, dist_model="rational" if d.size > 5 else "k1k2p1p2k3",
                         image_size=(img.shape[1], img.shape[0]))
    map1, map2 = undistort_maps(camera)
    return cv2.remap(img, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def cache_key(contents: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> str:
    """Hex SHA-256 naming the undistorted copy of `contents` under camera matrix K (3, 3) px and `dist`."""
    return _key(hashlib.sha256(contents).digest(), K, dist)


def _key(image_sha256: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> str:
    version, model = _model_bytes(K, dist)
    h = hashlib.sha256(version)
    h.update(image_sha256)
    h.update(model)
    return h.hexdigest()


def _model_bytes(K: NDArray[np.float64], dist: NDArray[np.float64]) -> tuple[bytes, bytes]:
    """(the key's version, what follows the image hash in it: K and `dist` as little-endian float64, the JPEG
    quality) of a camera model."""
    version = SKEW_VERSION if np.asarray(K, dtype=np.float64).reshape(3, 3)[0, 1] else VERSION
    return version, (np.ascontiguousarray(K, dtype="<f8").tobytes()
                     + np.ascontiguousarray(dist, dtype="<f8").ravel().tobytes() + str(JPEG_QUALITY).encode())


def read_file(path: str | os.PathLike[str]) -> bytes:
    """The whole file at `path`, read with one `read` of its size (no buffered reader: hundreds of these per
    recording)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        size = os.fstat(fd).st_size
        data = os.read(fd, size + 1)  # one byte more: a file that grew is read on to its end
        if len(data) <= size:
            return data
        chunks = [data]
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


class UndistortCache:
    """`get(contents, K, dist)` → the undistorted JPEG, computed once per (image, model) when `root` is set.

    `root` is the cache folder (e.g. ``<data_dir>/cache``); None computes every time. `hits` and `misses`
    count the calls (the benchmark and the tests read them).
    """

    def __init__(self, root: Path | None) -> None:
        self.folder = None if root is None else root / "undistorted"
        self._prefix = None if self.folder is None else os.fspath(self.folder)
        self._models: dict[tuple[int, int], tuple[NDArray[np.float64], NDArray[np.float64], bytes, bytes]] = {}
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
        image_sha256, key = digest.hex(), self._key(digest, K, dist)
        try:
            jpeg = read_file(self._path(image_sha256, key))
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

    def add_to(self, out: Blobs, contents: Callable[[], bytes], K: NDArray[np.float64], dist: NDArray[np.float64],
               image_sha256: str | None = None) -> None:
        """Append the undistorted JPEG of an image to `out`: the cached copy read straight into it, else computed
        from `contents()` (the image's bytes, asked for only then) and cached, as `get` does."""
        if self._prefix is not None and image_sha256 is not None:
            if out.add_file(self._path(image_sha256, self._key(bytes.fromhex(image_sha256), K, dist))):
                self.hits += 1
                return
        out.add(self.get(contents(), K, dist, image_sha256))

    def _key(self, image_sha256: bytes, K: NDArray[np.float64], dist: NDArray[np.float64]) -> str:
        """`_key`, with the camera model's bytes made once per model (the same K and dist arrays: a location's)."""
        model = self._models.get((id(K), id(dist)))
        if model is None or model[0] is not K or model[1] is not dist:
            model = (K, dist, *_model_bytes(K, dist))  # the arrays kept with it, so their ids are not reused
            self._models[(id(K), id(dist))] = model
        h = hashlib.sha256(model[2])
        h.update(image_sha256)
        h.update(model[3])
        return h.hexdigest()


_HEX_DIGITS = frozenset("0123456789abcdef")


def stored_sha256(path: Path) -> str | None:
    """The hex SHA-256 of a stored image's contents read off its name (the store names every image file by
    it, `vantage.store.files`: ``images/ab/cd/<sha256><ext>``), or None for a file not named so."""
    parts = os.fspath(path).rsplit(os.sep, 3)  # …, "ab", "cd", "<sha256><ext>"
    stem = parts[-1].partition(".")[0]
    if len(parts) >= 3 and len(stem) == 64 and parts[-2] == stem[2:4] and parts[-3] == stem[:2] \
            and _HEX_DIGITS.issuperset(stem):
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
