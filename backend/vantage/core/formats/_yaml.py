"""A small, strict reader and writer for the YAML subset that ROS camera_info and Kalibr camchain
files use. It exists because PyYAML is not a dependency; swap it for `yaml.safe_load` if one is added.

Supported: block mappings and block sequences (also a sequence at its key's indentation, as Kalibr
writes it), flow lists `[...]` and flow mappings `{...}` (may span lines), plain, single- and
double-quoted scalars, `#` comments, a leading `%YAML` directive and `---`. Scalars resolve as YAML
1.1 core: null/~, true/false, integers, floats (also `.inf`, `.nan`, `1e-5`), else strings.
Anything else (tags, anchors, aliases, block scalars, several documents) raises `InvalidInputError`
naming the line, never a guess.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

from vantage.errors import InvalidInputError

_INT = re.compile(r"[-+]?[0-9]+$")
_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?$")
_SPECIAL_FLOAT = {".inf": float("inf"), "+.inf": float("inf"), "-.inf": float("-inf"), ".nan": float("nan")}


@dataclass
class _Line:
    number: int  # 1-based, of the first physical line
    indent: int
    text: str


def _strip_comment(line: str) -> str:
    quote = ""
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1] in " \t"):
            return line[:i]
    return line


def _depth(text: str) -> int:
    depth, quote = 0, ""
    for ch in text:
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
    return depth


def _logical_lines(text: str, where: str) -> list[_Line]:
    lines: list[_Line] = []
    pending: _Line | None = None
    seen_document = False
    for number, raw in enumerate(text.splitlines(), start=1):
        if "\t" in raw[: len(raw) - len(raw.lstrip())]:
            raise InvalidInputError(f"{where}: line {number}: tabs are not allowed for indentation in YAML")
        body = _strip_comment(raw).rstrip()
        if pending is not None:
            pending.text += " " + body.strip()
            if _depth(pending.text) <= 0:
                lines.append(pending)
                pending = None
            continue
        if not body.strip():
            continue
        if body.startswith("%"):
            continue
        if body.strip() in ("---", "..."):
            if body.strip() == "---" and (seen_document or lines):
                if lines:
                    raise InvalidInputError(f"{where}: line {number}: several YAML documents; expected one")
            seen_document = True
            continue
        line = _Line(number, len(body) - len(body.lstrip(" ")), body.strip())
        if _depth(line.text) > 0:
            pending = line
        else:
            lines.append(line)
    if pending is not None:
        raise InvalidInputError(f"{where}: line {pending.number}: unclosed '[' or '{{'")
    return lines


def _split_key(text: str) -> tuple[str, str] | None:
    """('key', 'rest') if `text` is `key: rest` or `key:`, outside quotes and brackets."""
    quote, depth = "", 0
    for i, ch in enumerate(text):
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == ":" and depth == 0 and (i + 1 == len(text) or text[i + 1] == " "):
            key = text[:i].strip()
            if key[:1] in "'\"" and len(key) >= 2 and key[-1] == key[0]:
                key = _unquote(key, 0, "")[0]
            return key, text[i + 1 :].strip()
    return None


def _unquote(text: str, i: int, where: str) -> tuple[str, int]:
    quote = text[i]
    j = i + 1
    if quote == "'":
        out = []
        while j < len(text):
            if text[j] == "'":
                if j + 1 < len(text) and text[j + 1] == "'":
                    out.append("'")
                    j += 2
                    continue
                return "".join(out), j + 1
            out.append(text[j])
            j += 1
    else:
        while j < len(text):
            if text[j] == "\\":
                j += 2
                continue
            if text[j] == '"':
                return json.loads(text[i : j + 1]), j + 1
            j += 1
    raise InvalidInputError(f"{where}: unterminated quoted string {text[i:]!r}")


def _resolve(plain: str) -> Any:
    if plain in ("", "~", "null", "Null", "NULL"):
        return None
    if plain in ("true", "True", "TRUE"):
        return True
    if plain in ("false", "False", "FALSE"):
        return False
    if _INT.match(plain):
        return int(plain)
    if _FLOAT.match(plain):
        return float(plain)
    if plain.lower() in _SPECIAL_FLOAT:
        return _SPECIAL_FLOAT[plain.lower()]
    return plain


class _Flow:
    """Recursive-descent parser of one inline value (flow collections and scalars)."""

    def __init__(self, text: str, where: str) -> None:
        self.text, self.i, self.where = text, 0, where

    def _skip(self) -> None:
        while self.i < len(self.text) and self.text[self.i] == " ":
            self.i += 1

    def value(self, in_flow: bool) -> Any:
        self._skip()
        if self.i >= len(self.text):
            return None
        ch = self.text[self.i]
        if ch in "!&*|>":
            raise InvalidInputError(
                f"{self.where}: YAML tags, anchors, aliases and block scalars are not supported "
                f"(found {self.text[self.i:][:30]!r}); an OpenCV FileStorage file (with !!opencv-matrix) "
                "is read with --from opencv"
            )
        if ch == "[":
            return self._list()
        if ch == "{":
            return self._mapping()
        if ch in "'\"":
            out, self.i = _unquote(self.text, self.i, self.where)
            return out
        stop = ",]}" if in_flow else ""
        j = self.i
        while j < len(self.text) and self.text[j] not in stop:
            if in_flow and self.text[j] == ":" and (j + 1 == len(self.text) or self.text[j + 1] == " "):
                break
            j += 1
        plain, self.i = self.text[self.i : j].strip(), j
        return _resolve(plain)

    def _expect(self, ch: str) -> None:
        self._skip()
        if self.i >= len(self.text) or self.text[self.i] != ch:
            raise InvalidInputError(f"{self.where}: expected {ch!r} in {self.text!r} at column {self.i + 1}")
        self.i += 1

    def _list(self) -> list[Any]:
        self._expect("[")
        items: list[Any] = []
        self._skip()
        if self.text[self.i : self.i + 1] == "]":
            self.i += 1
            return items
        while True:
            items.append(self.value(in_flow=True))
            self._skip()
            if self.text[self.i : self.i + 1] == ",":
                self.i += 1
                self._skip()
                if self.text[self.i : self.i + 1] == "]":  # trailing comma
                    self.i += 1
                    return items
                continue
            self._expect("]")
            return items

    def _mapping(self) -> dict[str, Any]:
        self._expect("{")
        out: dict[str, Any] = {}
        self._skip()
        if self.text[self.i : self.i + 1] == "}":
            self.i += 1
            return out
        while True:
            key = self.value(in_flow=True)
            self._expect(":")
            out[str(key)] = self.value(in_flow=True)
            self._skip()
            if self.text[self.i : self.i + 1] == ",":
                self.i += 1
                continue
            self._expect("}")
            return out

    def whole(self) -> Any:
        out = self.value(in_flow=False)
        self._skip()
        if self.i != len(self.text):
            raise InvalidInputError(f"{self.where}: unexpected text after a value: {self.text[self.i:]!r}")
        return out


class _Block:
    def __init__(self, lines: list[_Line], where: str) -> None:
        self.lines, self.where = lines, where

    def _at(self, number: int) -> str:
        return f"{self.where}: line {number}"

    def inline(self, text: str, number: int) -> Any:
        return _Flow(text, self._at(number)).whole()

    def node(self, i: int, indent: int) -> tuple[Any, int]:
        line = self.lines[i]
        if line.indent != indent:
            raise InvalidInputError(f"{self._at(line.number)}: unexpected indentation")
        if line.text == "-" or line.text.startswith("- "):
            return self.sequence(i, indent)
        if _split_key(line.text) is not None:
            return self.mapping(i, indent)
        value = self.inline(line.text, line.number)
        return value, i + 1

    def _child(self, i: int, indent: int, allow_same_indent_seq: bool) -> tuple[Any, int]:
        if i < len(self.lines):
            nxt = self.lines[i]
            if nxt.indent > indent:
                return self.node(i, nxt.indent)
            if allow_same_indent_seq and nxt.indent == indent and (nxt.text == "-" or nxt.text.startswith("- ")):
                return self.sequence(i, indent)
        return None, i

    def mapping(self, i: int, indent: int) -> tuple[dict[str, Any], int]:
        out: dict[str, Any] = {}
        while i < len(self.lines) and self.lines[i].indent == indent:
            line = self.lines[i]
            split = _split_key(line.text)
            if split is None:
                raise InvalidInputError(f"{self._at(line.number)}: expected 'key: value', got {line.text!r}")
            key, rest = split
            if key in out:
                raise InvalidInputError(f"{self._at(line.number)}: key '{key}' appears twice")
            if rest:
                out[key] = self.inline(rest, line.number)
                i += 1
            else:
                out[key], i = self._child(i + 1, indent, allow_same_indent_seq=True)
        if i < len(self.lines) and self.lines[i].indent > indent:
            raise InvalidInputError(f"{self._at(self.lines[i].number)}: unexpected indentation")
        return out, i

    def sequence(self, i: int, indent: int) -> tuple[list[Any], int]:
        out: list[Any] = []
        while i < len(self.lines) and self.lines[i].indent == indent:
            line = self.lines[i]
            if not (line.text == "-" or line.text.startswith("- ")):
                break
            rest = line.text[1:].strip()
            if not rest:
                value, i = self._child(i + 1, indent, allow_same_indent_seq=False)
            elif _split_key(rest) is not None and rest[:1] not in "[{'\"":
                offset = indent + len(line.text) - len(rest)
                self.lines[i] = _Line(line.number, offset, rest)
                value, i = self.mapping(i, offset)
            else:
                value, i = self.inline(rest, line.number), i + 1
            out.append(value)
        return out, i


def loads(text: str, where: str = "YAML") -> Any:
    """The value of one YAML document in the supported subset; `where` prefixes error messages."""
    lines = _logical_lines(text, where)
    if not lines:
        raise InvalidInputError(f"{where}: the file holds no YAML content")
    block = _Block(lines, where)
    value, i = block.node(0, lines[0].indent)
    if i != len(lines):
        raise InvalidInputError(f"{where}: line {lines[i].number}: unexpected content {lines[i].text!r}")
    return value


def _scalar(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        if "e" in text:  # PyYAML resolves a float only with a '.' in the mantissa
            mantissa, exponent = text.split("e")
            text = (mantissa if "." in mantissa else mantissa + ".0") + "e" + exponent
        return text
    text = str(value)
    if _resolve(text) != text or not text or any(c in text for c in ":#[]{},'\"!&*|>%@`") or text != text.strip():
        return json.dumps(text)
    return text


def _inline(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_inline(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_scalar(k)}: {_inline(v)}" for k, v in value.items()) + "}"
    return _scalar(value)


def dumps(mapping: dict[str, Any], indent: int = 0) -> str:
    """Block-style YAML of `mapping`: nested dicts as blocks, lists of scalars as flow lists, lists of
    lists as block sequences of flow lists (Kalibr's `T_cam_imu` style)."""
    pad = " " * indent
    out = []
    for key, value in mapping.items():
        if isinstance(value, dict) and value:
            out.append(f"{pad}{_scalar(key)}:\n{dumps(value, indent + 2)}")
        elif isinstance(value, (list, tuple)) and value and all(isinstance(v, (list, tuple)) for v in value):
            rows = "".join(f"{pad}- {_inline(v)}\n" for v in value)
            out.append(f"{pad}{_scalar(key)}:\n{rows}")
        else:
            out.append(f"{pad}{_scalar(key)}: {_inline(value)}\n")
    return "".join(out)
