"""Benchmark 22's figure, the growth exponent of t ∝ n^b, is the least-squares slope on log-log axes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bench.import_growth import growth_exponent


def test_a_power_law_gives_its_own_exponent() -> None:
    n = [50, 100, 200, 400]
    assert growth_exponent(n, [0.02 * x**1.5 for x in n]) == pytest.approx(1.5, rel=1e-12)
    assert growth_exponent(n, [7.0 for _ in n]) == pytest.approx(0.0, abs=1e-12)


def test_two_sizes_give_the_ratio_of_their_logarithms() -> None:
    assert growth_exponent([50, 400], [2.0, 17.0]) == pytest.approx(math.log(8.5) / math.log(8), rel=1e-12)


def test_the_slope_is_a_least_squares_fit_over_every_size() -> None:
    # noisy times: the fit is the least-squares line on log-log axes, not the end points' ratio
    n = [50, 100, 200, 400]
    t = [2.2, 3.9, 8.6, 16.8]
    x, y = np.log(n), np.log(t)
    expected = np.sum((x - x.mean()) * (y - y.mean())) / np.sum((x - x.mean()) ** 2)  # the normal equations' slope
    assert growth_exponent(n, t) == pytest.approx(expected, rel=1e-12)
    assert growth_exponent(n, t) != pytest.approx(math.log(16.8 / 2.2) / math.log(8), rel=1e-3)


@pytest.mark.parametrize(("n", "t"), [([50], [1.0]), ([50, 50], [1.0, 2.0]), ([50, 100], [1.0, 0.0]),
                                      ([0, 100], [1.0, 2.0]), ([50, 100], [1.0])])
def test_too_few_or_not_positive_figures_are_refused(n: list[float], t: list[float]) -> None:
    with pytest.raises(ValueError, match="growth_exponent needs"):
        growth_exponent(n, t)
