"""The camera-model file formats, declared once: each format's reader, writer, sniffer, media type, file
suffixes and what it cannot carry. Everything that lists formats (the API's accepted values, the CLI's
choices, downloads, the suffixes a `LOCx/calibration.*` file may have) reads this registry.

A format is registered with `register(FileFormat(...))`; `vantage.core.formats` registers the five
built-in ones on import. Readers and writers work on text; lengths in a `CameraModel` are mm.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

from vantage.core.board import Board
from vantage.core.camera_model import CameraModel
from vantage.core.formats import _yaml
from vantage.errors import InvalidInputError

#: What a sniffer answers: not this format; this format unless a registered one is sure; this format.
NO, FALLBACK, SURE = 0, 1, 2


class Probe:
    """A file being sniffed: its text, parsed as JSON and as YAML at most once for all sniffers."""

    def __init__(self, text: str, filename: str | None) -> None:
        self.text = text
        self.filename = (filename or "").lower()
        self.head = text.lstrip()

    @cached_property
    def body(self) -> str:
        """The text without `#` comment lines, stripped."""
        return "\n".join(line for line in self.text.splitlines() if not line.lstrip().startswith("#")).strip()

    @cached_property
    def first_line(self) -> str:
        return self.head.split("\n", 1)[0]

    @cached_property
    def json(self) -> dict[str, Any] | None:
        """The file as a JSON object, or None when it is not one."""
        if not self.head.startswith("{"):
            return None
        try:
            data = json.loads(self.head)
        except json.JSONDecodeError:
            return None
        return data if isinstance(data, dict) else None

    @cached_property
    def yaml(self) -> dict[str, Any] | None:
        """The file as a YAML mapping (Vantage's safe subset), or None when it is not one."""
        try:
            data = _yaml.loads(self.text, self.filename or "the file")
        except InvalidInputError:
            return None
        return data if isinstance(data, dict) else None


class Reader(Protocol):
    def __call__(self, text: str, *, length_unit: str | None, camera: str | None) -> CameraModel:
        """The model in `text`; `length_unit` is the unit of the file's translations when the file does not
        say (None: the format's default, mm), `camera` picks one camera of a several-camera file."""
        ...


class Writer(Protocol):
    def __call__(self, model: CameraModel, *, variant: str | None, length_unit: str, board: Board | None,
                 camera_name: str | None, **options: Any) -> str:
        """`model` as the format's text (variant None: the default one), translations in `length_unit`;
        `board` and `camera_name` are written by formats that have fields for them and ignored by others.
        Raises `InvalidInputError` naming what the format cannot carry rather than dropping it."""
        ...


@dataclass(frozen=True)
class FileFormat:
    """One camera-model file format."""

    name: str  #: the value the API, the CLI and `CameraLocation.source_format` use, e.g. "opencv"
    title: str  #: for people, e.g. "OpenCV FileStorage (YAML, XML, JSON)"
    read: Reader
    write: Writer
    sniff: Callable[[Probe], int]  #: NO, FALLBACK or SURE for a file's content
    media_type: str  #: of a download in the default variant
    suffixes: tuple[str, ...]  #: file suffixes (lower case, with the dot); the first is a download's
    cannot_carry: str  #: what a model may have that this format has no field for (the writer refuses it)
    variants: Mapping[str, str] = field(default_factory=dict)  #: file suffix → writer variant
    read_board: Callable[[str, str | None], Board | None] | None = None  #: the board a file states, if any
    named_by: tuple[str, ...] = ()  #: suffixes that alone say a file is of this format (mrcal's .cameramodel)

    def variant_for(self, suffix: str) -> str | None:
        """The writer variant a file of `suffix` gets (None: the default)."""
        return self.variants.get(suffix.lower())


_LOCK = threading.Lock()
_FORMATS: dict[str, FileFormat] = {}


def register(fmt: FileFormat) -> FileFormat:
    """Add `fmt`: listed, and asked by `detect_format`, after the formats registered before it. Its name must
    be new."""
    if not fmt.name or not fmt.suffixes or not all(s.startswith(".") and s == s.lower() for s in fmt.suffixes):
        raise ValueError(f"format {fmt.name!r}: a name and lower-case suffixes with a dot are needed")
    with _LOCK:
        if fmt.name in _FORMATS:
            raise ValueError(f"format {fmt.name!r} is registered already")
        _FORMATS[fmt.name] = fmt
    return fmt


def unregister(name: str) -> None:
    """Remove format `name` (a test's throwaway format)."""
    with _LOCK:
        del _FORMATS[name]


def format_names() -> tuple[str, ...]:
    """The registered formats' names, in registration order."""
    return tuple(_FORMATS)


def all_formats() -> tuple[FileFormat, ...]:
    return tuple(_FORMATS.values())


def get_format(name: str) -> FileFormat:
    """The registered format `name`; `InvalidInputError` naming the registered ones otherwise."""
    try:
        return _FORMATS[name]
    except (KeyError, TypeError):
        raise InvalidInputError(f"format must be one of {', '.join(_FORMATS)}, got {name!r}") from None


def calibration_suffixes() -> tuple[str, ...]:
    """Every suffix a camera-model file of a registered format may have, each once."""
    return tuple(dict.fromkeys(s for f in _FORMATS.values() for s in f.suffixes))


class LiveNames(Sequence[str]):
    """A read-only sequence that is always the registry's current answer of `source` (for module-level
    constants such as `FORMATS` and `CALIBRATION_SUFFIXES`, which then follow a format registered later)."""

    def __init__(self, source: Callable[[], tuple[str, ...]]) -> None:
        self._source = source

    def __getitem__(self, index: Any) -> Any:
        return self._source()[index]

    def __len__(self) -> int:
        return len(self._source())

    def __iter__(self) -> Iterator[str]:
        return iter(self._source())

    def __contains__(self, value: object) -> bool:
        return value in self._source()

    def __repr__(self) -> str:
        return repr(self._source())


#: The registered formats' names (live).
FORMATS: Sequence[str] = LiveNames(format_names)
#: The suffixes of the registered formats' files (live).
CALIBRATION_SUFFIXES: Sequence[str] = LiveNames(calibration_suffixes)
