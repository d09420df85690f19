"""Re-solving after an exclusion is a job (`PUT …/locations/{label}/excluded` → 202): through the real API
and job runner on a simulated session, on SQLite and (`make test-postgres`) PostgreSQL."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import LargeBinary, event, select, type_coerce, update

from tests.sessions_support import exclude_views, wait_for_job
from vantage.errors import ConflictError
from vantage.services import resolve, resolve_own
from vantage.services.resolve import study_still_holds
from vantage.store import arrays as arrays_module
from vantage.store.arrays import points_from_blob
from vantage.store.models import BurstFrame, Calibration, CameraLocation, Image, Job, JobStatus, View

pytestmark = [pytest.mark.slow, pytest.mark.postgres]


def _import(client, zip_path: Path) -> int:
    r = client.post("/api/v1/sessions/import", files={"archive": (zip_path.name, zip_path.read_bytes(),
                                                                  "application/zip")})
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    return r.json()["session_id"]


def _report(client, session_id: int) -> dict:
    return client.get(f"/api/v1/sessions/{session_id}/report").json()


class _Blocked:
    """Holds the server's job runner (one job at a time) on a job of its own until released, so that a job
    queued meanwhile stays queued: its state is seen without racing it."""

    def __init__(self, client) -> None:
        self.runner, self.release = client.app.state.jobs, threading.Event()
        self.started = threading.Event()

    def __enter__(self) -> _Blocked:
        def hold(_progress: object) -> None:
            self.started.set()
            assert self.release.wait(timeout=300)
        self.runner.submit("blocker", hold)
        assert self.started.wait(timeout=60)
        return self

    def __exit__(self, *exc: object) -> None:
        self.release.set()
        self.runner.wait("blocker", timeout=60)


def test_the_put_answers_202_with_the_job_and_a_second_one_meanwhile_is_409(client, imported_session) -> None:
    session_id = imported_session.session_id
    before = _report(client, session_id)
    url = f"/api/v1/sessions/{session_id}/locations/LOC2/excluded"
    with _Blocked(client):
        r = client.put(url, json={"stops": ["03", "03"]})
        assert r.status_code == 202, r.text
        accepted = r.json()
        assert accepted["label"] == "LOC2" and accepted["excluded"] == ["03"]
        assert accepted["session_url"] == f"/sessions/{session_id}"
        job = client.get(accepted["job_url"]).json()
        assert job["status"] == "queued" and job["kind"] == "resolve" and job["session_id"] == session_id
        again = client.put(url, json={"stops": []})
        assert again.status_code == 409, again.text
        assert again.json()["detail"].startswith(f"session {session_id} has a queued job {accepted['job_id']} "
                                                 "(resolve, pid ")
        assert "; wait for it to finish" in again.json()["detail"]
        other = client.put(f"/api/v1/sessions/{session_id}/locations/LOC1/excluded", json={"stops": ["02"]})
        assert other.status_code == 409  # the whole session: one camera model (analysis.intrinsics shared)
        assert client.delete(f"/api/v1/sessions/{session_id}").status_code == 409
        assert _report(client, session_id) == before  # nothing changes until the job runs
    job = wait_for_job(client, accepted["job_url"])
    assert job["status"] == "done" and job["progress"] == 1.0 and job["worker"], job
    loc2 = next(loc for loc in _report(client, session_id)["locations"] if loc["label"] == "LOC2")
    assert [v["stop"] for v in loc2["views"] if v["excluded"]] == ["03"]
    assert loc2["n_views"] == next(loc for loc in before["locations"] if loc["label"] == "LOC2")["n_views"] - 1


def test_bad_exclusions_are_refused_in_the_request_and_make_no_job(client, imported_session, db_factory) -> None:
    session_id = imported_session.session_id
    url = f"/api/v1/sessions/{session_id}/locations/LOC1/excluded"
    unknown = client.put(url, json={"stops": ["99"]})
    assert unknown.status_code == 422 and unknown.json()["detail"] == "location LOC1 has no stop(s) 99"
    too_many = client.put(url, json={"stops": ["01", "02", "03", "04"]})
    assert too_many.status_code == 422
    assert too_many.json()["detail"] == ("location LOC1: 2 usable view(s), at least 3 needed after excluding "
                                         "01, 02, 03, 04")
    assert client.put(f"/api/v1/sessions/{session_id}/locations/LOC9/excluded", json={"stops": []}).status_code == 404
    with db_factory() as db:
        assert db.scalars(select(Job.kind)).all() == ["import"]


def test_two_requests_at_once_one_job_the_other_409(client, imported_session, db_factory) -> None:
    """The start of a re-solve holds the session until it commits: a second one waits, then sees the first
    one's job (without the lock both would see none and both add a job)."""
    session_id = imported_session.session_id
    outcome: dict[str, object] = {}

    def second() -> None:
        with db_factory() as db, db.begin():
            try:
                outcome["ticket"] = resolve.start_resolve(db, session_id, "LOC2", [])
            except ConflictError as exc:
                outcome["error"] = str(exc)

    with db_factory() as db, db.begin():
        first = resolve.start_resolve(db, session_id, "LOC2", ["03"])
        thread = threading.Thread(target=second)
        thread.start()
        thread.join(timeout=1.0)  # it waits for this transaction (if it ran at all by now)
        assert "ticket" not in outcome, "a second re-solve started while the first one's job was not committed"
    thread.join(timeout=60)
    assert not thread.is_alive()
    assert set(outcome) == {"error"}
    assert outcome["error"].startswith(f"session {session_id} has a queued job {first.job_id} (resolve, pid ")
    with db_factory() as db:
        assert db.scalars(select(Job.id).where(Job.kind == "resolve")).all() == [first.job_id]
        db.execute(update(Job).where(Job.id == first.job_id).values(status=JobStatus.FAILED))  # not run here
        db.commit()


