"""Domain errors shared by every layer.

This module imports nothing of the project, so the numeric core may raise these too. Each error
message names what was wrong and what was expected; the API maps the classes to HTTP statuses in one
handler (`vantage.api.errors`).
"""

from __future__ import annotations


class VantageError(Exception):
    """Base class of every error Vantage raises on purpose."""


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
