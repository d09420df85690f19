"""Answers kept while the database is unchanged: bodies by request key and the database's data version.

A read-only answer that is a pure function of its request and the stored data (the placements page) is
built once per data version (`vantage.store.data_version`); any commit anywhere changes the version and the
next request builds it again. Only the current version's answers are kept, newest last, within a byte budget.
Where the version is unknown (PostgreSQL, an in-memory database, a busy SQLite) nothing is kept.

Used from the event loop only (no locks): the route reads the version, looks up, and stores after building.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass

from vantage.api.caching import body_etag
from vantage.store.data_version import DataVersion

#: Bytes of bodies kept at most (the placements' largest page, 1000 rows, is ≈ 0.5 MB; a default page ≈ 25 kB).
MAX_MEMO_BYTES = 8 * 2**20


@dataclass(frozen=True)
class Memo:
    """One kept answer: its body and the weak ETag of that body (so it is not hashed again per request)."""

    body: bytes
    etag: str


class ResponseMemo:
    """Bodies by (key, data version); see the module docstring."""

    def __init__(self, versions: DataVersion, max_bytes: int = MAX_MEMO_BYTES) -> None:
        self._versions = versions
        self._max_bytes = max_bytes
        self._version: int | None = None
        self._memos: OrderedDict[Hashable, Memo] = OrderedDict()
        self._bytes = 0

    def version(self) -> int | None:
        """The database's data version now; read it before reading the data (`DataVersion`'s rule)."""
        return self._versions.read()

    def get(self, key: Hashable, version: int | None) -> Memo | None:
        """The answer kept for `key` at `version`, or None (none kept, or the version is unknown or newer)."""
        if version is None or version != self._version:
            return None
        memo = self._memos.get(key)
        if memo is not None:
            self._memos.move_to_end(key)
        return memo

    def put(self, key: Hashable, version: int | None, body: bytes) -> Memo:
        """Keep `body` for `key` at `version` (an unknown version keeps nothing); the Memo to answer with."""
        memo = Memo(body, body_etag(body))
        # An answer read at an older version than the kept ones (a slow request) is stale already.
        if version is None or len(body) > self._max_bytes or (self._version is not None and version < self._version):
            return memo
        if version != self._version:  # the data changed: every kept answer is stale
            self._memos.clear()
            self._bytes, self._version = 0, version
        if (old := self._memos.pop(key, None)) is not None:
            self._bytes -= len(old.body)
        self._memos[key] = memo
        self._bytes += len(body)
        while self._bytes > self._max_bytes:
            _, evicted = self._memos.popitem(last=False)
            self._bytes -= len(evicted.body)
        return memo

    def __len__(self) -> int:
        return len(self._memos)

    def close(self) -> None:
        """Forget every answer and close the data version's connection."""
        self._memos.clear()
        self._bytes, self._version = 0, None
        self._versions.close()
