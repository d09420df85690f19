"""The table of tests the edit loop leaves out (tests/edit_loop_support.py): marked slow, kept on PostgreSQL."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import pytest

from tests import edit_loop_support
from tests.conftest import REPO_ROOT
from tests.edit_loop_support import OUT_OF_THE_EDIT_LOOP, move_out_of_the_edit_loop


@dataclass
class FakeItem:
    """What `move_out_of_the_edit_loop` reads of a collected test: its node id, markers and module."""

    nodeid: str
    module: Any
    markers: list[str] = field(default_factory=list)

    def add_marker(self, marker: pytest.MarkDecorator) -> None:
        self.markers.append(marker.name)

    def get_closest_marker(self, name: str) -> str | None:
        return name if name in self.markers else None


def test_a_named_test_is_slow_and_a_database_one_stays_on_postgresql(monkeypatch: pytest.MonkeyPatch) -> None:
    module = SimpleNamespace(test_heavy=None, test_heavy_db=None, test_quick=None)
    monkeypatch.setattr(edit_loop_support, "OUT_OF_THE_EDIT_LOOP",
                        {"tests/test_x.py::test_heavy": 2.0, "tests/test_x.py::test_heavy_db": 1.0})
    heavy = FakeItem("tests/test_x.py::test_heavy[case-1]", module)
    heavy_db = FakeItem("tests/test_x.py::test_heavy_db", module, ["db"])
    quick = FakeItem("tests/test_x.py::test_quick", module, ["db"])
    move_out_of_the_edit_loop([heavy, heavy_db, quick])
    assert heavy.markers == ["slow"]
    assert heavy_db.markers == ["db", "slow", "postgres"]
    assert quick.markers == ["db"]


def test_an_entry_naming_no_test_of_a_collected_file_fails_the_collection(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(edit_loop_support, "OUT_OF_THE_EDIT_LOOP", {"tests/test_x.py::test_renamed": 1.0})
    item = FakeItem("tests/test_x.py::test_quick", SimpleNamespace(test_quick=None))
    with pytest.raises(pytest.UsageError, match=r"tests/test_x.py has no test 'test_renamed'"):
        move_out_of_the_edit_loop([item])


def test_every_entry_names_a_test_of_its_file() -> None:
    """Also for files this run did not collect: each entry's file defines the test it names."""
    names: dict[str, set[str]] = {}  # each file's top-level functions, read once
    missing = []
    for entry in OUT_OF_THE_EDIT_LOOP:
        path, _, name = entry.partition("::")
        if path not in names:
            text = (REPO_ROOT / path).read_text(encoding="utf-8")
            names[path] = set(re.findall(r"^(?:async )?def (\w+)\(", text, re.MULTILINE))
        if name not in names[path]:
            missing.append(entry)
    assert not missing, missing
