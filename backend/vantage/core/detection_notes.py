"""Warnings about a set of detections of one board: a board declared smaller than the printed grid, and
views whose corner labels are close to the other valid order (README "Detection on real images")."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

from vantage.core.board import Board
from vantage.core.detection import Detection


def board_size_hint(detections: Sequence[Detection], board: Board) -> str | None:
    """A warning when the printed grid looks larger than the declared `board`, naming the likely size; else None.

    Evidence per view: a found grid that continues past its edges (`Detection.extra_grid`), or, where the
    board was not found, a probe grid at least as large as the board both ways (`Detection.grid_seen`).
    The likely size adds to the declared one the extra columns and rows most views agree on.
    """
    extras: list[tuple[int, int]] = []
    for d in detections:
        if d.found and d.extra_grid != (0, 0):
            extras.append(d.extra_grid)
        elif not d.found and d.grid_seen is not None:
            c, r = d.grid_seen
            for cc, rr in ((c, r), (r, c)):
                if cc >= board.cols and rr >= board.rows and (cc, rr) != board.pattern_size:
                    extras.append((cc - board.cols, rr - board.rows))
                    break
    n = len(detections)
    if not extras or len(extras) < max(2, n // 3):
        return None
    (dc, dr), _ = Counter(extras).most_common(1)[0]
    part = sum(d.found and d.extra_grid != (0, 0) for d in detections)
    return (f"the declared board {board.cols}x{board.rows} (inner corners) looks too small: in {len(extras)} of {n} "
            f"views the printed grid continues past it ({part} of them detected as a part of the larger grid, "
            f"{len(extras) - part} not found); the board likely has {board.cols + dc}x{board.rows + dr} inner "
            "corners — check the board size")


#: A view whose corner order the image rule decided by less than this (difference of cosines, 0…2) is
#: close to the other valid order: a small turn of the board would swap its labels and flip its Δy.
LOW_ORDER_MARGIN = 0.25


def low_margin_views(detections: Sequence[Detection], threshold: float = LOW_ORDER_MARGIN) -> list[Detection]:
    """Found views whose labels the image rule decided (square boards, cols + rows even, or an unclear
    colour test) with `order_margin` below `threshold`, smallest margin first."""
    low = [d for d in detections if d.found and d.order_rule == "image" and d.order_margin < threshold]
    return sorted(low, key=lambda d: d.order_margin)


def low_margin_warning(detections: Sequence[Detection], threshold: float = LOW_ORDER_MARGIN) -> str | None:
    """One sentence naming the views of `low_margin_views`, or None."""
    low = low_margin_views(detections, threshold)
    if not low:
        return None
    names = ", ".join(f"{d.name} ({d.order_margin:.2f})" for d in low)
    return (f"corner labels of {len(low)} view(s) were decided by the board's direction in the image with a "
            f"small margin (below {threshold}; 0 = the other order would win): {names}; their Δy could flip "
            "sign — turn the board further from the tie (45° in the image for a square board) or use a board "
            "with cols + rows odd")
