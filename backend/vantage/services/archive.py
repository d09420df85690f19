"""Safe extraction of an uploaded session zip into a staging folder.

Refused, naming the entry: absolute names and `..` (zip-slip), symlinks, encrypted entries, a total
uncompressed size over the limit or an entry whose compression ratio gives it away as a zip bomb, too
many entries, and truncated or corrupt archives. Extraction streams entry by entry and checks the bytes
actually written, not only the sizes the archive claims.
"""

from __future__ import annotations

import shutil
import stat
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from vantage.errors import InvalidInputError
from vantage.services.manifest import MANIFEST_NAME

CHUNK = 1 << 20


@dataclass(frozen=True)
class ZipLimits:
    max_total_bytes: int = 4 << 30
    max_entries: int = 20_000
    max_ratio: float = 200.0  # uncompressed / compressed, per entry larger than 1 MiB
    ratio_floor_bytes: int = 1 << 20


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


def inspect_zip(zip_path: Path, limits: ZipLimits | None = None) -> None:
    """Check the zip's directory without extracting: readable, not empty, names safe, sizes and ratios
    within the limits. Raises InvalidInputError naming the entry."""
    limits = limits or ZipLimits()
    try:
        archive = zipfile.ZipFile(zip_path)
    except zipfile.BadZipFile as exc:
        raise InvalidInputError(f"upload is not a readable zip archive ({exc}); was it truncated?") from None
    with archive:
        _check_directory([i for i in archive.infolist() if not i.is_dir()], limits)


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
    return names


def extract_session_zip(zip_path: Path, dest: Path, limits: ZipLimits | None = None) -> Path:
    """Extract `zip_path` into the new folder `dest`; return the folder holding `session.json`.

    `dest` must not exist; on any error it is removed again, so nothing half-extracted remains.
    """
    limits = limits or ZipLimits()
    dest.mkdir(parents=True, exist_ok=False)
    try:
        return _extract(zip_path, dest, limits)
    except BaseException:
        shutil.rmtree(dest, ignore_errors=True)
        raise


def _extract(zip_path: Path, dest: Path, limits: ZipLimits) -> Path:
    try:
        archive = zipfile.ZipFile(zip_path)
    except zipfile.BadZipFile as exc:
        raise InvalidInputError(f"upload is not a readable zip archive ({exc}); was it truncated?") from None
    with archive:
        infos = [i for i in archive.infolist() if not i.is_dir()]
        names = _check_directory(infos, limits)
        root = _common_root(names)
        written_total = 0
        for info, name in zip(infos, names, strict=True):
            if name.name.startswith("._") or "__MACOSX" in name.parts:
                continue  # macOS resource forks
            rel = name.relative_to(root) if root else name
            target = dest.joinpath(*rel.parts)
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                with archive.open(info) as src, open(target, "xb") as out:
                    entry_written = 0
                    while chunk := src.read(CHUNK):
                        entry_written += len(chunk)
                        written_total += len(chunk)
                        if entry_written > info.file_size or written_total > limits.max_total_bytes:
                            raise InvalidInputError(
                                f"zip entry {info.filename!r} unpacks to more than it declares or past the "
                                f"{limits.max_total_bytes / 2**20:.0f} MiB limit"
                            )
                        out.write(chunk)
            except FileExistsError:
                raise InvalidInputError(f"zip entry {info.filename!r} appears twice") from None
            except (zipfile.BadZipFile, EOFError, zlib.error) as exc:
                raise InvalidInputError(f"zip entry {info.filename!r} is corrupt ({exc})") from None
            except NotImplementedError as exc:
                raise InvalidInputError(f"zip entry {info.filename!r}: {exc}") from None
    return dest

