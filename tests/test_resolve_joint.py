"""The re-solve's joint model is solved ahead, beside the own solves, and taken only where the own solves used its
views (`services.resolve_joint`); the figures it gives equal a fresh import's (tests/test_resolve_job.py)."""

from __future__ import annotations

import threading
from concurrent.futures import Future
from types import SimpleNamespace

import numpy as np
import pytest

from tests.sessions_support import exclude_views
from vantage.services import intrinsics as intrinsics_svc
from vantage.services.resolve_joint import JointAhead

pytestmark = [pytest.mark.slow, pytest.mark.postgres]


def test_a_resolve_solves_the_joint_model_once_on_its_own_thread_beside_the_own_solves(
        client, imported_session, monkeypatch) -> None:
    """Under shared intrinsics the re-solve after an exclusion and its undo each solve the joint model exactly once
    (the one started ahead is taken: no second solve in `apply_mode`), on the re-solve's thread for it, while the
    changed location's own solve runs on the job's."""
    real = intrinsics_svc.joint_model_of
    threads: list[str] = []

    def recorded(*args, **kwargs):
        threads.append(threading.current_thread().name)
        return real(*args, **kwargs)

    monkeypatch.setattr(intrinsics_svc, "joint_model_of", recorded)
    for stops in (["02"], []):
        threads.clear()
        job, _ = exclude_views(client, imported_session.session_id, "LOC2", stops)
        assert job["status"] == "done", job
        assert len(threads) == 1 and threads[0].startswith("vantage-resolve"), threads


def _outcome(label: str, views: list[tuple[str, np.ndarray, bool]]) -> SimpleNamespace:
    """What `JointAhead.model` reads of an own solve: label, source and each view's stop, state and corners (px)."""
    return SimpleNamespace(label=label, source="images", views=[
        SimpleNamespace(stop=stop, detected=True, excluded=excluded, corners_px=c) for stop, c, excluded in views])


@pytest.mark.parametrize("change", ["none", "corner", "excluded", "stop", "location", "failed"])
def test_the_model_ahead_is_taken_only_where_the_own_solves_used_its_views(change) -> None:
    """The model solved ahead is taken when the own solves used its views stop for stop and corner for corner
    (NaN rows of a partial view equal); a moved corner, another exclusion, stop or location, or a failed solve:
    None (`apply_mode` solves it again)."""
    a = np.array([[1.0, 2.0], [np.nan, np.nan], [3.0, 4.0]])
    b = np.array([[5.0, 6.0], [7.0, 8.0], [9.0, 10.0]])
    future: Future = Future()
    if change == "failed":
        future.set_exception(ValueError("no joint solve"))
    else:
        future.set_result("the model")
    ahead = JointAhead({"LOC1": [("01", a), ("02", b)], "LOC2": [("01", b)]}, future)
    views = {"LOC1": [("01", a.copy(), False), ("02", b.copy(), False)], "LOC2": [("01", b.copy(), False)]}
    if change == "corner":
        views["LOC1"][1][1][2, 0] += 1e-12
    elif change == "excluded":
        views["LOC1"].append(("03", b.copy(), False))
    elif change == "stop":
        views["LOC2"] = [("02", b.copy(), False)]
    elif change == "location":
        views = {"LOC1": views["LOC1"], "LOC3": views["LOC2"]}
    if change != "excluded":
        views["LOC1"].append(("04", b.copy(), True))  # an excluded view is not one the model used
    got = ahead.model([_outcome(label, v) for label, v in views.items()])  # type: ignore[arg-type]
    assert got == ("the model" if change == "none" else None)
