"""The declarative base of Vantage's models (`vantage.store.models`), its column types and the enumerations the
columns hold.

Datetimes are aware UTC on both backends (`UTCDateTime`); enumerations are stored as plain strings
(`string_enum`); the metadata names every constraint (`NAMING_CONVENTION`) so Alembic's migrations name them
the same way.
"""

from __future__ import annotations

import enum
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, DateTime, Dialect, Enum, MetaData, TypeDecorator
from sqlalchemy.orm import DeclarativeBase

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    """Timezone-aware now in UTC (SQLite's func.now() would be naive)."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware datetime stored as UTC on both backends.

    SQLite has no time zone type: SQLAlchemy writes the wall-clock digits of an aware value and reads a naive
    one back. This converts every value to UTC on the way in (naive values are taken to be UTC already) and
    marks it UTC on the way out, so SQLite and PostgreSQL return the same aware datetime.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class EdgePairing(enum.StrEnum):
    """Which board edges Δy compares (README "Conventions", paper eq. 1).

    ``x_edges``: p1, p2 on the x = 0 edge, p3, p4 on the x = W edge (default).
    ``y_edges``: p1, p2 on the y = 0 edge, p3, p4 on the y = H edge.
    """

    X_EDGES = "x_edges"
    Y_EDGES = "y_edges"


class CalibrationSource(enum.StrEnum):
    IMAGES = "images"
    IMPORTED = "imported"


class SessionStatus(enum.StrEnum):
    """`importing` while its import job runs (hidden from lists); `ready` once committed whole."""

    IMPORTING = "importing"
    READY = "ready"


class JobStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


def string_enum(cls: type[enum.StrEnum]) -> Enum:
    # Stored as plain strings (no native ENUM type) so adding a member needs no ALTER TYPE.
    return Enum(cls, native_enum=False, length=32, values_callable=lambda e: [m.value for m in e])
