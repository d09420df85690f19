"""The planner's registration projection against the import's own registration (`core.registration`)."""

from __future__ import annotations

import numpy as np

from vantage.core.plan_propagation import registration_projection
from vantage.core.registration import kabsch, line_fit


def _residual(fit, c: np.ndarray, p: np.ndarray) -> np.ndarray:
    R, t = fit(c, p)
    out: np.ndarray = (c @ R.T + t - p).ravel()
    return out


def _stops(collinear: bool, rng: np.random.Generator) -> np.ndarray:
    """(6, 3) board centres, mm: on a 300 mm line (with 0.1 mm of pose noise off it) or spread in 3-D."""
    s = np.linspace(-150.0, 150.0, 6)
    line = np.outer(s, [0.6, 0.8, 0.0]) + [100.0, -50.0, 1200.0]
    if collinear:
        return line + rng.normal(0.0, 0.1, line.shape)
    return line + rng.normal(0.0, 80.0, line.shape)


def test_projection_is_the_registrations_first_order_residual() -> None:
    """P·e is the residual the import's registration leaves for small errors e of the camera's centres (mm):
    Kabsch's (6 dof removed) on spread stops, the line fit's (5: the roll about the line is not fitted) on
    stops the import calls collinear. The old projection (6 dof on noisy collinear stops) fails the latter."""
    rng = np.random.default_rng(3)
    for collinear, fit, dof in ((False, kabsch, 6), (True, line_fit, 5)):
        c = _stops(collinear, rng)
        P = registration_projection(c[None], np.ones((1, 6)))[0]
        assert abs(np.trace(P) - (18 - dof)) < 1e-6
        e = rng.normal(0.0, 1e-4, c.shape)
        got = _residual(fit, c + e, c)
        assert np.allclose(got, P @ e.ravel(), atol=2e-6), np.abs(got - P @ e.ravel()).max()
