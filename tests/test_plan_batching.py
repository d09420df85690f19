"""How a plan is cut up: survey batches propagated together in memory-bounded groups (`PlanBudget.propagation_group`),
the survey's normal equations written in place and handed to the propagation as the survey made them, and the
square-size check by whole-array differences — none of it may change a figure."""

from __future__ import annotations

import numpy as np
import pytest

from vantage.core import plan_propagation as prop
from vantage.core import planner, planner_budget
from vantage.core.plan_cell import cell_from_dict, plan_cell

_RAIL = {"start_mm": [-840.0, -1050.0, 385.0], "direction": [1.0, 0.0, 0.0], "length_mm": 1330.0}


def test_a_propagation_group_is_whole_batches_within_the_memory_bound() -> None:
    assert planner.PlanBudget().propagation_group(64, 8) == planner_budget.PROPAGATION_GROUP   # 256: 4 batches
    assert planner.PlanBudget().propagation_group(48, 8) == 240                               # whole batches only
    # 12 stops: 720·144 + 8000·12 = 199 680 bytes a candidate, so 1 MiB holds 5 of them
    assert planner.PlanBudget(max_memory_mb=1.0).propagation_group(1, 12) == 5
    assert planner.PlanBudget(max_memory_mb=1.0).propagation_group(2, 12) == 4
    assert planner.PlanBudget(max_memory_mb=1.0).propagation_group(64, 12) == 64             # one batch at least


def test_grouped_propagation_gives_every_figure_of_batch_by_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    # 150 candidates: batches of 64, 64 and 22, propagated as one group or each on its own
    cell_file = cell_from_dict({"candidates": {"rail": {**_RAIL, "step_mm": 1330.0 / 149}}})
    calls: list[int] = []
    propagate = prop.propagate

    def counted(normal: np.ndarray, *args: object, **kwargs: object) -> dict:
        calls.append(len(normal))
        return propagate(normal, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(prop, "propagate", counted)
    grouped = plan_cell(cell_file, 4)
    assert calls == [150]
    calls.clear()
    monkeypatch.setattr(planner_budget, "PROPAGATION_GROUP", 1)
    by_batch = plan_cell(cell_file, 4)
    assert calls == [64, 64, 22]
    assert grouped["candidates"] == by_batch["candidates"] and grouped["best"] == by_batch["best"]


def test_the_propagation_is_given_the_surveys_normal_equations_as_they_were_made(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Same values, in the same memory: each batch's survey writes its rows of the group's C-ordered normal
    equations in place (no gather, no copy for the propagation), so the propagation's sums over stops add in the
    same order whatever the grouping."""
    cell_file = cell_from_dict({"candidates": {"rail": {**_RAIL, "step_mm": 1330.0 / 99}}})
    surveyed: list[np.ndarray] = []
    given: list[np.ndarray] = []
    survey, propagate = prop.survey, prop.propagate

    def keep_survey(*args: object, **kwargs: object) -> tuple:
        out = survey(*args, **kwargs)  # type: ignore[arg-type]
        surveyed.append(out[2])
        return out

    def keep_given(normal: np.ndarray, *args: object, **kwargs: object) -> dict:
        given.append(normal)
        return propagate(normal, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(prop, "survey", keep_survey)
    monkeypatch.setattr(prop, "propagate", keep_given)
    plan_cell(cell_file, 4)
    batches = surveyed[1:]                                 # the first survey is the shared pool's
    assert len(batches) == 2 and len(given) == 1
    whole = np.concatenate(batches)
    assert np.array_equal(given[0], whole)                # every candidate of this cell is usable
    assert all(np.shares_memory(given[0], b) for b in batches)   # written in place, handed over as it is
    assert given[0].flags.c_contiguous


def _square_side_by_side(u: np.ndarray, v: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """The smallest side (px) of each stop, pair of neighbouring corners by pair: the check's plain definition."""
    C, M, _ = u.shape
    out = np.empty((C, M))
    for c in range(C):
        for m in range(M):
            U, V = u[c, m].reshape(rows, cols), v[c, m].reshape(rows, cols)
            sides = [(U[i, j + 1] - U[i, j]) ** 2 + (V[i, j + 1] - V[i, j]) ** 2
                     for i in range(rows) for j in range(cols - 1)]
            sides += [(U[i + 1, j] - U[i, j]) ** 2 + (V[i + 1, j] - V[i, j]) ** 2
                      for i in range(rows - 1) for j in range(cols)]
            out[c, m] = np.sqrt(min(sides))
    return out


@pytest.mark.parametrize(("C", "M", "rows", "cols"), [(3, 4, 8, 11), (2, 3, 2, 2), (1, 2, 3, 7), (2, 2, 13, 3)])
def test_the_smallest_square_is_that_of_the_neighbouring_corners(C: int, M: int, rows: int, cols: int) -> None:
    rng = np.random.default_rng(rows * 100 + cols)
    u = rng.uniform(0.0, 1920.0, (C, M, rows * cols))
    v = rng.uniform(0.0, 1200.0, (C, M, rows * cols))
    got = prop._smallest_square_px(u, v, (rows, cols))
    assert np.array_equal(got, _square_side_by_side(u, v, rows, cols))
