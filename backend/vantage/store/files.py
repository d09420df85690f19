"""Content-addressed image files under ``<data_dir>/images``.

A file is stored once, at ``images/<h[0:2]>/<h[2:4]>/<sha256><ext>``, named by its SHA-256 and the
extension its content (not its name) says. Writes go to a temporary file in the same folder and are
renamed into place, so a reader never sees half a file. The import moves files in *before* it commits
the rows that name them; `remove_orphans` (the garbage collection, `vantage.services.cleanup`) deletes
files no row names, which is all a crash between the two can leave behind.

`store_lock` orders the two: an import holds it shared from looking up existing rows to committing its
own, the collection holds it exclusively from deleting rows to deleting files, so the collection never
deletes a file an import has found (or skipped writing) but not yet committed a row for.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
import struct
import tempfile
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from vantage.errors import ConflictError, InvalidInputError

#: The store's lock file, beside (not in) the images folder, whose every file `remove_orphans` may delete.
LOCK_NAME = "images.lock"
#: Uploads and what their jobs unpack, beside the images folder (same file system: a staged file is renamed in).
STAGING_NAME = "staging"


def staging_dir(data_dir: Path) -> Path:
    """The staging folder of the data folder `data_dir`: uploads, and one folder per running job."""
    return data_dir / STAGING_NAME

_MAGIC: list[tuple[bytes, str, str]] = [
    (b"\x89PNG\r\n\x1a\n", "image/png", ".png"),
    (b"\xff\xd8\xff", "image/jpeg", ".jpg"),
    (b"II*\x00", "image/tiff", ".tif"),
    (b"MM\x00*", "image/tiff", ".tif"),
    (b"BM", "image/bmp", ".bmp"),
]


def sniff_image_type(head: bytes) -> tuple[str, str]:
    """(media type, extension) from the first bytes of a file; raises if it is no supported image."""
    for magic, media, ext in _MAGIC:
        if head.startswith(magic):
            return media, ext
    raise InvalidInputError("not a PNG, JPEG, TIFF or BMP image (checked the file's content, not its name)")


def image_dimensions(path: Path) -> tuple[int, int]:
    """(width, height) px from the file header (no decoding); raises if it is no image or is truncated.

    Truncation is caught by the format's trailer (JPEG end-of-image marker, PNG IEND chunk): OpenCV
    decodes a truncated JPEG into a half-grey image without an error. A PNG whose last bytes are not its
    IEND chunk has its chunks walked to find it: bytes after IEND (some tools append metadata) are fine.
    """
    with open(path, "rb") as f:
        head = f.read(24)
        f.seek(max(0, path.stat().st_size - 4096))
        tail = f.read().rstrip(b"\x00")
    try:
        media, _ = sniff_image_type(head)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{path.name}: {exc}") from None
    if media == "image/jpeg" and not tail.endswith(b"\xff\xd9"):
        raise InvalidInputError(f"{path.name}: truncated JPEG (no end-of-image marker); upload the whole file")
    if media == "image/png" and b"IEND" not in tail[-12:]:
        _check_png_chunks(path)  # bytes after IEND (which OpenCV ignores) are fine; a missing IEND is not
    if media == "image/png" and head[12:16] == b"IHDR":  # PNG: the first chunk is IHDR, width and height
        w, h = struct.unpack(">II", head[16:24])
        if w > 0 and h > 0:
            return int(w), int(h)
    from PIL import Image, UnidentifiedImageError

    Image.MAX_IMAGE_PIXELS = None  # Vantage applies its own limit (VANTAGE_MAX_IMAGE_MEGAPIXELS)
    try:
        with Image.open(path) as im:
            return int(im.width), int(im.height)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise InvalidInputError(f"{path.name}: unreadable image header ({exc})") from None


#: Most chunks walked to find a PNG's IEND (encoders write IDAT chunks of 8–64 KiB: a 50-megapixel image
#: has a few thousand).
MAX_PNG_CHUNKS = 1_000_000


def _check_png_chunks(path: Path) -> None:
    """Walk the chunks of a PNG from its signature (length, type, data, CRC each; data not read) to IEND;
    raise, saying which, when the file ends first or a chunk header is not one."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        offset = 8
        for _ in range(MAX_PNG_CHUNKS):
            f.seek(offset)
            header = f.read(8)
            if len(header) < 8:
                raise InvalidInputError(f"{path.name}: truncated PNG (it ends after {size} bytes without an IEND "
                                        "chunk); upload the whole file")
            length, kind = struct.unpack(">I4s", header)
            if not kind.isalpha():
                raise InvalidInputError(f"{path.name}: corrupt PNG (no chunk header at byte {offset})")
            if kind == b"IEND":
                return
            offset += 12 + length
            if offset > size:
                raise InvalidInputError(f"{path.name}: truncated PNG (chunk {kind.decode()} at byte "
                                        f"{offset - 12 - length} runs past the end of the file); upload the "
                                        "whole file")
    raise InvalidInputError(f"{path.name}: corrupt PNG (more than {MAX_PNG_CHUNKS} chunks)")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class StoredFile:
    sha256: str
    rel_path: str  # relative to data_dir, POSIX separators
    size_bytes: int
    media_type: str


