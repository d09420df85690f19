"""Layers import downward only (docs/architecture.md): core ← store ← jobs ← services (their analysis stages,
`services.pipeline`, read no database) ← jobs.contrib ← api / web / cli / viewer, and no module imports
itself back through others.

`layer_violations` is the checker of the layers; the tests run it on the real tree and on a planted one. It
reads every import of every module (also those inside functions, where the heavy ones are deferred), resolves
relative imports to the module they name, and judges each against the rules of the layer the module is in.
`import_cycles` finds the circles between modules (also deferred imports: a deferred import only hides a
circle from the interpreter, not from a reader), in the product's packages and in bench/.
"""

from __future__ import annotations

import ast
import functools
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = (ROOT / "backend" / "vantage", ROOT / "viewer" / "vantage_viewer")
#: Where import circles are looked for: the product's packages and the benchmarks.
CYCLE_PACKAGES = (*PACKAGES, ROOT / "bench")

WEB_FRAMEWORK = ("fastapi", "starlette", "uvicorn", "jinja2")


@dataclass(frozen=True)
class Rule:
    """Imports a layer (the modules under `layer`) may not make; `only` (when set) lists all it may make."""

    layer: str
    forbidden: tuple[str, ...] = ()
    only: tuple[str, ...] | None = None


RULES = (
    # the core: numpy, scipy, OpenCV (and PyYAML for the YAML formats) on top of the standard library
    Rule("vantage.core", only=("numpy", "scipy", "cv2", "yaml", "vantage.core", "vantage.errors")),
    Rule("vantage.store", forbidden=("fastapi", "starlette", "rerun", "vantage.services", "vantage.api",
                                     "vantage.web", "vantage.cli", "vantage_viewer")),
    # jobs: the runner, progress and the active-job check sit under every use case; the task-queue adapter
    # (`vantage.jobs.contrib`) dispatches the use cases' jobs, so it sits above the services
    Rule("vantage.jobs.contrib", forbidden=(*WEB_FRAMEWORK, "rerun", "vantage.api", "vantage.web", "vantage.cli",
                                            "vantage_viewer")),
    Rule("vantage.jobs", forbidden=(*WEB_FRAMEWORK, "rerun", "procrastinate", "vantage.pipeline", "vantage.services",
                                    "vantage.api", "vantage.web", "vantage.cli", "vantage_viewer")),
    # the analysis stages: typed inputs to typed outputs; no database, no jobs, no files but the images read
    Rule("vantage.services.pipeline", only=("numpy", "scipy", "cv2", "vantage.core", "vantage.errors",
                                            "vantage.services.pipeline", "vantage.services.analysis",
                                            "vantage.services.analysis_options", "vantage.services.intrinsics",
                                            "vantage.services.handeye", "vantage.services.joint_stage")),
    # use cases take a job queue (`vantage.jobs.JobQueue`); none of them imports the task queue
    Rule("vantage.services", forbidden=(*WEB_FRAMEWORK, "rerun", "procrastinate", "vantage.jobs.contrib",
                                        "vantage.api", "vantage.web", "vantage.cli", "vantage_viewer")),
    Rule("vantage.api", forbidden=("vantage.cli",)),
    Rule("vantage.web", forbidden=("vantage.api", "vantage.cli", "vantage_viewer", "sqlalchemy")),
    Rule("vantage.cli", forbidden=("vantage.api", "vantage.web")),
    Rule("vantage_viewer", forbidden=(*WEB_FRAMEWORK, "vantage.api", "vantage.web", "vantage.cli")),
)

#: (importing module, imported module) pairs a rule lets through, each with its reason.
EXCEPTIONS = {
    ("vantage.cli.main", "vantage.api.app"): "`vantage serve` runs the API's app",
    ("vantage.cli.main", "vantage.api.security"): "`vantage serve` refuses to bind without a token",
    ("vantage.cli.main", "vantage.api.serving"): "`vantage serve` runs uvicorn with the API's timeouts",
}


