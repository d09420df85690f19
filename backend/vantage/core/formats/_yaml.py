"""YAML for ROS camera_info and Kalibr camchain files, through PyYAML's safe loader.

Reading refuses, naming the line: syntax errors, several documents, a key that appears twice in
one mapping (PyYAML alone would keep the last one silently), aliases (`*name`, also in `<<: *name`
merges: camera files need none, and a few hundred bytes of nested aliases expand to gigabytes) and
nesting deeper than `MAX_DEPTH`. Writing keeps leaf lists in flow style
(`[1.0, 2.0]`, as ROS and Kalibr write them) and floats in a form every YAML reader takes as numbers.
"""

from __future__ import annotations

from typing import Any

import yaml

from vantage.errors import InvalidInputError, quoted

#: Deepest nesting of sequences and mappings read (ROS and Kalibr files nest three levels).
MAX_DEPTH = 32


class _StrictLoader(yaml.SafeLoader):
    def compose_node(self, parent: yaml.Node | None, index: int) -> yaml.Node | None:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()  # type: ignore[no-untyped-call]  # untyped in types-PyYAML
            raise yaml.composer.ComposerError(
                None, None, f"alias *{quoted(event.anchor, 40)} refused: YAML aliases are not accepted",
                event.start_mark)
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"nested deeper than {MAX_DEPTH} levels", self.peek_event().start_mark)  # type: ignore[no-untyped-call]
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {quoted(key, 80)} appears twice", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def loads(text: str, where: str = "YAML") -> Any:
    """Parse one YAML document; raises InvalidInputError with `where` and the line of the problem."""
    if text.startswith("%YAML:"):
        # OpenCV's FileStorage (and ROS files saved through it) write this non-standard directive.
        text = "#" + text
    try:
        return yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass: no arbitrary objects
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = f" at line {mark.line + 1}" if mark is not None else ""
        raise InvalidInputError(f"{where}: not valid YAML{line}: {exc.problem or exc.context}") from None
    except yaml.YAMLError as exc:
        raise InvalidInputError(f"{where}: not valid YAML: {exc}") from None
    except RecursionError:
        raise InvalidInputError(f"{where}: nested too deeply") from None


def dumps(mapping: dict[str, Any]) -> str:
    """YAML text of `mapping` (insertion order kept)."""
    return yaml.safe_dump(mapping, sort_keys=False, default_flow_style=None, allow_unicode=True, width=4096)
