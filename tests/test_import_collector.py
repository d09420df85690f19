"""The import's serial tail runs without the cyclic garbage collector (`services.import_collector`): held off
from the last detection to the commit, re-enabled after, and the pass it held off run in the next import
while its workers detect — unless a full pass ran in between."""

from __future__ import annotations

import gc
import shutil
import threading

from vantage.services import import_collector, import_run, importer


def _full_passes() -> int:
    return int(gc.get_stats()[2]["collections"])


def test_paused_nests_across_threads_and_restores_the_state_it_found() -> None:
    assert gc.isenabled()
    first, second = import_collector.paused(), import_collector.paused()
    first.__enter__()
    try:
        assert not gc.isenabled()
        entered, leave, left = threading.Event(), threading.Event(), threading.Event()

        def other() -> None:  # a second import's tail in another thread, ending after the first one's
            with second:
                entered.set()
                leave.wait(10)
            left.set()

        thread = threading.Thread(target=other)
        thread.start()
        assert entered.wait(10)
    finally:
        first.__exit__(None, None, None)
    try:
        assert not gc.isenabled()  # the other pause still holds it
    finally:
        leave.set()
        thread.join(10)
    assert left.is_set() and gc.isenabled()
    gc.disable()
    try:
        with import_collector.paused():
            assert not gc.isenabled()
        assert not gc.isenabled()  # disabled before: left disabled
    finally:
        gc.enable()


def test_the_deferred_pass_runs_once_and_not_after_another_full_pass() -> None:
    with import_collector.paused():
        pass
    before = _full_passes()
    assert import_collector.collect_deferred()
    assert _full_passes() == before + 1
    assert not import_collector.collect_deferred()  # once
    with import_collector.paused():
        pass
    gc.collect()  # a full pass after the pause: nothing left to run
    before = _full_passes()
    assert not import_collector.collect_deferred()
    assert _full_passes() == before


def test_an_import_holds_the_collector_off_from_its_last_detection_to_its_commit(
        db_factory, migrated, simulated, monkeypatch) -> None:
    _, zip_path = simulated(locations=2, stops=5)
    persist = import_run.persist_plan
    during_persist: list[bool] = []

    def recorded(*args, **kwargs):
        during_persist.append(gc.isenabled())
        return persist(*args, **kwargs)

    monkeypatch.setattr(import_run, "persist_plan", recorded)
    deferred = import_collector.collect_deferred
    deferred_ran: list[tuple[bool, bool]] = []

    def deferred_recorded() -> bool:
        ran = deferred()
        deferred_ran.append((ran, gc.isenabled()))
        return ran

    monkeypatch.setattr(import_collector, "collect_deferred", deferred_recorded)
    stages: list[list[tuple[str, bool]]] = []
    for _ in range(2):
        stages.append([])
        upload = importer.new_upload_path(migrated)
        shutil.copyfile(zip_path, upload)
        with db_factory() as db, db.begin():
            ticket = importer.start_import(db, migrated, upload)
        importer.run_import(db_factory, migrated, ticket,
                            lambda fraction, step, *a, **k: stages[-1].append((step, gc.isenabled())))
        assert gc.isenabled()
    for seen in stages:
        on = {step.split(":")[0].split(" ")[0] for step, enabled in seen if enabled}
        off = {step.split(":")[0].split(" ")[0] for step, enabled in seen if not enabled}
        assert "detecting" in on and not on & off, seen
        assert {"calibrating", "intrinsics", "registering", "storing"} <= off, seen
    assert during_persist == [False, False]
    # once per import, at its first detection (collector on): the second import runs the pass the first held off
    # unless a full pass ran since (then nothing is added)
    assert len(deferred_ran) == 2 and all(enabled for _, enabled in deferred_ran)
