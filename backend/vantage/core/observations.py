"""Whether one view's corners can carry a board pose: enough of them, not all on one line.

A view of a partial board (cut by the image border, or a target whose corners carry ids) keeps only the
corners it sees. A pose (6 parameters) from fewer than MIN_POSE_CORNERS corners, or from corners on one
line (the rotation about that line is then unobservable), is not stable: such a view is refused with that
reason instead of pulling the calibration.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

#: Fewest corners of a view whose pose is solved (a homography needs 4; 6 leave a margin for noise).
MIN_POSE_CORNERS = 6
#: Corners are collinear when their spread across their principal line is below this fraction of the spread
#: along it (singular values of the centred board points).
COLLINEAR_RATIO = 0.01


def pose_support_problem(object_points_mm: ArrayLike) -> str | None:
    """Why the corners of one view cannot carry a stable pose, or None when they can.

    `object_points_mm` (n, 3) or (n, 2) board-frame points of the view's corners, mm (z = 0 on the board).
    The reason names the count and, for collinear corners, the singular values of the centred points (mm).
    """
    pts = np.asarray(object_points_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        return f"board points must be (n, 2) or (n, 3) mm, got shape {pts.shape}"
    n = len(pts)
    if n < MIN_POSE_CORNERS:
        return f"{n} corners, a stable pose needs at least {MIN_POSE_CORNERS}"
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[1] < COLLINEAR_RATIO * s[0]:
        return (f"its {n} corners lie on one line (singular values {s[0]:.3g}, {s[1]:.3g} mm): the rotation "
                "about that line is not observable, a stable pose needs corners off it")
    return None
