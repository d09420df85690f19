"""Safe extraction of an uploaded session zip into a staging folder.

Refused, naming the entry: absolute names and `..` (zip-slip), symlinks, encrypted entries, a total
uncompressed size over the limit or an entry whose compression ratio gives it away as a zip bomb, too
many entries, and truncated or corrupt archives. Extraction streams entry by entry and checks the bytes
actually written, not only the sizes the archive claims.
"""

from __future__ import annotations

import shutil
import stat
import threading
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from vantage.errors import InvalidInputError, quoted
from vantage.services.manifest import MANIFEST_NAME

CHUNK = 1 << 20
#: Longest file or folder name (bytes of UTF-8) and whole entry name accepted; Linux allows 255 and 4096.
MAX_NAME_BYTES = 255
MAX_PATH_BYTES = 1024


@dataclass(frozen=True)
class ZipLimits:
    max_total_bytes: int = 4 << 30
    max_entries: int = 20_000
    max_ratio: float = 200.0  # uncompressed / compressed
    #: Entries that compress better than `max_ratio` may unpack to this much together (one such entry of a
    #: MiB already gives a bomb away; a thousand small ones must not either), and the whole zip is held to
    #: `max_ratio` once it unpacks to more than this.
    ratio_floor_bytes: int = 1 << 20
    max_entries_per_location: int = 4096  # images and burst frames under one top-level folder


def _safe_name(info: zipfile.ZipInfo) -> PurePosixPath:
    raw = info.filename
    if info.flag_bits & 0x800 == 0 and any(ord(c) > 127 for c in raw):
        # Without the UTF-8 flag Python decodes as cp437; a non-ASCII result is a legacy encoding.
        try:
            raw.encode("cp437").decode("utf-8")
        except UnicodeError:
            raise InvalidInputError(
                f"zip entry {raw!r}: file name is not UTF-8; rename it with ASCII or UTF-8 characters"
            ) from None
    name = raw.replace("\\", "/")
    path = PurePosixPath(name)
    longest = max((len(part.encode()) for part in path.parts), default=0)
    if longest > MAX_NAME_BYTES or len(name.encode()) > MAX_PATH_BYTES:
        raise InvalidInputError(
            f"zip entry {quoted(raw, 80)}: name too long ({longest} bytes in one part, {len(name.encode())} in "
            f"all); at most {MAX_NAME_BYTES} per file or folder name and {MAX_PATH_BYTES} in all")
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        raise InvalidInputError(f"zip entry {raw!r}: absolute path; entries must be relative to the session folder")
    if any(part == ".." for part in path.parts):
        raise InvalidInputError(f"zip entry {raw!r}: contains '..'; entries must stay inside the session folder")
    mode = info.external_attr >> 16
    if stat.S_ISLNK(mode):
        raise InvalidInputError(f"zip entry {raw!r}: symbolic links are not accepted")
    if info.flag_bits & 0x1:
        raise InvalidInputError(f"zip entry {raw!r}: encrypted entries are not supported")
    return path


def _common_root(names: list[PurePosixPath]) -> PurePosixPath | None:
    """The single top folder that wraps everything, if the zip was made of the folder itself."""
    if any(n.name == MANIFEST_NAME and len(n.parts) == 1 for n in names):
        return None
    tops = {n.parts[0] for n in names if n.parts}
    if len(tops) == 1:
        top = PurePosixPath(next(iter(tops)))
        if any(n == top / MANIFEST_NAME for n in names):
            return top
    return None


def _is_junk(name: PurePosixPath) -> bool:
    """macOS resource forks and their folder, which zips made on a Mac carry and nothing reads."""
    return name.name.startswith("._") or "__MACOSX" in name.parts


