"""The digest of the inputs of a location's own solve (`analysis.solve_location`), stored with its calibration
(`calibration.own_solve_digest`): a re-solve whose inputs for a location are those the stored own solve was
made from takes that solve as stored (`services.resolve`) instead of calibrating it again.

The inputs are everything `solve_location`'s own calibration, resampled σ and verdict are a function of: the
board, every detected view's corners (px, as float64, NaN rows of a partial view kept as such), the stops whose
board was not found, the exclusions, the image size (px), the calibration options, the detection notes and the
resampling's group count; and the code that computes it: the source of the modules it runs (`solve_modules`,
read from the imports), and the versions of OpenCV, numpy and scipy. A change to any of them gives another
digest, and the own solve is computed again; a change to a module the solve does not import does not.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import threading
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path

import cv2
import numpy as np

from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions


@functools.cache
def solve_modules() -> tuple[str, ...]:
    """The modules (dotted names, sorted) whose source an own solve runs: `vantage.services.analysis` (whose
    other imports serve its other functions) and the modules of every name `analysis.solve_location` refers to
    (through the functions of that module it calls), with every `vantage` module they import, at any depth and
    from inside functions too, and the packages holding them. Read from the source (`ast`), not by hand: a new
    import joins the list by itself; a module nothing of the solve imports (the planner, the simulator, the
    hand-eye) is not in it."""
    seen = {"vantage.services", "vantage.services.analysis", "vantage"}
    todo = _referenced_modules("vantage.services.analysis", "solve_location")
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo |= {".".join(parts[:i]) for i in range(1, len(parts))}  # the packages it is imported through
        todo |= _imported_modules(name) - seen
    return tuple(sorted(seen))


def _referenced_modules(module: str, fn: str) -> set[str]:
    """The `vantage` modules whose names function `fn` of module `module` refers to, following the functions
    of `module` it calls, read from the module's source (`module`'s own imports give the names' modules)."""
    tree = ast.parse(_source(module).read_bytes())
    imported: dict[str, str] = {}  # a top-level name → the module it comes from (itself a module, or its module)
    functions: dict[str, ast.AST] = {}
    for node in tree.body:
        if isinstance(node, ast.Import):
            imported |= {(a.asname or a.name.split(".")[0]): (a.name if a.asname else a.name.split(".")[0])
                         for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            imported |= {(a.asname or a.name): (f"{node.module}.{a.name}" if _is_module(f"{node.module}.{a.name}")
                                                else node.module) for a in node.names}
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            functions[node.name] = node
    out: set[str] = set()
    todo, done = [fn], set()
    while todo:
        name = todo.pop()
        if name in done or name not in functions:
            continue
        done.add(name)
        for used in {n.id for n in ast.walk(functions[name]) if isinstance(n, ast.Name)}:
            if used in imported:
                out.add(imported[used])
            todo.append(used)
    return {m for m in out if m.split(".")[0] == "vantage"}


def _imported_modules(name: str) -> set[str]:
    """The `vantage` modules module `name`'s source imports (anywhere in it); OSError when it has no source."""
    path = _source(name)
    tree = ast.parse(path.read_bytes(), str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            out.add(base)
            out |= {f"{base}.{a.name}" for a in node.names if _is_module(f"{base}.{a.name}")}
    return {m for m in out if m.split(".")[0] == "vantage"}


def _is_module(name: str) -> bool:
    if name.split(".")[0] != "vantage":
        return False
    try:
        return importlib.util.find_spec(name) is not None
    except ImportError:
        return False


def _source(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        raise OSError(f"module {name}: no source file")
    return Path(spec.origin)


#: One thread computes the code's digest; the others wait for it (and Python 3.11's `ast.parse` is not safe
#: in two threads at once).
_code_lock = threading.Lock()


def code_digest() -> str | None:
    """sha256 (hex) of the source that computes an own solve (`solve_modules`) and of the OpenCV, numpy and
    scipy versions; None when that source cannot be read (then no digest is made and nothing is reused)."""
    with _code_lock:
        return _code_digest()


@functools.cache
def _code_digest() -> str | None:
    h = hashlib.sha256(f"cv2 {cv2.__version__}; numpy {np.__version__}; scipy {metadata.version('scipy')}".encode())
    try:
        for name in solve_modules():
            h.update(name.encode() + b"\0" + _source(name).read_bytes() + b"\0")
    except OSError:
        return None
    return h.hexdigest()


def own_solve_digest(board: Board, corners: Mapping[str, np.ndarray], failures: Mapping[str, str],
                     image_size: tuple[int, int], options: CalibrationOptions, exclude: Sequence[str],
                     notes: Sequence[str], resample: int) -> str | None:
    """sha256 (hex) of the inputs of `solve_location` (the same arguments: corners stop → (N, 2) px, failures
    stop → reason, image size (width, height) px, the exclusions' order ignored) and of `code_digest`. None
    when the code's source cannot be read or an input has no stable text form (its repr names an address)."""
    code = code_digest()
    described = f"{board!r}\n{options!r}"
    if code is None or " at 0x" in described:
        return None
    h = hashlib.sha256(f"own-solve/1\n{code}\n{described}\n{tuple(image_size)!r}\nresample {int(resample)}\n"
                       f"exclude {sorted(set(exclude) & set(corners))!r}\nnotes {list(notes)!r}\n"
                       f"failures {sorted(failures.items())!r}\n".encode())
    for stop in sorted(corners):
        c = np.ascontiguousarray(corners[stop], dtype=np.float64)
        unseen = np.isnan(c)
        h.update(f"view {stop!r} {c.shape!r}\n".encode())
        h.update(np.where(unseen, 0.0, c).tobytes() + np.packbits(unseen).tobytes())
    return h.hexdigest()