def _within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def _module_name(path: Path, package_dir: Path) -> str:
    parts = [package_dir.name, *path.relative_to(package_dir).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _tree(path: Path) -> ast.Module:
    """The parsed module at `path`, parsed once per process while the file is unchanged (three checks read every
    module of the packages)."""
    stat = path.stat()
    return _parsed(path.resolve(), stat.st_mtime_ns, stat.st_size)


@functools.cache
def _parsed(path: Path, _mtime_ns: int, _size: int) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def imports_of(path: Path, module: str) -> set[str]:
    """Absolute names of the modules `path` (the module `module`) imports, anywhere in its body."""
    is_package = path.name == "__init__.py"
    names: set[str] = set()
    for node in ast.walk(_tree(path)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                base = node.module or ""
            else:
                here = module.split(".") if is_package else module.split(".")[:-1]
                up = here[: len(here) - (node.level - 1)]
                base = ".".join([*up, node.module] if node.module else up)
            names.add(base)
            if base == "vantage":  # `from vantage import api` imports the module vantage.api
                names.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
    return names


def _allowed(rule: Rule, name: str) -> bool:
    top = name.split(".")[0]
    if rule.only is not None:
        return top in sys.stdlib_module_names or any(_within(name, p) for p in rule.only) or name == "vantage"
    return not any(_within(name, p) for p in rule.forbidden)


def layer_violations(package_dirs: tuple[Path, ...] = PACKAGES, rules: tuple[Rule, ...] = RULES,
                     exceptions: dict[tuple[str, str], str] | None = None) -> dict[str, list[str]]:
    """Layer → the imports that break its rule, as "module imports name" (empty lists: none)."""
    exceptions = EXCEPTIONS if exceptions is None else exceptions
    found: dict[str, list[str]] = {r.layer: [] for r in rules}
    for package_dir in package_dirs:
        for path in sorted(package_dir.rglob("*.py")):
            module = _module_name(path, package_dir)
            rule = next((r for r in rules if _within(module, r.layer)), None)
            if rule is None:
                continue
            for name in sorted(imports_of(path, module)):
                if _allowed(rule, name) or any(_within(name, imp) for mod, imp in exceptions if mod == module):
                    continue
                # `from vantage import errors` names the package vantage too: judged by its module alone
                if name == "vantage" and rule.only is None:
                    continue
                found[rule.layer].append(f"{module} imports {name}")
    return found


def _modules(package_dirs: tuple[Path, ...]) -> dict[str, Path]:
    return {_module_name(path, d): path for d in package_dirs for path in sorted(d.rglob("*.py"))}


def import_graph(package_dirs: tuple[Path, ...] = CYCLE_PACKAGES) -> dict[str, set[str]]:
    """Module → the modules of `package_dirs` it imports (anywhere in its body). `from pkg import sub` is an
    edge to the submodule `pkg.sub` (not to the package's `__init__`); `from pkg import name` to `pkg`."""
    modules = _modules(package_dirs)

    def known(name: str) -> str | None:  # the longest module name that `name` starts with
        parts = name.split(".")
        while parts and ".".join(parts) not in modules:
            parts.pop()
        return ".".join(parts) or None

    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        is_package = path.name == "__init__.py"
        edges: set[str] = set()
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level == 0:
                    base = node.module or ""
                else:
                    here = module.split(".") if is_package else module.split(".")[:-1]
                    up = here[: len(here) - (node.level - 1)]
                    base = ".".join([*up, node.module] if node.module else up)
                targets = [f"{base}.{alias.name}" for alias in node.names if alias.name != "*"] or [base]
            else:
                continue
            edges.update(t for t in map(known, targets) if t is not None and t != module)
        graph[module] = edges
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The circles of `graph`: each strongly connected component of more than one module, sorted (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def _path_through(graph: dict[str, set[str]], component: list[str]) -> str:
    """One circle inside `component`, written a → b → … → a (for the failure message)."""
    start, members = component[0], set(component)
    path, seen = [start], {start}
    while True:
        nxt = sorted(graph[path[-1]] & members)
        back = next((n for n in nxt if n == start), None)
        if back is not None and len(path) > 1:
            return " → ".join([*path, start])
        step = next((n for n in nxt if n not in seen), None)
        if step is None:
            return " → ".join([*path, "…"])
        path.append(step)
        seen.add(step)


def test_no_import_cycles_between_modules() -> None:
    """No module imports itself back through others, at module level or deferred inside a function."""
    graph = import_graph()
    assert [_path_through(graph, c) for c in import_cycles(graph)] == []


def test_the_cycle_checker_finds_planted_circles(tmp_path: Path) -> None:
    dirs = _plant(tmp_path, {
        "vantage/services/a.py": "from vantage.services import b\n",
        "vantage/services/b.py": "def f():\n    from .c import x\n",  # deferred: still a circle
        "vantage/services/c.py": "from vantage.services.a import y\n",
        "vantage/core/formats/__init__.py": "from vantage.core.formats import one\n",
        "vantage/core/formats/one.py": "import numpy\n",  # a package importing its submodule: no circle
        "vantage/core/p.py": "import vantage.core.q\n",
        "vantage/core/q.py": "from vantage.core import p\n",
    })
    graph = import_graph(dirs)
    assert graph["vantage.services.b"] == {"vantage.services.c"}
    assert import_cycles(graph) == [["vantage.core.p", "vantage.core.q"],
                                    ["vantage.services.a", "vantage.services.b", "vantage.services.c"]]
    circle = _path_through(graph, ["vantage.core.p", "vantage.core.q"])
    assert circle == "vantage.core.p → vantage.core.q → vantage.core.p"


@pytest.fixture(scope="module")
def violations() -> dict[str, list[str]]:
    return layer_violations()


@pytest.mark.parametrize("layer", [r.layer for r in RULES])
def test_layer_imports_only_downward(violations: dict[str, list[str]], layer: str) -> None:
    assert violations[layer] == []


def test_every_module_is_in_a_layer() -> None:
    """A new top-level package gets a rule of its own instead of escaping the check."""
    for package_dir in PACKAGES:
        for path in package_dir.rglob("*.py"):
            module = _module_name(path, package_dir)
            top = ".".join(module.split(".")[:2])
            assert any(_within(module, r.layer) for r in RULES) or top in {"vantage", "vantage.errors",
                                                                           "vantage.settings", "vantage.faults"}, module


def _plant(root: Path, files: dict[str, str]) -> tuple[Path, ...]:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
    for pkg in {root / rel.split("/")[0] for rel in files}:
        for d in [pkg, *[q for q in pkg.rglob("*") if q.is_dir()]]:
            (d / "__init__.py").touch()
    return tuple(sorted(root / name for name in {rel.split("/")[0] for rel in files}))


def test_the_checker_catches_planted_violations(tmp_path: Path) -> None:
    dirs = _plant(tmp_path, {
        "vantage/core/bad.py": ("import json\nimport sqlalchemy\nfrom ..api import app\n"
                                "def f():\n    from vantage.store import models\n"),
        "vantage/core/good.py": "import numpy as np\nfrom vantage.errors import InvalidInputError\nfrom . import bad\n",
        "vantage/cli/main.py": "from vantage.api.app import create_app\n",
        "vantage/cli/other.py": "from vantage.api.app import live_factory\n",
        "vantage/services/s.py": "from vantage import api\n",
        "vantage_viewer/scene.py": "from fastapi import APIRouter\n",
    })
    found = layer_violations(dirs)
    assert found["vantage.core"] == ["vantage.core.bad imports sqlalchemy", "vantage.core.bad imports vantage.api",
                                     "vantage.core.bad imports vantage.store"]
    # the serve exception covers cli.main only
    assert found["vantage.cli"] == ["vantage.cli.other imports vantage.api.app"]
    assert found["vantage.services"] == ["vantage.services.s imports vantage.api"]
    assert found["vantage_viewer"] == ["vantage_viewer.scene imports fastapi"]
    assert found["vantage.store"] == found["vantage.api"] == found["vantage.web"] == []


#: The rows of a location's analysis (`vantage.store.models`), which only `vantage.store.results` writes.
RESULT_ROWS = frozenset({"AveragingTrial", "Calibration", "HandEye", "Registration", "View"})


def result_row_writers(packages: tuple[Path, ...]) -> list[str]:
    """`module: Row(` for every construction of a result row (`RESULT_ROWS`, imported from
    `vantage.store.models`) outside `vantage.store.results`."""
    out = []
    for package in packages:
        for path in sorted(package.rglob("*.py")):
            module = ".".join(path.relative_to(package.parent).with_suffix("").parts)
            if module == "vantage.store.results":
                continue
            tree = _tree(path)
            rows = {alias.asname or alias.name for node in ast.walk(tree)
                    if isinstance(node, ast.ImportFrom) and node.module == "vantage.store.models"
                    for alias in node.names if alias.name in RESULT_ROWS}
            out += [f"{module}: {node.func.id}(" for node in ast.walk(tree)
                    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in rows]
    return out


def test_only_store_results_writes_the_result_rows() -> None:
    assert result_row_writers(PACKAGES) == []


def test_the_row_check_finds_a_planted_writer(tmp_path: Path) -> None:
    package = tmp_path / "vantage"
    (package / "services").mkdir(parents=True)
    (package / "services" / "handeye.py").write_text(
        "from vantage.store.models import HandEye as Row\n\ndef apply(location):\n    location.hand_eye = Row()\n")
    assert result_row_writers((package,)) == ["vantage.services.handeye: Row("]
