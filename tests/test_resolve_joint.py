"""The re-solve's joint model is solved ahead, beside the own solves, and taken only where the own solves used its
views (`services.resolve_joint`); the figures it gives equal a fresh import's (tests/test_resolve_job.py)."""

from __future__ import annotations

import importlib
import threading
from concurrent.futures import Future
from types import SimpleNamespace

import numpy as np
import pytest

from tests.sessions_support import exclude_views
from vantage.services import intrinsics as intrinsics_svc
from vantage.services.resolve_joint import JointAhead

pytestmark = [pytest.mark.slow, pytest.mark.postgres]


@pytest.fixture
def imported_spec() -> dict:
    """The default session (3 locations × 6 stops) with its robot's flange poses: each location has a hand-eye."""
    return {"robot": True}


def test_a_resolve_solves_the_joint_model_once_on_its_own_thread_beside_the_own_solves(
        client, imported_session, monkeypatch) -> None:
    """Under shared intrinsics the re-solve after an exclusion and its undo each solve the joint model exactly once
    (the one started ahead is taken: no second solve in `apply_mode`), on the re-solve's thread for it, while the
    changed location's own solve runs on the job's; its jackknife after it on that thread, while the job solves
    LOC2's hand-eye (which needs only the joint solve's poses)."""
    from vantage.core import intrinsics as intr
    from vantage.core import resampling

    threads: dict[str, list[str]] = {"solve": [], "jackknife": []}

    def recorded(name, real):
        def call(*args, **kwargs):
            threads[name].append(threading.current_thread().name)
            return real(*args, **kwargs)
        return call

    measure = importlib.import_module("vantage.services.pipeline.measure")  # the package's `measure` is the stage

    solved_handeye = threading.Event()
    waited: list[bool] = []
    real_jackknife, real_handeye = resampling.resample_calibration, measure.solve

    def jackknife(*args, **kwargs):
        if threading.current_thread().name.startswith("vantage-resolve"):
            # the joint model's jackknife ends only once LOC2's hand-eye is solved: it is solved beside it
            waited.append(solved_handeye.wait(timeout=60))
        return real_jackknife(*args, **kwargs)

    def handeye(*args, **kwargs):
        solved_handeye.set()
        return real_handeye(*args, **kwargs)

    monkeypatch.setattr(intr, "joint_calibrate", recorded("solve", intr.joint_calibrate))
    monkeypatch.setattr(resampling, "resample_calibration", recorded("jackknife", jackknife))
    monkeypatch.setattr(measure, "solve", handeye)
    for stops in (["02"], []):
        for seen in threads.values():
            seen.clear()
        solved_handeye.clear()
        job, _ = exclude_views(client, imported_session.session_id, "LOC2", stops)
        assert job["status"] == "done", job
        assert len(threads["solve"]) == 1 and threads["solve"][0].startswith("vantage-resolve"), threads
        # the joint model's jackknife on that thread too (LOC2's own jackknife on the job's)
        assert sum(t.startswith("vantage-resolve") for t in threads["jackknife"]) == 1, threads
        assert waited.pop() is True, "LOC2's hand-eye was not solved while the joint model's jackknife ran"


def _outcome(label: str, views: list[tuple[str, np.ndarray, bool]]) -> SimpleNamespace:
    """What `JointAhead.model` reads of an own solve: label, source and each view's stop, state and corners (px)."""
    return SimpleNamespace(label=label, source="images", views=[
        SimpleNamespace(stop=stop, detected=True, excluded=excluded, corners_px=c) for stop, c, excluded in views])


@pytest.mark.parametrize("change", ["none", "corner", "excluded", "stop", "location", "failed"])
def test_the_model_ahead_is_taken_only_where_the_own_solves_used_its_views(change, monkeypatch) -> None:
    """The model solved ahead is taken when the own solves used its views stop for stop and corner for corner
    (NaN rows of a partial view equal); a moved corner, another exclusion, stop or location, or a failed solve:
    None (`apply_mode` solves it again)."""
    a = np.array([[1.0, 2.0], [np.nan, np.nan], [3.0, 4.0]])
    b = np.array([[5.0, 6.0], [7.0, 8.0], [9.0, 10.0]])
    future: Future = Future()
    if change == "failed":
        future.set_exception(ValueError("no joint solve"))
    else:
        future.set_result("the solve")
    jackknife: Future = Future()
    ahead = JointAhead({"LOC1": [("01", a), ("02", b)], "LOC2": [("01", b)]}, {}, future, jackknife)
    monkeypatch.setattr(intrinsics_svc, "joint_shared", lambda result, views, reps, pending: (result, pending))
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
    # taken once solved, its jackknife still pending
    assert got == (("the solve", jackknife) if change == "none" else None)