def _set_study_intrinsics(db_factory, session_id: int, label: str, change) -> None:
    """Replace `uncertainty.study_intrinsics` of `label` (the model its stored burst study used) by `change(it)`
    (None: removed, as for a study stored before the model was recorded)."""
    with db_factory() as db, db.begin():
        loc = db.scalars(select(CameraLocation).where(CameraLocation.session_id == session_id,
                                                      CameraLocation.label == label)).one()
        u = dict(loc.uncertainty)
        new = change(u.pop("study_intrinsics"))
        loc.uncertainty = u if new is None else {**u, "study_intrinsics": new}


def test_a_resolve_reads_the_bursts_only_to_redo_a_study_and_a_failed_one_changes_nothing(
        client, simulated, migrated, db_factory) -> None:
    """A burst frame lost from the data folder. A re-solve whose intrinsics moved within the σ of those the
    stored study used keeps that study and reads no burst frame: it succeeds, the study's figures unchanged.
    One that must redo the study (nothing known of its intrinsics) cannot read the frame: the job fails saying
    so, and the stored results are those from before (one transaction, rolled back)."""
    session_id = _import(client, simulated(locations=2, stops=5, burst=4)[1])
    imported = _report(client, session_id)
    assert all(loc["uncertainty"]["study_intrinsics"]["fx"] == loc["calibration"]["fx"]
               for loc in imported["locations"])  # each study records the model it used
    with db_factory() as db:
        path = db.scalars(select(Image.path).join(BurstFrame, BurstFrame.image_id == Image.id)).first()
    assert path is not None
    lost = migrated.data_dir / path
    lost.unlink()
    # σ made wide: every move is within it, so no study is redone and no frame is read
    for label in ("LOC1", "LOC2"):
        _set_study_intrinsics(db_factory, session_id, label, lambda used: {
            **used, "std": {k: (None if v is None else 1e6) for k, v in used["std"].items()}})
    job, loc1 = exclude_views(client, session_id, "LOC1", ["02"])
    assert job["status"] == "done", job
    assert loc1["filters"] == next(loc["filters"] for loc in imported["locations"] if loc["label"] == "LOC1")
    assert loc1["calibration"]["fx"] != next(loc["calibration"]["fx"] for loc in imported["locations"]
                                             if loc["label"] == "LOC1")  # the model did move
    before = _report(client, session_id)
    _set_study_intrinsics(db_factory, session_id, "LOC1", lambda used: None)
    before_row = _report(client, session_id)
    r = client.put(f"/api/v1/sessions/{session_id}/locations/LOC1/excluded", json={"stops": []})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "failed", job
    assert f"{lost.name}: cannot read file" in job["error"], job
    assert job["step"].startswith("failed while frame-processing study at LOC1"), job
    assert _report(client, session_id) == before_row != before
    # The session is free again: the next job runs (and, the frame still missing, fails the same way).
    assert client.put(f"/api/v1/sessions/{session_id}/locations/LOC1/excluded", json={"stops": []}).status_code == 202


