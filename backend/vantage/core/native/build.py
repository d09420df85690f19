"""Compile the native kernels (`vantage.core.native`) next to their loader: `python -m vantage.core.native.build`.

Uses `$CC` (default `cc`, else `gcc`) with `-O3 -ffp-contract=off`: no fused multiply–add and no fast-math, so
every value is its numpy reference's to the bit. Written to a temporary file and moved into place, so a failed or
interrupted build leaves the previous library (or none) as it was. Exits non-zero, naming the compiler's complaint,
when it cannot build; the product then runs the numpy references (the same figures, slower).
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE = Path(__file__).with_name("jacobian.c")
FLAGS = ("-std=c99", "-O3", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared")


def build(out: Path | None = None, cc: str | None = None) -> Path:
    """Compile `SOURCE` into `out` (default: the library the loader reads); the path written. Raises
    `RuntimeError` with the compiler's output when it fails or is missing."""
    from vantage.core.native import LIBRARY

    target = out or LIBRARY
    compiler = shlex.split(cc or os.environ.get("CC") or ("cc" if shutil.which("cc") or not shutil.which("gcc")
                                                            else "gcc"))
    fd, tmp = tempfile.mkstemp(prefix=".build-", suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        try:
            done = subprocess.run([*compiler, *FLAGS, "-o", tmp, str(SOURCE)], capture_output=True, text=True)
        except OSError as exc:
            raise RuntimeError(f"cannot run the C compiler {compiler[0]!r}: {exc}") from None
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(compiler)} failed on {SOURCE.name}:\n{done.stderr.strip()}")
        os.chmod(tmp, 0o755)  # mkstemp's file is private; a library is read by whoever runs the product
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def main() -> None:
    try:
        path = build()
    except RuntimeError as exc:
        print(f"vantage native kernels not built: {exc}\n(the numpy references run instead: same figures, "
              "slower)", file=sys.stderr)
        sys.exit(1)
    print(f"built {path}")


if __name__ == "__main__":
    main()
