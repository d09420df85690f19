"""The locations' colours (RGB, 0-255), one per location index, shared by the scene, the robot chain and the
live stream."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

PALETTE = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)],
                   dtype=np.uint8)


def location_color(index: int) -> NDArray[np.uint8]:
    """The colour of the location at `index` (RGB uint8), the palette repeating after ten."""
    color: NDArray[np.uint8] = PALETTE[index % len(PALETTE)]
    return color


def packed(color: NDArray[np.uint8] | tuple[int, int, int], n: int = 1) -> NDArray[np.uint32]:
    """`color` (RGB 0-255) as `n` opaque 0xRRGGBBAA values: the form rerun stores, so it converts nothing."""
    r, g, b = (int(c) for c in color[:3])
    return np.full(n, (r << 24) | (g << 16) | (b << 8) | 0xFF, dtype=np.uint32)


def radii(*values: float) -> NDArray[np.float32]:
    """Radii (scene units: mm in 3D, px in 2D) as the float32 array rerun stores: a Python list costs it a type
    inference per call (≈ 3 × the time of the whole archetype for one-element batches)."""
    return np.array(values, dtype=np.float32)


def packed_rows(colors: NDArray[np.uint8]) -> NDArray[np.uint32]:
    """RGB rows (n, 3) uint8 as n opaque 0xRRGGBBAA values (what rerun makes of them)."""
    c = np.asarray(colors, dtype=np.uint32).reshape(-1, 3)
    return ((c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | 0xFF).astype(np.uint32, copy=False)
