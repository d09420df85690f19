"""Row 15's allocator prime (`bench.handeye_stage.prime_allocator`): in a fresh process, a few MB-sized
temporaries allocated, written and freed each call (as the calibration's jackknife does) fault their pages in
every call — the first free raises glibc's mmap threshold only to one block's size and its trim threshold to
twice that, below what the call frees at once, so the heap's top is given back each call — and no longer do
once the prime has raised both. Counted with minor page faults (`resource.getrusage`), in fresh interpreters,
on glibc only."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from tests.conftest import REPO_ROOT

CHILD = """
import resource, sys
import numpy as np
if sys.argv[1] == "prime":
    from bench.handeye_stage import prime_allocator
    prime_allocator()
def call():
    xs = [np.ones(4 * 2**20 // 8) for _ in range(3)]  # 3 × 4 MiB at once, written: every page touched
    return sum(float(a[::512].sum()) for a in xs)
call()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    call()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
"""


def _faults(mode: str) -> int:
    proc = subprocess.run([sys.executable, "-c", CHILD, mode], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=60, check=True)
    return int(proc.stdout.strip())


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="glibc's dynamic mmap threshold")
def test_prime_stops_per_call_page_faults_of_few_mb_temporaries() -> None:
    cold, primed = _faults("cold"), _faults("prime")
    pages = 5 * 3 * 4 * 2**20 // 4096  # 5 calls of 3 × 4 MiB in 4 kB pages
    assert cold >= pages // 4, f"fresh process: {cold} faults for 5 calls of {pages} pages, expected ≥ 1/4"
    assert primed < pages // 20, f"primed: {primed} faults for 5 calls, expected almost none (cold {cold})"
