"""Laser-tracker readings: an SMR fixed to the board, measured in the tracker frame with noise.

The SMR sits at `smr_offset_mm` from the board centre (the mean of p1…p4 of the inner-corner extent),
in the board frame. The default offset is zero — the SMR at the board centre on the board plane —
because the app registers the board centre to the tracker points; any other offset makes the
board's orientation leak into the detection error.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vantage.core.board import Board
from vantage.core.rotation import matrix_from_zyx
from vantage.core.simulate.geometry import Mat4, rigid
from vantage.core.simulate.scenario import TrackerSpec


def tracker_from_world(spec: TrackerSpec) -> Mat4:
    """4×4 tracker_from_world: R = Rz(α)·Ry(β)·Rx(γ) from `rzyx_deg`, translation `translation_mm` (mm)."""
    a, b, g = np.radians(spec.rzyx_deg)
    return rigid(matrix_from_zyx(a, b, g), spec.translation_mm)


def smr_world(board: Board, world_from_board: list[Mat4], spec: TrackerSpec) -> NDArray[np.float64]:
    """(M, 3) true SMR positions per stop in the world frame, mm."""
    p_board = np.append(board.centre_board() + np.asarray(spec.smr_offset_mm, dtype=np.float64), 1.0)
    return np.array([(T @ p_board)[:3] for T in world_from_board]).reshape(-1, 3)


def tracker_readings(tracker_from_world_: Mat4, p_world: NDArray[np.float64], noise_mm: float,
                     rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(true, measured) SMR positions (M, 3) in the tracker frame, mm; measured adds N(0, noise_mm²) per axis."""
    p_true = p_world @ tracker_from_world_[:3, :3].T + tracker_from_world_[:3, 3]
    return p_true, p_true + noise_mm * rng.standard_normal(p_true.shape)