def test_a_resolve_keeps_the_detection_notes(client, imported_session, db_factory) -> None:
    """The notes the import made from the images (a board declared too small, labels close to flipping) are
    part of the verdict after a re-solve from the stored corners; the note on excluded stops whose board was
    not found is the new exclusion's, not the old one's."""
    session_id = imported_session.session_id
    note = ("the declared board 11x8 (inner corners) looks too small: in 6 of 6 views the printed grid continues "
            "past it; the board likely has 12x8 inner corners — check the board size")
    with db_factory() as db, db.begin():
        cal = db.scalars(select(Calibration).join(CameraLocation).where(
            CameraLocation.session_id == session_id, CameraLocation.label == "LOC2")).one()
        stale = "stop(s) 05 excluded, but their board was not found anyway"
        cal.verdict = {**cal.verdict, "notes": [note, stale], "warnings": [*cal.verdict["warnings"], note, stale]}
    job, loc2 = exclude_views(client, session_id, "LOC2", ["03"])
    assert job["status"] == "done", job
    verdict = loc2["calibration"]["verdict"]
    assert verdict["notes"] == [note] and note in verdict["warnings"] and stale not in verdict["warnings"]
    assert exclude_views(client, session_id, "LOC2", [])[1]["calibration"]["verdict"]["notes"] == [note]


def test_a_study_holds_while_every_parameter_moved_within_sigma_and_the_test_is_symmetric() -> None:
    """`study_still_holds`: within the larger σ of the two models every way round; beyond it, a moved fixed
    parameter (σ None), another distortion model or nothing known of the study's model: the study runs again."""
    used = {"fx": 1000.0, "fy": 1001.0, "cx": 640.0, "cy": 480.0, "dist": [-0.1, 0.02, 0.0, 0.0, 0.0],
            "dist_model": "k1k2p1p2", "std": {"fx": 2.0, "fy": 2.0, "cx": 1.0, "cy": 1.0, "k1": 0.01, "k2": 0.01,
                                               "p1": None, "p2": None, "k3": None}}
    near = {**used, "fx": 1001.5, "dist": [-0.105, 0.02, 0.0, 0.0, 0.0], "std": {**used["std"], "fx": 1.0}}
    assert study_still_holds(used, near) == study_still_holds(near, used) is not None
    assert "0.75 σ" in (study_still_holds(used, near) or "")  # fx moved 1.5 px against the larger σ, 2 px
    far = {**used, "cx": 641.5}
    assert study_still_holds(used, far) is None and study_still_holds(far, used) is None
    assert study_still_holds(used, {**used, "dist": [-0.1, 0.02, 0.0, 0.0, 1e-9]}) is None  # k3 fixed, moved
    assert study_still_holds(used, {**used, "dist_model": "k1k2p1p2k3"}) is None
    assert study_still_holds(None, used) is None


