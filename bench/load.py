"""A CPU load the benchmarks make themselves: busy processes that stop on their own.

`CpuLoad(processes, seconds)` starts `processes` Python processes, each spinning on the CPU (at the
benchmark's own priority) until `seconds` have passed, then exiting by itself; leaving the `with` block
terminates those still running. So a benchmark can measure "on a loaded machine" without relying on
whatever else the machine is doing, and a crashed benchmark cannot leave the load behind for longer
than `seconds`.
"""

from __future__ import annotations

import os
import subprocess
import sys
from types import TracebackType

#: Each busy process: spin until its deadline (monotonic seconds from its start), then exit.
_SPIN = "import sys, time\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    pass\n"


def default_processes() -> int:
    """Busy processes for "a loaded machine": two per core this process may run on (a 1-minute load of
    about twice the cores, as the shared 2-core machines show when other jobs run)."""
    return 2 * len(os.sched_getaffinity(0))


class CpuLoad:
    """`processes` busy processes for at most `seconds` s each (see the module docstring)."""

    def __init__(self, processes: int, seconds: float) -> None:
        if processes < 0 or not seconds > 0:
            raise ValueError(f"CpuLoad needs processes >= 0 and seconds > 0, got {processes} and {seconds}")
        self.processes, self.seconds = processes, seconds
        self._procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> CpuLoad:
        self._procs = [subprocess.Popen([sys.executable, "-c", _SPIN, repr(self.seconds)],
                                        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
                       for _ in range(self.processes)]
        return self

    def running(self) -> int:
        """How many of the busy processes are still spinning."""
        return sum(p.poll() is None for p in self._procs)

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for p in self._procs:
            if p.poll() is None:
                p.terminate()
        for p in self._procs:
            p.wait()
        self._procs = []