def index_zip(zip_path: Path, limits: ZipLimits | None = None, read: tuple[str, ...] = (MANIFEST_NAME,),
              max_read_bytes: int = 1 << 20) -> tuple[dict[PurePosixPath, str], dict[str, bytes]]:
    """The zip's directory, checked once (readable, not empty, names safe, sizes, ratios and counts within
    the limits; InvalidInputError naming the entry otherwise), and the small top-level files named in
    `read` (session.json), read in the same pass.

    Returns each file's path relative to the folder holding session.json (the zip's single top folder, if
    it wraps everything) → its entry name, and {name in `read`: bytes} of those present (each at most
    `max_read_bytes`, as declared and as inflated)."""
    limits = limits or ZipLimits()
    out: dict[PurePosixPath, str] = {}
    small: dict[str, bytes] = {}
    with _open(zip_path) as archive:
        infos = [i for i in archive.infolist() if not i.is_dir()]
        names = _check_directory(infos, limits)
        root = _common_root(names)
        for info, name in zip(infos, names, strict=True):
            if _is_junk(name):
                continue
            rel = name.relative_to(root) if root else name
            if rel in out:
                raise InvalidInputError("the zip names one path twice (two files, or a file and a folder)")
            out[rel] = info.filename
            if len(rel.parts) == 1 and rel.name in read:
                small[rel.name] = _read_small(archive, info, max_read_bytes, rel.name)
    return out, small


def _read_small(archive: zipfile.ZipFile, info: zipfile.ZipInfo, max_bytes: int, what: str) -> bytes:
    if info.file_size > max_bytes:
        raise InvalidInputError(f"{what} is {info.file_size} bytes; at most {max_bytes >> 10} KiB expected")
    try:
        with archive.open(info) as src:
            data = src.read(max_bytes + 1)
    except (zipfile.BadZipFile, EOFError, zlib.error) as exc:
        raise InvalidInputError(f"zip entry {info.filename!r} is corrupt ({exc})") from None
    if len(data) > max_bytes:
        raise InvalidInputError(f"zip entry {info.filename!r} unpacks to more than it declares")
    return data


def _check_directory(infos: list[zipfile.ZipInfo], limits: ZipLimits) -> list[PurePosixPath]:
    if not infos:
        raise InvalidInputError("the zip is empty; expected session.json and one folder per location")
    if len(infos) > limits.max_entries:
        raise InvalidInputError(f"the zip has {len(infos)} files; at most {limits.max_entries} are accepted")
    names = [_safe_name(i) for i in infos]
    claimed = sum(i.file_size for i in infos)
    if claimed > limits.max_total_bytes:
        raise InvalidInputError(
            f"the zip unpacks to {claimed / 2**20:.0f} MiB; "
            f"at most {limits.max_total_bytes / 2**20:.0f} MiB accepted"
        )
    for info in infos:
        if info.file_size >= limits.ratio_floor_bytes and info.compress_size > 0 \
                and info.file_size / info.compress_size > limits.max_ratio:
            raise InvalidInputError(
                f"zip entry {info.filename!r}: compression ratio {info.file_size / info.compress_size:.0f}:1 "
                f"exceeds {limits.max_ratio:.0f}:1 (zip bomb?)"
            )
    _check_aggregate_ratio(infos, limits)
    _check_entries_per_folder(names, limits)
    return names


def check_entry_counts(names: list[PurePosixPath], limits: ZipLimits) -> None:
    """The limits on counts alone (files in all, in one location folder), for a folder read in place."""
    if len(names) > limits.max_entries:
        raise InvalidInputError(f"the session folder has {len(names)} files; at most {limits.max_entries} are "
                                "accepted")
    _check_entries_per_folder(names, limits, "of the session folder")


def _ratio(unpacked: int, packed: int) -> float:
    return unpacked / max(packed, 1)