def _count_solves(monkeypatch) -> dict[str, tuple]:
    """label → (the distortion models `calibration._solve` ran for it, resampled, σ(ΔY) under its own model) of
    every `resolve_own.stored_solve` the next re-solve makes (a location it does not solve is not named)."""
    from vantage.core import calibration

    solves: list[str] = []
    real_solve, real_stored = calibration._solve, resolve_own.stored_solve
    solving = [0]  # the thread of the stored solve (the joint model solves meanwhile on a thread of its own)

    def counted(*args, **kwargs):
        if threading.get_ident() == solving[0]:
            solves.append(args[3].dist_model)  # _solve(used, all_views, size, opts, …)
        return real_solve(*args, **kwargs)

    calls: dict[str, tuple] = {}

    def stored(board, location, exclude, options, resample, delta_y_sigma=True):
        solves.clear()
        solving[0] = threading.get_ident()
        out = real_stored(board, location, exclude, options, resample, delta_y_sigma)
        calls[location.label] = (tuple(solves), resample > 0, delta_y_sigma)
        return out

    monkeypatch.setattr(calibration, "_solve", counted)
    monkeypatch.setattr(resolve_own, "stored_solve", stored)
    return calls


def _digests(db_factory, session_id: int) -> dict[str, str | None]:
    with db_factory() as db:
        return dict(db.execute(select(CameraLocation.label, Calibration.own_solve_digest).join(Calibration).where(
            CameraLocation.session_id == session_id)).all())


def test_a_location_whose_inputs_did_not_change_is_not_calibrated_again(
        client, imported_session, db_factory, monkeypatch) -> None:
    """Under shared intrinsics a re-solve takes the stored own solve of each location whose views did not change
    when the digest of its inputs (corners, exclusions, options, code) is the one stored with it: no calibration
    at all. The changed location is solved in full, with no σ(ΔY) under its own model (the shared model's
    replaces it, as at import), and stores the digest of its new inputs."""
    session_id = imported_session.session_id
    imported = _digests(db_factory, session_id)
    assert sorted(imported) == ["LOC1", "LOC2", "LOC3"] and all(len(d or "") == 64 for d in imported.values())
    assert len(set(imported.values())) == 3
    calls = _count_solves(monkeypatch)
    steps: list[str] = []
    monkeypatch.setattr(resolve_own, "own_solve", _recording(resolve_own.own_solve, steps))
    job, _ = exclude_views(client, session_id, "LOC2", ["02"])
    assert job["status"] == "done", job
    assert calls == {"LOC2": (("k1k2p1p2k3", "k1k2p1p2"), True, False)}
    assert steps == [resolve_own.REUSED, resolve_own.SOLVED, resolve_own.REUSED]
    after = _digests(db_factory, session_id)
    assert after["LOC1"] == imported["LOC1"] and after["LOC3"] == imported["LOC3"]
    assert after["LOC2"] not in (None, imported["LOC2"])
    calls.clear()
    job, _ = exclude_views(client, session_id, "LOC2", [])  # the undo: LOC2's inputs are those of the import
    assert job["status"] == "done", job
    assert calls == {"LOC2": (("k1k2p1p2k3", "k1k2p1p2"), True, False)}
    assert _digests(db_factory, session_id) == imported


def _recording(own_solve, steps: list[str]):
    def recorded(*args, **kwargs):
        out = own_solve(*args, **kwargs)
        steps.append(out[1])
        return out
    return recorded


@pytest.mark.parametrize("stored", [None, "0" * 64], ids=["no-digest", "another-digest"])
def test_without_its_digest_an_unchanged_location_is_solved_once_in_its_chosen_model(
        client, imported_session, db_factory, monkeypatch, stored) -> None:
    """A location stored without a digest (a session stored before digests) or with another one (other inputs
    or code) is calibrated once, to check its stored own solve: where the data dropped k3 that one solve is the
    k1k2p1p2 one (not the k1k2p1p2k3 solve first), without resampling. Proved equal in K and σ, it still earns no
    digest: its resampled σ and verdict are the stored ones, made with the import's resampling and code, which
    the check did not recompute. So it is stored without one and the next re-solve checks it again."""
    session_id = imported_session.session_id
    with db_factory() as db, db.begin():
        db.execute(update(Calibration).values(own_solve_digest=stored))
    report = _report(client, session_id)
    assert all(loc["calibration"]["dist_model"] == "k1k2p1p2" for loc in report["locations"])  # k3 dropped
    calls = _count_solves(monkeypatch)
    job, _ = exclude_views(client, session_id, "LOC2", ["02"])
    assert job["status"] == "done", job
    checked = {label: (("k1k2p1p2",), False, False) for label in ("LOC1", "LOC3")}
    assert calls.pop("LOC2") == (("k1k2p1p2k3", "k1k2p1p2"), True, False)
    assert calls == checked
    after = _digests(db_factory, session_id)
    assert (after["LOC1"], after["LOC3"]) == (None, None) and len(after["LOC2"] or "") == 64
    calls.clear()
    job, _ = exclude_views(client, session_id, "LOC2", [])
    assert job["status"] == "done", job
    assert calls.pop("LOC2") == (("k1k2p1p2k3", "k1k2p1p2"), True, False)
    assert calls == checked


