"""Click parameter types whose choices come from a registry, read when a command parses its arguments."""

from __future__ import annotations

import click


class FormatChoice(click.Choice[str]):
    """The registered camera-model formats (`vantage.core.formats.registry`); the registry is imported
    only when an argument is checked or help is shown, so a command's module stays light to import."""

    def __init__(self) -> None:
        super().__init__(())

    @property
    def choices(self) -> tuple[str, ...]:
        from vantage.core.formats import FORMATS

        return tuple(FORMATS)

    @choices.setter
    def choices(self, value: object) -> None:
        pass  # click.Choice.__init__ assigns it; the registry is the one list