def _check_aggregate_ratio(infos: list[zipfile.ZipInfo], limits: ZipLimits) -> None:
    """Many small entries of zeros pass the per-entry check one by one: hold them to it together."""
    dense = [i for i in infos if _ratio(i.file_size, i.compress_size) > limits.max_ratio]
    dense_bytes = sum(i.file_size for i in dense)
    if dense_bytes > limits.ratio_floor_bytes:
        raise InvalidInputError(
            f"{len(dense)} zip entries (e.g. {dense[0].filename!r}) compress better than {limits.max_ratio:.0f}:1 "
            f"and unpack to {dense_bytes / 2**20:.1f} MiB together; at most {limits.ratio_floor_bytes >> 10} KiB "
            "of such entries are accepted (zip bomb?)")
    unpacked, packed = sum(i.file_size for i in infos), sum(i.compress_size for i in infos)
    if unpacked > limits.ratio_floor_bytes and _ratio(unpacked, packed) > limits.max_ratio:
        raise InvalidInputError(
            f"the zip unpacks to {unpacked / 2**20:.1f} MiB from {packed / 2**20:.2f} MiB, a ratio of "
            f"{_ratio(unpacked, packed):.0f}:1 over {limits.max_ratio:.0f}:1 (zip bomb?)")


def _check_entries_per_folder(names: list[PurePosixPath], limits: ZipLimits, where: str = "of the zip") -> None:
    root = _common_root(names)
    counts: dict[str, int] = {}
    for name in names:
        rel = name.relative_to(root) if root else name
        if len(rel.parts) > 1:
            counts[rel.parts[0]] = counts.get(rel.parts[0], 0) + 1
    crowded = [(n, folder) for folder, n in counts.items() if n > limits.max_entries_per_location]
    if crowded:
        n, folder = max(crowded)
        raise InvalidInputError(f"folder {quoted(folder, 80)}/ {where} has {n} files; at most "
                                f"{limits.max_entries_per_location} per location (images and burst frames)")


def extract_session_zip(zip_path: Path, dest: Path, limits: ZipLimits | None = None, threads: int = 1) -> Path:
    """Extract `zip_path` into the new folder `dest`; return the folder holding `session.json`.

    `threads` > 1 inflates entries in that many threads (see `ZipExtraction`). `dest` must not exist; on
    any error it is removed again, so nothing half-extracted remains.
    """
    extraction = ZipExtraction(zip_path, dest, limits, threads)
    try:
        extraction.wait_all()
    except BaseException:
        extraction.close()
        shutil.rmtree(dest, ignore_errors=True)
        raise
    return dest


class _Budget:
    """The bytes all extraction threads may still write (the total limit), and a stop flag on error."""

    def __init__(self, limit: int) -> None:
        self.limit, self.written = limit, 0
        self.failed = threading.Event()
        self._lock = threading.Lock()

    def spend(self, n: int) -> bool:
        with self._lock:
            self.written += n
            return self.written <= self.limit


