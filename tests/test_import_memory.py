"""What an importing process holds in memory: the modules it loads, and the filter study's one burst at a time.

scipy costs every process that imports it 38–50 MB per heavy submodule (spatial, optimize, sparse, linalg),
and an import of a session without a robot needs none of it, so the processes that run imports (the API
server, the task-queue worker, the CLI) load it only where a function needs it (bench/README.md, benchmark 3).
Checked by what a fresh interpreter has in `sys.modules`, never by its RSS (that is the benchmark's job)."""

from __future__ import annotations

import json
import subprocess
import sys
import weakref
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
import pytest

from tests.test_cli_startup import loaded_packages
from vantage.core.board import Board
from vantage.core.filters import DEFAULT_FILTERS, filter_study

#: The entry points whose processes run an import job: the API server, the task-queue worker, the CLI, the
#: import service itself and its detection pool.
ENTRY_POINTS = ("vantage.api.app", "vantage.jobs.contrib.procrastinate", "vantage.cli.main",
                "vantage.services.importer", "vantage.services.import_run", "vantage.services.detection_pool")


#: Entry points that load no Rerun SDK either (≈ 56 MB): the API server imports it when a recording or the
#: viewer's files are first asked for.
NO_RERUN = ("vantage.api.app",)


@pytest.mark.parametrize("module", ENTRY_POINTS)
def test_the_processes_that_import_load_no_scipy(module: str) -> None:
    probe = (f"import sys, {module}; print(sorted(m for m in sys.modules "
             "if m.split('.')[0] in ('scipy', 'rerun', 'rerun_bindings')))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, check=True)
    loaded = json.loads(done.stdout.strip().replace("'", '"'))
    assert [m for m in loaded if m.split(".")[0] == "scipy"] == [], f"importing {module} loads scipy"
    if module in NO_RERUN:
        assert loaded == [], f"importing {module} loads the Rerun SDK: {loaded[:5]}"


def test_an_import_without_a_robot_loads_no_scipy(tmp_path: Path, simulated, monkeypatch) -> None:
    _, zip_path = simulated(locations=1, stops=3, burst=4)
    monkeypatch.setenv("VANTAGE_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("VANTAGE_DATABASE_URL", "")
    loaded, done = loaded_packages("import", zip_path)
    assert done.returncode == 0, done.stderr
    assert "scipy" not in loaded, "an import of a tracker session (detection, calibration, σ, study) loaded scipy"


class _Bursts(Mapping[str, list[np.ndarray]]):
    """stop → a fresh copy of its burst on every access, as the import's lazy mapping decodes one; records, when
    each burst is taken, how many frames of the bursts taken before are still alive."""

    def __init__(self, bursts: dict[str, list[np.ndarray]]) -> None:
        self._bursts = bursts
        self._frames: list[weakref.ref[np.ndarray]] = []
        self.alive_when_taken: list[int] = []

    def __getitem__(self, stop: str) -> list[np.ndarray]:
        self.alive_when_taken.append(sum(r() is not None for r in self._frames))
        burst = [f.copy() for f in self._bursts[stop]]
        self._frames += [weakref.ref(f) for f in burst]
        return burst

    def __iter__(self) -> Iterator[str]:
        return iter(self._bursts)

    def __len__(self) -> int:
        return len(self._bursts)


def test_the_filter_study_holds_one_burst_at_a_time() -> None:
    board = Board(cols=5, rows=4, square_mm=10.0)
    rng = np.random.default_rng(0)
    bursts = {s: [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(4)] for s in ("01", "02", "03")}
    lazy = _Bursts(bursts)
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    filter_study(lazy, lambda _u8, _f32: None, K, np.zeros(5), board, DEFAULT_FILTERS[:3], resamples=0)
    assert lazy.alive_when_taken == [0, 0, 0], (
        f"bursts of earlier stops still alive when the next was decoded: {lazy.alive_when_taken}")
