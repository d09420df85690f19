"""The benchmarks cannot rot: `python -m bench.run --quick` runs every benchmark on tiny inputs.

Only the shape of the output is checked — every id of `bench.run.BENCHMARKS`, finite values, a target
and a verdict each. The timings of a quick run mean nothing and the targets are not asserted (timed
assertions do not belong in tests; `make bench` measures them).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO_ROOT

KEYS = {"id", "name", "value", "unit", "target", "meets", "baseline", "repeats"}


@pytest.mark.slow
def test_quick_run_reports_all_eight_benchmarks(tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    proc = subprocess.run([sys.executable, "-m", "bench.run", "--quick", "--out", str(out)], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(out.read_text())
    results = doc["results"]
    from bench.run import BENCHMARKS

    assert [r["id"] for r in results] == sorted(BENCHMARKS)
    for r in results:
        assert KEYS <= set(r), f"benchmark {r.get('id')} lacks {KEYS - set(r)}"
        assert isinstance(r["value"], float) and math.isfinite(r["value"]), r
        assert r["target"].split()[0] in ("<=", ">="), r["target"]
        assert isinstance(r["meets"], bool) and r["repeats"] >= 1
    assert doc["quick"] is True and doc["machine"]["nproc"] >= 1
    assert "| 8 |" in proc.stdout  # the printed table


def test_targets_are_judged_in_both_directions() -> None:
    from bench.common import result

    assert result(1, "n", 1.05, "×", "<= 1.10", "b", 3)["meets"] is True
    assert result(1, "n", 1.2, "×", "<= 1.10", "b", 3)["meets"] is False
    assert result(2, "n", 1.9, "×", ">= 1.8", "b", 3)["meets"] is True
    assert result(4, "n", 900.0, "×", ">= 50", "b", 3, residual_ok=False)["meets"] is False
