"""Vantage: where to put an eye-to-hand camera, and how to set it up."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vantage")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
