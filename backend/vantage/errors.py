"""Domain errors shared by every layer.

This module imports nothing of the project, so the numeric core may raise these too. Each error
message names what was wrong and what was expected; the API maps the classes to HTTP statuses in one
handler (`vantage.api.errors`).
"""

from __future__ import annotations

import reprlib

#: Longest message an error keeps; the rest is cut (a message quotes input, and input can be huge).
MAX_MESSAGE_CHARS = 2000
#: Longest quotation of an input value inside a message (`quoted`).
MAX_QUOTED_CHARS = 200

_repr = reprlib.Repr()  # Python 3.11's Repr takes no keyword arguments
_repr.maxlevel, _repr.maxlist, _repr.maxtuple, _repr.maxdict, _repr.maxset = 3, 8, 8, 8, 8
_repr.maxstring = _repr.maxother = MAX_QUOTED_CHARS
_repr.maxlong = 40


def quoted(value: object, limit: int = MAX_QUOTED_CHARS) -> str:
    """`repr(value)` for an error message, at most about `limit` characters: long strings, lists and
    numbers are abbreviated with '...' without building their whole repr first."""
    text = _repr.repr(value)
    return text if len(text) <= limit else f"{text[:limit]}..."


def capped(message: str, limit: int = MAX_MESSAGE_CHARS) -> str:
    """`message`, cut to `limit` characters with a note of how much was cut."""
    if len(message) <= limit:
        return message
    return f"{message[:limit]}... ({len(message) - limit} more characters cut)"


class VantageError(Exception):
    """Base class of every error Vantage raises on purpose. Its message is capped at MAX_MESSAGE_CHARS."""

    def __init__(self, *args: object) -> None:
        if args and isinstance(args[0], str):
            args = (capped(args[0]), *args[1:])
        super().__init__(*args)


class InvalidInputError(VantageError, ValueError):
    """Input that breaks a documented contract: a wrong shape, a NaN, a missing field, a bad file."""


class NotFoundError(VantageError, LookupError):
    """A named thing (session, location, job, image) does not exist."""


class ConflictError(VantageError):
    """The request is valid but clashes with the current state (a duplicate label, a running job)."""


class ConfigurationError(VantageError):
    """A setting is missing or unsafe for what was asked (serving on the network without a token)."""


class DegenerateGeometryError(VantageError, ValueError):
    """The geometry cannot determine the answer (collinear points, too few views).

    `singular_values` carries the evidence so callers can show it.
    """

    def __init__(self, message: str, singular_values: tuple[float, ...] = ()) -> None:
        super().__init__(message)
        self.singular_values = tuple(float(s) for s in singular_values)


class CalibrationError(VantageError):
    """OpenCV could not calibrate from the given views (too few, all rejected, diverged)."""


class UnavailableError(VantageError):
    """The request is fine but the server cannot do it now: the disk is full, the database is locked, the data
    folder is read-only, or a bounded piece of work ran out of time. `insufficient_storage` marks a full disk
    (HTTP 507, else 503); `retry_after_s` is the hint of when to try again, seconds."""

    def __init__(self, message: str, *, retry_after_s: int = 30, insufficient_storage: bool = False) -> None:
        super().__init__(message)
        self.retry_after_s = int(retry_after_s)
        self.insufficient_storage = insufficient_storage