def _without(zip_path: Path, member: str, out: Path) -> Path:
    """A copy of the session zip `zip_path` without the file `member` (e.g. "LOC2/02.png")."""
    import zipfile

    with zipfile.ZipFile(zip_path) as src, zipfile.ZipFile(out, "w") as dst:
        names = src.namelist()
        assert member in names, names
        for name in names:
            if name != member:
                dst.writestr(src.getinfo(name), src.read(name))
    return out


def _figures(report: dict) -> dict:
    """What a re-solve recomputes, by location: ΔY (mean, sum, views), the camera model and its σ, σ(ΔY) and
    its parts, the registration's error, and every used view's Δy and pose; the prediction and the shared
    intrinsics. (The views' list itself differs: an excluded view is listed, an absent one is not.)"""
    out: dict = {"prediction": {k: report["prediction"].get(k) for k in ("d0_mm", "basis", "lstsq", "two_point")},
                 "shared": report["intrinsics"]["shared"]}
    for loc in report["locations"]:
        cal = {k: v for k, v in loc["calibration"].items() if k != "verdict"}
        out[loc["label"]] = {
            "delta_y": (loc["delta_y_mean_mm"], loc["delta_y_sum_mm"], loc["n_views"]), "calibration": cal,
            "uncertainty": loc["uncertainty"], "error_mm": loc["overall_error_mm"],
            "views": [(v["stop"], v["delta_y_mm"], v["rvec"], v["tvec_mm"]) for v in loc["views"]
                      if v["detected"] and not v["excluded"]]}
    return out


def test_a_resolve_equals_a_fresh_import_of_the_same_inputs_without_the_excluded_view(
        client, simulated, tmp_path) -> None:
    """The re-solve after excluding LOC2's stop 02 and the import of the same files without that image give
    the same figures, to the bit: the two paths make the same computation (σ(ΔY) included)."""
    _, zip_path = simulated()
    session_id = _import(client, zip_path)
    job, _ = exclude_views(client, session_id, "LOC2", ["02"])
    assert job["status"] == "done", job
    resolved = _figures(_report(client, session_id))
    fresh = _figures(_report(client, _import(client, _without(zip_path, "LOC2/02.png", tmp_path / "s.zip"))))
    assert [s for s, *_ in resolved["LOC2"]["views"]] == [s for s, *_ in fresh["LOC2"]["views"]]
    assert "02" not in [s for s, *_ in resolved["LOC2"]["views"]]
    assert resolved["LOC2"]["uncertainty"]["delta_y_mean_sigma_mm"] > 0
    for key in resolved:
        assert resolved[key] == fresh[key], key


