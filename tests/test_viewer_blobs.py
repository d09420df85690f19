"""A location's image column gathered into one buffer (`vantage_viewer.blobs`) against rerun's own conversion of
the same bytes, and the undistortion cache reading its copies straight into such a column."""

from __future__ import annotations

import hashlib
import os

import cv2
import numpy as np
import pytest
import rerun as rr

from vantage_viewer.blobs import Blobs, FileChangedError
from vantage_viewer.undistort import UndistortCache, undistorted_jpeg


def test_files_gathered_into_one_column_equal_rerun_own_conversion(tmp_path) -> None:
    """Files of 0 bytes to past the first buffer's size, a missing one skipped, one dropped again: the column is
    the arrow array rerun makes from the bytes themselves, row for row."""
    sizes = [5, 0, 300, 1, 2000]
    contents = [os.urandom(n) for n in sizes]
    for i, data in enumerate(contents):
        (tmp_path / f"f{i}").write_bytes(data)
    blobs = Blobs(capacity=16)  # grows four times
    assert not blobs.add_file(tmp_path / "missing") and len(blobs) == 0
    for i in range(len(sizes)):
        assert blobs.add_file(tmp_path / f"f{i}")
        if i == 2:
            blobs.add(b"dropped again")
            blobs.drop_last()
    assert len(blobs) == len(sizes) and blobs.nbytes == sum(sizes)
    assert [blobs.blob(i) for i in range(len(sizes))] == contents and blobs.head(4, 3) == contents[4][:3]
    assert blobs.array().equals(rr.components.BlobBatch(contents).as_arrow_array())
    column = rr.EncodedImage.columns(blob=blobs.array())
    assert [c.as_arrow_array() for c in column] == [c.as_arrow_array() for c in rr.EncodedImage.columns(blob=contents)]


def test_a_file_that_comes_out_shorter_is_an_error_naming_it(tmp_path, monkeypatch) -> None:
    path = tmp_path / "img.png"
    path.write_bytes(b"x" * 100)
    monkeypatch.setattr(os, "readv", lambda fd, buffers: 0)  # the file emptied between open and read
    blobs = Blobs()
    with pytest.raises(FileChangedError, match=r"img\.png had 100 bytes when opened and only 0"):
        blobs.add_file(path)
    assert len(blobs) == 0


def test_cached_copies_are_read_into_the_column_and_missing_ones_made(tmp_path) -> None:
    """The first build makes the undistorted copy (asking for the image's bytes), the second reads it from the
    cache without them: the same JPEG either way, the one `undistorted_jpeg` makes."""
    ok, png = cv2.imencode(".png", np.random.default_rng(5).integers(0, 255, (48, 64), dtype=np.uint8))
    assert ok
    image = png.tobytes()
    sha = hashlib.sha256(image).hexdigest()
    K, dist = np.array([[60.0, 0, 32], [0, 60, 24], [0, 0, 1]]), np.array([-0.1, 0.01, 0, 0, 0])
    asked: list[int] = []

    def contents() -> bytes:
        asked.append(1)
        return image

    cache = UndistortCache(tmp_path)
    first, second, unnamed = Blobs(), Blobs(), Blobs()
    cache.add_to(first, contents, K, dist, sha)
    cache.add_to(second, contents, K, dist, sha)
    assert (cache.misses, cache.hits, len(asked)) == (1, 1, 1)
    cache.add_to(unnamed, contents, K, dist, None)  # a file not named by its hash: hashed, then found
    assert (cache.misses, cache.hits, len(asked)) == (1, 2, 2)
    assert first.blob(0) == second.blob(0) == unnamed.blob(0) == undistorted_jpeg(image, K, dist)
