"""The digest of the inputs of a location's own solve (`analysis.solve_location`), stored with its calibration
(`calibration.own_solve_digest`): a re-solve whose inputs for a location are those the stored own solve was
made from takes that solve as stored (`services.resolve`) instead of calibrating it again.

The inputs are everything `solve_location`'s own calibration, resampled σ and verdict are a function of: the
board, every detected view's corners (px, as float64, NaN rows of a partial view kept as such), the stops whose
board was not found, the exclusions, the image size (px), the calibration options, the detection notes and the
resampling's group count; and the code that computes it: the source of `vantage.core` and of
`vantage.services.analysis`, and the versions of OpenCV, numpy and scipy. A change to any of them gives another
digest, and the own solve is computed again.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Mapping, Sequence
from importlib import metadata, resources
from pathlib import Path

import cv2
import numpy as np

from vantage.core.board import Board
from vantage.core.calibration import CalibrationOptions


@functools.cache
def code_digest() -> str | None:
    """sha256 (hex) of the source that computes an own solve (every module of `vantage.core`, and
    `vantage.services.analysis`) and of the OpenCV, numpy and scipy versions; None when the source cannot
    be read (then no digest is made and nothing is reused)."""
    h = hashlib.sha256(f"cv2 {cv2.__version__}; numpy {np.__version__}; scipy {metadata.version('scipy')}".encode())
    try:
        core = Path(str(resources.files("vantage.core")))
        files = sorted(core.rglob("*.py")) + [Path(str(resources.files("vantage.services"))) / "analysis.py"]
        for path in files:
            h.update(path.relative_to(core.parent).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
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
                       f"exclude {sorted(set(exclude))!r}\nnotes {list(notes)!r}\n"
                       f"failures {sorted(failures.items())!r}\n".encode())
    for stop in sorted(corners):
        c = np.ascontiguousarray(corners[stop], dtype=np.float64)
        unseen = np.isnan(c)
        h.update(f"view {stop!r} {c.shape!r}\n".encode())
        h.update(np.where(unseen, 0.0, c).tobytes() + np.packbits(unseen).tobytes())
    return h.hexdigest()