def test_a_robot_resolve_equals_a_fresh_import_at_the_changed_location_and_keeps_the_others_hand_eye(
        client, simulated, tmp_path) -> None:
    """A robot session (3 locations × 6 rendered stops, shared intrinsics, sequential hand-eye): the re-solve after
    excluding LOC2's stop 02 gives LOC2 the figures and the hand-eye of the import of the same files without that
    image, to the bit; the unchanged locations keep their stored hand-eye (and the intrinsics it was solved under:
    the model moved within its σ) and take the fresh import's other figures."""
    _, zip_path = simulated(robot=True)
    session_id = _import(client, zip_path)
    before = _report(client, session_id)
    job, _ = exclude_views(client, session_id, "LOC2", ["02"])
    assert job["status"] == "done", job
    resolved = _report(client, session_id)
    fresh = _report(client, _import(client, _without(zip_path, "LOC2/02.png", tmp_path / "s.zip")))
    handeye = {r: {loc["label"]: loc["handeye"] for loc in rep["locations"]} for r, rep in
               (("before", before), ("resolved", resolved), ("fresh", fresh))}
    assert handeye["resolved"]["LOC2"] is not None and handeye["resolved"]["LOC2"] == handeye["fresh"]["LOC2"]
    assert handeye["resolved"]["LOC2"] != handeye["before"]["LOC2"]
    figures = {r: _figures(rep) for r, rep in (("resolved", resolved), ("fresh", fresh))}
    assert figures["resolved"]["LOC2"] == figures["fresh"]["LOC2"]
    assert figures["resolved"]["prediction"] == figures["fresh"]["prediction"]
    assert figures["resolved"]["shared"] == figures["fresh"]["shared"]
    before_uncertainty = {loc["label"]: loc["uncertainty"] for loc in before["locations"]}
    for label in ("LOC1", "LOC3"):  # the stored hand-eye; its comparison with the tracker reads the new registration
        kept_handeye, stored = (dict(handeye[r][label]) for r in ("resolved", "before"))
        kept_handeye.pop("tracker_overall_mm"), stored.pop("tracker_overall_mm")
        assert kept_handeye == stored
        kept, new = (dict(figures[r][label]) for r in ("resolved", "fresh"))
        kept_uncertainty, new_uncertainty = dict(kept.pop("uncertainty")), dict(new.pop("uncertainty"))
        assert kept_uncertainty.pop("handeye_intrinsics") == before_uncertainty[label]["handeye_intrinsics"]
        new_uncertainty.pop("handeye_intrinsics")
        assert kept == new and kept_uncertainty == new_uncertainty


def _joint_zip(zip_path: Path, intrinsics: str, out: Path, drop: str | None = None) -> Path:
    """A copy of the robot session zip `zip_path` analysed with `analysis.adjustment: joint` under `intrinsics`, the
    tracker's σ declared (0.03 mm; the simulator's noise is 0.02, the assumed σ 0.02), without the file `drop`."""
    import json
    import zipfile

    with zipfile.ZipFile(zip_path) as src, zipfile.ZipFile(out, "w") as dst:
        assert drop is None or drop in src.namelist(), src.namelist()
        for info in src.infolist():
            if info.filename == drop:
                continue
            data = src.read(info)
            if info.filename == "session.json":
                doc = json.loads(data)
                doc.setdefault("analysis", {}).update(adjustment="joint", intrinsics=intrinsics)
                doc["tracker"] = {"sigma_mm": 0.03}
                data = json.dumps(doc).encode()
            dst.writestr(info, data)
    return out


def _joint_figures(report: dict) -> dict:
    """`_figures` and every location's hand-eye: the joint adjustment's numbers, σ, uncertainty map, overall error,
    tracker block and the sequential numbers kept beside them."""
    return {**_figures(report), "handeye": {loc["label"]: loc["handeye"] for loc in report["locations"]}}


