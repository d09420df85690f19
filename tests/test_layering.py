"""Layers import downward only: the core knows nothing of the web, the database or Rerun."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

BACKEND = Path(__file__).resolve().parents[1] / "backend" / "vantage"
VIEWER = Path(__file__).resolve().parents[1] / "viewer" / "vantage_viewer"

FORBIDDEN = {
    "core": {"fastapi", "starlette", "sqlalchemy", "alembic", "rerun", "uvicorn", "jinja2",
             "vantage.store", "vantage.services", "vantage.api", "vantage.cli", "vantage_viewer"},
    "store": {"fastapi", "starlette", "rerun", "vantage.services", "vantage.api", "vantage.cli",
              "vantage_viewer"},
    "services": {"fastapi", "starlette", "rerun", "vantage.api", "vantage.cli", "vantage_viewer"},
}


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _violations(folder: Path, banned: set[str]) -> list[str]:
    found = []
    for path in sorted(folder.rglob("*.py")):
        for name in _imports(path):
            if any(name == b or name.startswith(b + ".") for b in banned):
                found.append(f"{path.relative_to(BACKEND.parent.parent)} imports {name}")
    return found


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports_only_downward(layer: str) -> None:
    assert _violations(BACKEND / layer, FORBIDDEN[layer]) == []


def test_viewer_imports_nothing_of_the_web_layer() -> None:
    banned = {"fastapi", "starlette", "vantage.api", "vantage.cli"}
    assert _violations(VIEWER, banned) == [] if VIEWER.exists() else True


def test_the_check_can_fail(tmp_path: Path) -> None:
    (tmp_path / "bad.py").write_text("import sqlalchemy\nfrom fastapi import APIRouter\n")
    assert len(_violations_in(tmp_path, FORBIDDEN["core"])) == 2


def _violations_in(folder: Path, banned: set[str]) -> list[str]:
    return [n for p in folder.rglob("*.py") for n in _imports(p)
            if any(n == b or n.startswith(b + ".") for b in banned)]