@dataclass(frozen=True)
class Swept:
    """What a sweep removed (or, in a dry run, would remove): files and their bytes on disk."""

    files: int = 0
    bytes: int = 0


@contextmanager
def store_lock(data_dir: Path, *, exclusive: bool = False, blocking: bool = True) -> Iterator[None]:
    """Hold the image store's lock: shared (imports storing files and committing rows) or exclusive (the
    garbage collection).

    An advisory `flock` on ``<data_dir>/images.lock``: it orders threads of one process (each call opens
    its own file description) and processes on one host alike, and is released when the process dies.
    Non-blocking and held elsewhere: raises ConflictError.
    """
    data_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(data_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            raise ConflictError(f"the image store {data_dir / 'images'} is in use: an import is storing its "
                                "files; try again when it has finished") from None
        yield
    finally:
        os.close(fd)  # releases the lock


class ImageStore:
    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.root = data_dir / "images"
        self._folders: set[Path] = set()  # folders this instance has made (or found) already

    def _folder(self, target: Path) -> None:
        if target.parent not in self._folders:
            target.parent.mkdir(parents=True, exist_ok=True)
            self._folders.add(target.parent)

    def folder_for(self, info: StoredFile) -> None:
        """Make the folder the store keeps `info`'s content in (nothing if this instance has made or found it)."""
        self._folder(self.absolute(info.rel_path))

    def rel_path(self, sha256: str, ext: str) -> str:
        return f"images/{sha256[:2]}/{sha256[2:4]}/{sha256}{ext}"

    def absolute(self, rel_path: str) -> Path:
        return self.data_dir / rel_path

    def describe(self, path: Path) -> StoredFile:
        """Hash and sniff a file without storing it."""
        with open(path, "rb") as f:
            media, ext = sniff_image_type(f.read(16))
        sha = sha256_file(path)
        return StoredFile(sha, self.rel_path(sha, ext), path.stat().st_size, media)

    def put(self, path: Path, described: StoredFile | None = None) -> StoredFile:
        """Copy `path` into the store (atomically; a no-op if the content is already there)."""
        info = described or self.describe(path)
        target = self.absolute(info.rel_path)
        if target.exists():
            return info
        self._folder(target)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".incoming-")
        try:
            with os.fdopen(fd, "wb") as out, open(path, "rb") as src:
                shutil.copyfileobj(src, out, 1 << 20)
                out.flush()
                os.fsync(out.fileno())
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return info

    def move_in(self, path: Path, described: StoredFile | None = None) -> StoredFile:
        """Rename `path` into the store (a staged file on the same file system; the caller has fsynced it),
        or copy it (`put`) where a rename cannot; a no-op if the content is already there."""
        info = described or self.describe(path)
        target = self.absolute(info.rel_path)
        if target.exists():
            return info
        self._folder(target)
        try:
            os.replace(path, target)
        except OSError:  # another file system (EXDEV) or a read-only source: copy instead
            return self.put(path, info)
        return info

    def stage(self, paths: list[Path], ready: Ready | None = None, *, move: bool = True) -> StagedFiles:
        """Start hashing `paths` in the background for a later `StagedFiles.place` (see there)."""
        return StagedFiles(self, paths, ready or on_disk, move=move)

    def holds_files(self) -> bool:
        """Whether any file (stored image or temporary) lies under the store's folder."""
        for _dirpath, _dirs, files in os.walk(self.root):
            if files:
                return True
        return False

    def remove_orphans(self, referenced: set[str], *, dry_run: bool = False) -> Swept:
        """Delete stored files (and stray temporaries) whose relative path is not in `referenced`.

        Only safe under `store_lock(exclusive=True)` with `referenced` read after the rows were deleted:
        otherwise an import's moved-in, not yet committed file counts as an orphan. Folders stay (at most
        256 + 65536 of them, and an `ImageStore` remembers the folders it made). `dry_run` only counts.
        """
        files = size = 0
        prefix = len(os.fspath(self.root)) + 1  # the root, not data_dir: "." has no "./" in front of "images"
        stack = [os.fspath(self.root)]
        while stack:
            try:
                entries = list(os.scandir(stack.pop()))
            except FileNotFoundError:
                continue
            for entry in entries:
                if entry.is_dir(follow_symlinks=False):
                    stack.append(entry.path)
                    continue
                rel = "images/" + entry.path[prefix:].replace(os.sep, "/")  # as `rel_path`; plain strings: fast
                if rel in referenced:
                    continue
                try:
                    n = entry.stat(follow_symlinks=False).st_size
                    if not dry_run:
                        os.unlink(entry.path)
                except FileNotFoundError:
                    continue
                files, size = files + 1, size + n
        return Swept(files, size)