@pytest.mark.parametrize("intrinsics", ["shared", "per_location"])
def test_a_joint_resolve_equals_a_fresh_import_and_its_undo_the_import(client, simulated, tmp_path, intrinsics) -> None:
    """`analysis.adjustment: joint` with a robot and a tracker (2 locations × 6 rendered stops): the re-solve after
    excluding LOC2's stop 02 runs the import's joint stage on the same inputs — every location (the adjustment
    couples them, also with one camera model per location), the stored flange poses with the bits the import used,
    the tracker's declared σ — so it equals the import without that image to the bit; the undo equals the import."""
    _, zip_path = simulated(locations=2, stops=6, robot=True)
    session_id = _import(client, _joint_zip(zip_path, intrinsics, tmp_path / "all.zip"))
    imported = _joint_figures(_report(client, session_id))
    tracker = imported["handeye"]["LOC1"]["adjustment"]["tracker"]
    assert tracker["source"] == "joint" and tracker["tracker_sigma_source"].startswith("declared"), tracker
    assert tracker["tracker_sigma_mm"] == 0.03
    job, _ = exclude_views(client, session_id, "LOC2", ["02"])
    assert job["status"] == "done", job
    resolved = _joint_figures(_report(client, session_id))
    fresh = _joint_figures(_report(client, _import(
        client, _joint_zip(zip_path, intrinsics, tmp_path / "without.zip", drop="LOC2/02.png"))))
    assert "02" not in [s for s, *_ in resolved["LOC2"]["views"]]
    assert [row["stop"] for row in resolved["handeye"]["LOC2"]["per_stop"]] == ["01", "03", "04", "05", "06"]
    assert resolved["handeye"]["LOC1"] != imported["handeye"]["LOC1"]  # the unchanged location's moved too
    for key in resolved:
        assert resolved[key] == fresh[key], key
    job, _ = exclude_views(client, session_id, "LOC2", [])
    assert job["status"] == "done", job
    undone = _joint_figures(_report(client, session_id))
    for key in imported:
        assert undone[key] == imported[key], key


def _rewritten(zip_path: Path, out: Path, replace: dict[str, bytes], analysis: dict | None = None) -> Path:
    """A copy of the session zip `zip_path` with the members in `replace` replaced and, given `analysis`, its
    session.json's `analysis` block updated with it."""
    import json
    import zipfile

    with zipfile.ZipFile(zip_path) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            data = replace.get(info.filename, src.read(info))
            if info.filename == "session.json" and analysis is not None:
                doc = json.loads(data)
                doc.setdefault("analysis", {}).update(analysis)
                data = json.dumps(doc).encode()
            dst.writestr(info, data)
    return out


def _verdicts(report: dict) -> dict:
    return {loc["label"]: loc["calibration"]["verdict"] for loc in report["locations"]}


def test_an_unchanged_location_does_not_keep_the_note_of_an_exclusion_no_longer_asked_for(
        client, simulated, tmp_path) -> None:
    """LOC2's stop 03 is a blank image (board not found). Excluding it notes "excluded, but their board was not
    found anyway" (the request's note); the view's row stays unexcluded (nothing to leave out), so the stored
    inputs are those of the import again. A later re-solve that leaves LOC2 unchanged reuses its stored own
    solve (same digest) and must give the import's report, verdicts included: the note is not carried on."""
    import cv2
    import numpy as np

    _, zip_path = simulated()
    blank = cv2.imencode(".png", np.full((960, 1280), 128, np.uint8))[1].tobytes()
    session_id = _import(client, _rewritten(zip_path, tmp_path / "blank.zip", {"LOC2/03.png": blank}))
    imported = _report(client, session_id)
    note = "stop(s) 03 excluded, but their board was not found anyway"
    job, loc2 = exclude_views(client, session_id, "LOC2", ["03"])
    assert job["status"] == "done", job
    assert note in loc2["calibration"]["verdict"]["warnings"]
    assert not any(v["excluded"] for v in loc2["views"])
    steps: list[str] = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(resolve_own, "own_solve", _recording(resolve_own.own_solve, steps))
        job, _ = exclude_views(client, session_id, "LOC1", [])
    assert job["status"] == "done", job
    assert steps == [resolve_own.REUSED, resolve_own.REUSED, resolve_own.REUSED]
    again = _report(client, session_id)
    assert _verdicts(again) == _verdicts(imported)
    assert _figures(again) == _figures(imported)