def _open(zip_path: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(zip_path)
    except zipfile.BadZipFile as exc:
        raise InvalidInputError(f"upload is not a readable zip archive ({exc}); was it truncated?") from None


class ExtractionStopped(RuntimeError):
    """A file was asked for after its extraction was stopped (the import failed elsewhere)."""


class ZipExtraction:
    """A session zip extracted into the new folder `dest` by `threads` background threads, entry by entry,
    the entries named in `first` (paths relative to the folder holding session.json) before the rest, in
    that order — or only `entries` (an import plan's: entry name, path in the session folder), in their order.
    `ready(path)` blocks until that file is on disk, so an import can detect the first images
    while later ones are still being inflated (zlib and file writes release the GIL).

    Without `entries` the directory is checked (`_check_directory`) before anything is written (with them,
    the request that made the plan has checked it). An error in any thread stops
    them all; `ready` and `wait_all` then raise it. `close()` stops and joins the threads (the caller
    removes `dest`).
    """

    def __init__(self, zip_path: Path, dest: Path, limits: ZipLimits | None = None, threads: int = 1,
                 first: Sequence[PurePosixPath] = (), entries: Sequence[tuple[str, str]] | None = None) -> None:
        limits = limits or ZipLimits()
        todo: list[tuple[int, int, zipfile.ZipInfo, Path]] = []
        with _open(zip_path) as archive:
            if entries is not None:  # an import plan's: (entry name, path in the session folder), checked before
                for k, (entry, in_folder) in enumerate(entries):
                    todo.append((k, k, archive.getinfo(entry), dest.joinpath(*PurePosixPath(in_folder).parts)))
            else:
                infos = [i for i in archive.infolist() if not i.is_dir()]
                names = _check_directory(infos, limits)
        if entries is None:
            root = _common_root(names)
            rank = {PurePosixPath(p): k for k, p in enumerate(first)}
            for k, (info, name) in enumerate(zip(infos, names, strict=True)):
                if _is_junk(name):
                    continue
                rel = name.relative_to(root) if root else name
                todo.append((rank.get(rel, len(rank)), k, info, dest.joinpath(*rel.parts)))
            todo.sort(key=lambda t: (t[0], t[1]))
        dest.mkdir(parents=True, exist_ok=False)
        for folder in sorted({t[3].parent for t in todo}):
            folder.mkdir(parents=True, exist_ok=True)
        self.zip_path, self.dest = zip_path, dest
        self._todo = [(info, target) for _, _, info, target in todo]
        self._next = 0
        self._lock = threading.Lock()
        self._done = {target: threading.Event() for _, target in self._todo}
        self._budget = _Budget(limits.max_total_bytes)
        self._error: BaseException | None = None
        self._threads = [threading.Thread(target=self._run, name=f"vantage-unzip-{k}", daemon=True)
                         for k in range(max(1, min(threads, len(self._todo))))]
        for t in self._threads:
            t.start()

    def _take(self) -> tuple[zipfile.ZipInfo, Path] | None:
        with self._lock:
            if self._next >= len(self._todo) or self._budget.failed.is_set():
                return None
            self._next += 1
            return self._todo[self._next - 1]

    def _run(self) -> None:
        try:
            with _open(self.zip_path) as archive:
                while (entry := self._take()) is not None:
                    _extract_entry(archive, entry[0], entry[1], self._budget)
                    self._done[entry[1]].set()
        except BaseException as exc:
            with self._lock:
                self._error = self._error or exc
            self._budget.failed.set()
            for event in self._done.values():  # wake every waiter: they raise the error
                event.set()

    def ready(self, path: Path) -> Path:
        """`path` (a file of the zip, under `dest`) once it is written; raises the extraction's error."""
        event = self._done.get(path)
        if event is not None:
            event.wait()
            if self._error is not None:
                raise self._error
        return path

    def wait_all(self) -> None:
        """Until every entry is written; raises the extraction's error."""
        for t in self._threads:
            t.join()
        if self._error is not None:
            raise self._error

    def close(self) -> None:
        """Stop the threads after the entries they are writing and wait for them; a `ready` still waiting
        (or called later) for an unwritten file raises ExtractionStopped."""
        self._budget.failed.set()
        for t in self._threads:
            t.join()
        unwritten = [e for e in self._done.values() if not e.is_set()]
        if unwritten:
            with self._lock:
                self._error = self._error or ExtractionStopped(f"extraction of {self.zip_path.name} was stopped")
            for event in unwritten:
                event.set()


def _extract_entry(archive: zipfile.ZipFile, info: zipfile.ZipInfo, target: Path, budget: _Budget) -> None:
    try:
        with archive.open(info) as src, open(target, "xb") as out:
            entry_written = 0
            while chunk := src.read(CHUNK):
                entry_written += len(chunk)
                if entry_written > info.file_size or not budget.spend(len(chunk)):
                    raise InvalidInputError(
                        f"zip entry {info.filename!r} unpacks to more than it declares or past the "
                        f"{budget.limit / 2**20:.0f} MiB limit"
                    )
                out.write(chunk)
    except FileExistsError:
        raise InvalidInputError(f"zip entry {info.filename!r} appears twice") from None
    except (zipfile.BadZipFile, EOFError, zlib.error) as exc:
        raise InvalidInputError(f"zip entry {info.filename!r} is corrupt ({exc})") from None
    except NotImplementedError as exc:
        raise InvalidInputError(f"zip entry {info.filename!r}: {exc}") from None

