"""One active-job check (`jobs.ensure_no_active_job`): while a job of a session is queued or running, every
change of that session — delete, extend, a calibration upload, a re-solve — and the garbage collection
are refused with the same message, naming the job."""

from __future__ import annotations

import io
import zipfile

import pytest

from tests.test_placements import _calibration_zip, _import
from vantage.errors import ConflictError
from vantage.services.cleanup import collect_garbage
from vantage.store.models import Job, JobStatus


def test_every_change_of_a_session_with_a_running_job_is_refused_alike(client, db_factory, migrated) -> None:
    sid = _import(client, _calibration_zip("busy", (11, 8, 15.0)))
    with db_factory() as db, db.begin():
        job = Job(kind="extend", session_id=sid, status=JobStatus.RUNNING, step="running",
                  params={"owner_pid": 1, "owner_host": "elsewhere"})
        db.add(job)
        db.flush()
        job_id = job.id
    message = f"session {sid} has a running job {job_id} (extend, pid 1 on elsewhere); wait for it to finish"

    exported = client.get(f"/api/v1/sessions/{sid}/locations/LOC2/calibration").content
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("tracker.csv", "stop,x_mm,y_mm,z_mm\n01,0,0,0\n02,1,0,0\n03,0,1,0\n")
    answers = {
        "delete": client.delete(f"/api/v1/sessions/{sid}"),
        "extend": client.post(f"/api/v1/sessions/{sid}/extend",
                              files={"archive": ("x.zip", buf.getvalue(), "application/zip")}),
        "calibration upload": client.post(f"/api/v1/sessions/{sid}/locations", data={"label": "NEW", "d_mm": "5"},
                                          files={"file": ("c.yml", exported)}),
        "re-solve": client.put(f"/api/v1/sessions/{sid}/locations/LOC2/excluded", json={"stops": []}),
    }
    for what, response in answers.items():
        assert response.status_code == 409, (what, response.text)
        assert response.json()["detail"].startswith(message), (what, response.json())
    with pytest.raises(ConflictError) as refused:
        collect_garbage(db_factory, migrated.data_dir, dry_run=True)
    assert str(refused.value).startswith(message)

    with db_factory() as db, db.begin():
        db.get(Job, job_id).status = JobStatus.DONE
    assert client.delete(f"/api/v1/sessions/{sid}").status_code == 204