def test_per_location_an_unchanged_location_solved_again_is_written(client, simulated, tmp_path, db_factory) -> None:
    """One camera model per location: LOC1's rows as older code might have left them (another fx, no digest), so
    the check of its stored solve fails and a re-solve of LOC2 (stop 02 excluded) solves LOC1 again in full. That
    solve is written: every figure and verdict is that of a fresh import without LOC2's image 02, LOC1 has its
    digest again."""
    _, zip_path = simulated()
    per_location = _rewritten(zip_path, tmp_path / "per.zip", {}, {"intrinsics": "per_location"})
    session_id = _import(client, per_location)
    digests = _digests(db_factory, session_id)
    with db_factory() as db, db.begin():
        loc1 = db.scalars(select(CameraLocation).where(CameraLocation.session_id == session_id,
                                                       CameraLocation.label == "LOC1")).one()
        assert loc1.calibration is not None
        loc1.calibration.fx += 0.5
        loc1.calibration.own_solve_digest = None
        own = loc1.uncertainty["own_intrinsics"]
        loc1.uncertainty = {**loc1.uncertainty, "own_intrinsics": {**own, "fx": own["fx"] + 0.5}}
    steps: list[str] = []
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(resolve_own, "own_solve", _recording(resolve_own.own_solve, steps))
        job, _ = exclude_views(client, session_id, "LOC2", ["02"])
    assert job["status"] == "done", job
    assert steps == [resolve_own.SOLVED, resolve_own.SOLVED, resolve_own.REUSED]
    resolved = _report(client, session_id)
    fresh = _report(client, _import(client, _without(per_location, "LOC2/02.png", tmp_path / "fresh.zip")))
    for key, figures in _figures(fresh).items():
        assert _figures(resolved)[key] == figures, key
    assert _verdicts(resolved) == _verdicts(fresh)
    assert _digests(db_factory, session_id)["LOC1"] == digests["LOC1"]


def test_a_resolve_reads_the_view_arrays_as_bytes_and_writes_back_no_corners(
        imported_session, db_factory, migrated, monkeypatch) -> None:
    """The request and the job read no view's corners or residuals through the column's list reader (the job reads
    their bytes in one query, `resolve._load_view_points`; the request needs neither), no UPDATE names a view's
    corners (the re-solve solved from the rows' own), and the residuals it writes are the new model's: every kept
    view's of the N corners its row holds, finite, and moved (the exclusion changed the shared model)."""
    session_id = imported_session.session_id
    arrays = (type_coerce(View.corners_px, LargeBinary), type_coerce(View.residuals_px, LargeBinary))

    def stored() -> dict[tuple[str, str], tuple[bytes | None, bytes | None, bool]]:
        with db_factory() as db:
            return {(label, stop): (c, r, excluded) for label, stop, c, r, excluded in db.execute(
                select(CameraLocation.label, View.stop_id, *arrays, View.excluded).join(CameraLocation)
                .where(CameraLocation.session_id == session_id))}

    before = stored()
    listed: list[int] = []  # the column's reader (`PointArray.process_result_value`) looks the function up by name
    monkeypatch.setattr(arrays_module, "points_from_blob",
                        lambda blob: listed.append(1) or points_from_blob(blob))
    updates: list[str] = []
    engine = db_factory.kw["bind"]

    def seen(conn, cursor, statement, parameters, context, executemany) -> None:
        if statement.lstrip().upper().startswith("UPDATE"):
            updates.append(statement)

    event.listen(engine, "before_cursor_execute", seen)
    try:
        with db_factory() as db, db.begin():
            ticket = resolve.start_resolve(db, session_id, "LOC2", ["02"])
        resolve.run_resolve(db_factory, migrated, ticket.job_id, lambda fraction, step: None)
    finally:
        event.remove(engine, "before_cursor_execute", seen)
    assert listed == []
    assert any('UPDATE "view"' in s or "UPDATE view" in s for s in updates)
    assert not any("corners_px" in s for s in updates)
    after = stored()
    assert after.keys() == before.keys()
    assert all(after[k][0] == before[k][0] for k in before)  # the corners' bytes as the import stored them
    kept = [k for k, (corners, _, excluded) in after.items() if corners is not None and not excluded]
    assert ("LOC2", "02") not in kept and len(kept) >= 6
    for k in kept:
        corners, residuals = points_from_blob(after[k][0]), points_from_blob(after[k][1])
        assert residuals.shape == corners.shape and np.all(np.isfinite(residuals))
        assert after[k][1] != before[k][1]
