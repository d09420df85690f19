"""The benchmarks' own CPU load (`bench.load.CpuLoad`) ends by itself and is ended by its block; the import
child's RSS sampler files its samples by import step (benchmark 3's breakdown)."""

from __future__ import annotations

import pytest
from bench.import_child import RssSampler, rss_mib
from bench.load import CpuLoad


def test_cpu_load_processes_end_by_themselves() -> None:
    with CpuLoad(2, 0.3) as load:
        procs = list(load._procs)
        assert len(procs) == 2
        codes = [p.wait(timeout=60) for p in procs]  # no terminate: they stop at their own deadline
    assert codes == [0, 0]


def test_cpu_load_is_ended_with_its_block() -> None:
    with CpuLoad(1, 600.0) as load:
        procs = list(load._procs)
        assert load.running() == 1
    assert all(p.returncode is not None for p in procs)  # terminated and reaped on leaving the block
    assert load.running() == 0


@pytest.mark.parametrize(("processes", "seconds"), [(-1, 1.0), (1, 0.0), (1, float("nan"))])
def test_cpu_load_refuses_bad_bounds(processes: int, seconds: float) -> None:
    with pytest.raises(ValueError, match="CpuLoad needs"):
        CpuLoad(processes, seconds)


def test_rss_sampler_files_samples_by_step() -> None:
    sampler = RssSampler()
    for k in range(12):
        sampler.progress(0.1 + 0.01 * k, f"detecting the board: {k}/12 images")
    sampler.progress(0.9, "storing images and results")
    sampler.stop()
    steps = sampler.by_step()
    assert [s["step"] for s in steps] == ["starting", "detecting the board", "storing images and results"]
    detecting = steps[1]
    assert len(detecting["progress_mib"]) == 11  # 12 reports: the RSS at each tenth of them
    assert detecting["progress_mib"][0][0] == 0.1 and detecting["progress_mib"][-1][0] == 0.21
    assert 0 < float(detecting["first_mib"]) <= float(detecting["peak_mib"]) <= rss_mib() + 50
