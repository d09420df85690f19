"""analysis.intrinsics through the real import: per_location, file (an intrinsics.yml, an intrinsics/ image
set), each producing the numbers of its mode and saying so in the report; excluding a view in shared mode
re-solves every location under the one model."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import pytest

from tests.sessions_support import exclude_views, wait_for_job
from vantage.core.camera_model import CameraModel
from vantage.core.formats import write_model

pytestmark = pytest.mark.slow

Files = dict[str, bytes]


def _files(folder: Path) -> Files:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
            and p.name != "ground_truth.json"}


def _import(client, files: Files, mode: str) -> dict:
    m = json.loads(files["session.json"])
    m.setdefault("analysis", {})["intrinsics"] = mode
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in {**files, "session.json": json.dumps(m).encode()}.items():
            z.writestr(name, data)
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", buf.getvalue(), "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    return client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()


@pytest.fixture(scope="module")
def session(simulated):
    folder, _ = simulated()
    return _files(folder), json.loads((folder / "ground_truth.json").read_text())


def test_file_mode_with_an_intrinsics_file_uses_that_model_everywhere(client, session) -> None:
    files, truth = session
    k = truth["intrinsics"]
    model = CameraModel(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"], dist=k["dist"], dist_model=k["dist_model"],
                        image_size=tuple(k["image_size"]))
    report = _import(client, {**files, "intrinsics.yml": write_model(model, "opencv", kind="yaml").encode()}, "file")
    assert report["intrinsics"]["mode"] == "file" and report["intrinsics"]["shared"]["source"] == "intrinsics.yml"
    for loc, true_loc in zip(report["locations"], truth["locations"], strict=True):
        assert loc["calibration"]["fx"] == pytest.approx(k["fx"], abs=1e-9)
        assert loc["uncertainty"]["intrinsics_mode"] == "file"
        # Posed under the true model, ΔY is within a few σ(ΔY) of the truth (σ: the view poses only — a file
        # without σ is taken as exact, and the report says so).
        u = loc["uncertainty"]
        assert "intrinsics taken as exact" in u["method"]
        sigma = u["delta_y_mean_sigma_mm"]
        assert abs(loc["delta_y_mean_mm"] - true_loc["delta_y_mean_mm"]) < 5 * sigma, (loc["label"], u)
        assert u["consistency"]["flagged"] is False
    assert report["recommendation"]["d_mm"] is not None


def test_file_mode_with_an_intrinsics_image_set(client, session) -> None:
    files, truth = session
    extra = {f"intrinsics/{label}-{Path(name).stem}.png": data for name, data in files.items()
             for label in ("LOC1", "LOC3") if name.startswith(f"{label}/") and name.endswith(".png")}
    report = _import(client, {**files, **extra}, "file")
    shared = report["intrinsics"]["shared"]
    assert shared["source"] == f"intrinsics/ ({len(extra)} images)"
    assert shared["std_resampled"]["method"] == "jackknife"
    assert shared["fx"] == pytest.approx(truth["intrinsics"]["fx"], rel=0.01)
    assert {loc["calibration"]["fx"] for loc in report["locations"]} == {shared["fx"]}


def test_per_location_mode_keeps_each_calibration_and_checks_consistency(client, session) -> None:
    files, _ = session
    report = _import(client, files, "per_location")
    assert report["intrinsics"]["mode"] == "per_location"
    fxs = {loc["calibration"]["fx"] for loc in report["locations"]}
    assert len(fxs) == len(report["locations"])  # each location its own model
    for loc in report["locations"]:
        u = loc["uncertainty"]
        assert u["own_intrinsics"]["fx"] == loc["calibration"]["fx"]
        assert u["consistency"]["shared"]["fx"] == report["intrinsics"]["shared"]["fx"]
        assert u["delta_y_mean_sigma_mm"] > 0
        assert u["delta_y_sum_sigma_mm"] == pytest.approx(loc["n_views"] * u["delta_y_mean_sigma_mm"])
        assert loc["registration"] is not None and 0 < u["overall_error_sigma_mm"] < loc["overall_error_mm"]
    assert len(report["intrinsics"]["consistency"]) == len(report["locations"])


def test_excluding_a_view_in_shared_mode_re_solves_every_location(client, session) -> None:
    files, _ = session
    report = _import(client, files, "shared")
    sid = report["session"]["id"]
    before = {loc["label"]: loc for loc in report["locations"]}
    job, _ = exclude_views(client, sid, "LOC2", ["03"])
    assert job["status"] == "done", job
    after = {loc["label"]: loc for loc in client.get(f"/api/v1/sessions/{sid}/report").json()["locations"]}
    assert len({loc["calibration"]["fx"] for loc in after.values()}) == 1
    for label in before:  # one camera model moved, so every location's ΔY moved (LOC2's by a view too)
        assert after[label]["calibration"]["fx"] != before[label]["calibration"]["fx"]
        assert after[label]["delta_y_mean_mm"] != before[label]["delta_y_mean_mm"]
    assert after["LOC2"]["n_views"] == before["LOC2"]["n_views"] - 1
    n_views = sum(loc["n_views"] for loc in after.values())
    assert after["LOC1"]["uncertainty"]["intrinsics_source"] == f"joint solve over {n_views} views of 3 location(s)"
