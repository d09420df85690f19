"""A column of blobs (image files' bytes) gathered into one buffer: the arrow array rerun's `EncodedImage.blob`
column is made of, built once instead of from one bytes object per image.

A location's stored images and their undistorted copies go into the recording as one column each. Read file by
file, each image was a bytes object, then a numpy view and an arrow array of its own, and rerun concatenated
those into one buffer: per image four objects and two copies, garbage the build made hundreds of times. Here
each file is read straight into its place in one growing uint8 buffer, and the column's arrow array (a list of
uint8 per row, rerun's blob type) is that buffer and its offsets, without a copy.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pyarrow as pa  # type: ignore[import-untyped]  # rerun's own dependency: its columns are arrow arrays
import rerun as rr
from numpy.typing import NDArray

#: rerun's arrow type of a blob column (list<item: uint8 not null>).
BLOB_TYPE = rr.components.BlobBatch._ARROW_DATATYPE


class FileChangedError(OSError):
    """A file came out shorter than its size when it was opened (changed while read)."""


class Blobs:
    """Byte strings appended in order into one buffer; `add_file` reads a file there, `array` is the column."""

    def __init__(self, capacity: int = 1 << 18) -> None:
        self._buffer: NDArray[np.uint8] = np.empty(max(capacity, 1), dtype=np.uint8)
        self._offsets: list[int] = [0]

    def __len__(self) -> int:
        return len(self._offsets) - 1

    @property
    def nbytes(self) -> int:
        return self._offsets[-1]

    def _reserve(self, size: int) -> NDArray[np.uint8]:
        """The buffer's next `size` bytes (growing it, by doubling, when they do not fit)."""
        start = self._offsets[-1]
        if start + size > len(self._buffer):
            grown = np.empty(max(2 * len(self._buffer), start + size), dtype=np.uint8)
            grown[:start] = self._buffer[:start]
            self._buffer = grown
        return self._buffer[start:start + size]

    def add(self, data: bytes) -> None:
        """Append `data` as the next blob."""
        self._reserve(len(data))[:] = np.frombuffer(data, dtype=np.uint8)
        self._offsets.append(self._offsets[-1] + len(data))

    def add_file(self, path: str | os.PathLike[str]) -> bool:
        """Append the whole file at `path` as the next blob (its size when opened, one read into the buffer);
        False, and nothing appended, if there is no such file. FileChangedError if it comes out shorter."""
        try:
            fd = os.open(path, os.O_RDONLY)
        except FileNotFoundError:
            return False
        try:
            size = os.fstat(fd).st_size
            target = self._reserve(size)
            done = 0
            while done < size:
                n = os.readv(fd, [target[done:].data])
                if n == 0:
                    raise FileChangedError(f"{os.fspath(path)} had {size} bytes when opened and only {done} "
                                           "when read (changed while read)")
                done += n
        finally:
            os.close(fd)
        self._offsets.append(self._offsets[-1] + size)
        return True

    def drop_last(self) -> None:
        """Forget the blob added last (its bytes are overwritten by the next one)."""
        if len(self._offsets) > 1:
            self._offsets.pop()

    def blob(self, i: int) -> bytes:
        """A copy of blob `i` (0-based, in the order added)."""
        return self._buffer[self._offsets[i]:self._offsets[i + 1]].tobytes()

    def head(self, i: int, n: int) -> bytes:
        """The first `n` bytes of blob `i` (fewer if it is shorter)."""
        start = self._offsets[i]
        return self._buffer[start:min(start + n, self._offsets[i + 1])].tobytes()

    def array(self) -> Any:
        """The blobs as rerun's blob column (a `pyarrow.ListArray` of `BLOB_TYPE`), one row per blob, over the
        buffer (no copy).
        ValueError past the column's int32 offsets (2 GiB)."""
        if self.nbytes >= 2**31:
            raise ValueError(f"a blob column holds less than 2 GiB, these blobs are {self.nbytes} bytes")
        values = pa.Array.from_buffers(pa.uint8(), self.nbytes, [None, pa.py_buffer(self._buffer[:self.nbytes])])
        offsets = pa.array(np.asarray(self._offsets, dtype=np.int32))
        return pa.ListArray.from_arrays(offsets, values, type=BLOB_TYPE)