#: `ready(path)` returns `path` once the file is on disk (an extraction still running: `ZipExtraction.ready`).
Ready = Callable[[Path], Path]


def on_disk(path: Path) -> Path:
    return path


class StagedFiles:
    """Hashes (and fsyncs) files in a background thread while the analysis runs, so that storing them
    afterwards is a rename into the content-addressed store (`ImageStore.move_in`), not a copy. With
    `move=False` (files that are not the import's to take: a folder imported in place) they are hashed
    ahead the same way and copied (`ImageStore.put`).

    Use as a context manager: leaving it cancels what has not started and waits for what has.
    """

    def __init__(self, store: ImageStore, paths: list[Path], ready: Ready = on_disk, *, move: bool = True) -> None:
        self.store, self._ready, self.move = store, ready, move
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vantage-stage")
        self._futures = {p: self._pool.submit(self._prepare, p) for p in paths}

    def _prepare(self, path: Path) -> StoredFile:
        info = self.store.describe(self._ready(path))
        if self.move:
            with open(path, "rb") as f:
                os.fsync(f.fileno())  # durable before a rename puts it where a committed row names it
        # its folder made now, so that placing it is the rename alone (an empty folder is no stored file: the
        # store keeps its folders, `remove_orphans`)
        self.store.folder_for(info)
        return info

    def info(self, path: Path) -> StoredFile:
        """The file's description, once it is hashed and on disk (raises what describing it raised)."""
        fut = self._futures.get(path)
        return fut.result() if fut is not None else self._prepare(path)

    def place(self, path: Path, info: StoredFile) -> StoredFile:
        """Put the described file into the store: renamed (`move`) or copied."""
        return self.store.move_in(path, info) if self.move else self.store.put(path, info)

    def __enter__(self) -> StagedFiles:
        return self

    def __exit__(self, *exc: object) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
