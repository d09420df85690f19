"""The distortion model chosen by the data: a session that names no model is calibrated with k1k2p1p2k3 and,
where the views leave k3 undetermined (σ_k3 > |k3|), re-solved with k1k2p1p2, with a notice naming both
figures; a model the user named is kept as it is. On renders of the simulator (its lens has k3 = 0)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tests.sessions_support import wait_for_job
from vantage.core.calibration import calibrate, k3_undetermined
from vantage.core.calibration_types import CalibrationOptions, ViewCorrespondence
from vantage.core.quality import assess
from vantage.core.simulate.writer import write_zip
from vantage.services.analysis_options import AnalysisOptions

#: session.json of the simulated sessions (at the root of their folder).
MANIFEST = "session.json"


def _import(client, data: bytes) -> dict:
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", data, "application/zip")})
    assert r.status_code == 202, r.text
    assert wait_for_job(client, r.json()["job_url"])["status"] == "done"
    report = client.get(f"/api/v1/sessions/{r.json()['session_id']}/report")
    assert report.status_code == 200
    return report.json()


def _with_model(folder, tmp_path, dist_model: str):
    """A zip of the simulated `folder` whose session.json names `dist_model`."""
    copy = tmp_path / "named"
    shutil.copytree(folder, copy)
    manifest = json.loads((copy / MANIFEST).read_text())
    manifest.setdefault("analysis", {})["dist_model"] = dist_model
    (copy / MANIFEST).write_text(json.dumps(manifest))
    write_zip(copy, tmp_path / "named.zip")
    return tmp_path / "named.zip"


def _checks(loc: dict) -> dict[str, dict]:
    return {c["name"]: c for c in loc["calibration"]["checks"]["checks"]}


@pytest.mark.slow  # an import through the API and job runner (7–16 s on a loaded machine)
def test_an_undetermined_k3_is_dropped_and_the_notice_says_why(client, simulated) -> None:
    _, zip_path = simulated(locations=2, stops=5)
    report = _import(client, zip_path.read_bytes())
    for loc in report["locations"]:
        cal = loc["calibration"]
        assert cal["dist_model"] == "k1k2p1p2", loc["label"]
        assert cal["dist"][4] == 0.0  # a model a k1k2p1p2 format (Kalibr) carries whole
        notice = _checks(loc)["dist_model"]
        assert notice["status"] == "good" and notice["kind"] == "advice"
        assert notice["value"] > notice["threshold"]  # σ_k3 > |k3|: the reason, in figures
        assert f"{notice['threshold']:.3g}" in notice["message"] and f"± {notice['value']:.2g}" in notice["message"]
        assert not any("k3 = " in w for w in cal["checks"]["warnings"])  # no "k3 σ > value" warning left


@pytest.mark.slow  # an import through the API and job runner (7–16 s on a loaded machine)
def test_a_named_model_is_kept(client, simulated, tmp_path) -> None:
    folder, _ = simulated(locations=2, stops=5)
    report = _import(client, _with_model(folder, tmp_path, "k1k2p1p2k3").read_bytes())
    assert report["session"]["analysis"]["dist_model"] == "k1k2p1p2k3"
    for loc in report["locations"]:
        assert loc["calibration"]["dist_model"] == "k1k2p1p2k3", loc["label"]
        assert "dist_model" not in _checks(loc)


def _views(rng: np.random.Generator, n: int) -> tuple[list[ViewCorrespondence], tuple[int, int]]:
    """`n` noisy views (0.5 px) of a 9×6 board of 30 mm squares by a camera with k3 = 0 (px, board mm)."""
    import cv2

    obj = np.array([[c * 30.0, r * 30.0, 0.0] for r in range(6) for c in range(9)])
    K = np.array([[1000.0, 0, 639.5], [0, 1000.0, 479.5], [0, 0, 1]])
    dist = np.array([-0.2, 0.08, 0.0, 0.0, 0.0])
    views = []
    for i in range(n):
        rvec = rng.normal(0, 0.3, 3)
        tvec = np.array([-120.0, -75.0, 900.0]) + rng.normal(0, 40, 3)
        img, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
        views.append(ViewCorrespondence(f"{i:02d}", img.reshape(-1, 2) + rng.normal(0, 0.5, (54, 2)), obj))
    return views, (1280, 960)


def test_the_choice_is_made_once_and_named_options_are_untouched() -> None:
    views, size = _views(np.random.default_rng(1), 8)
    first = calibrate(views, size, CalibrationOptions(dist_model="k1k2p1p2k3"))
    assert k3_undetermined(first)  # the premise: these views do not determine k3
    chosen = calibrate(views, size, AnalysisOptions().options)
    assert chosen.dist_model == "k1k2p1p2" and chosen.dist[4] == 0.0
    assert chosen.k3_dropped == pytest.approx((first.dist[4], first.std["k3"]))
    assert not chosen.options.drop_undetermined_k3  # its jackknife re-solves stay under the chosen model
    assert assess(chosen).check("dist_model").value == pytest.approx(first.std["k3"])
    kept = calibrate(views, size, AnalysisOptions(dist_model="k1k2p1p2k3").options)
    assert kept.dist_model == "k1k2p1p2k3" and kept.k3_dropped is None
    assert not any(c.name == "dist_model" for c in assess(kept).checks)


def test_the_cli_chooses_by_the_data_unless_a_model_is_named(tmp_path) -> None:
    from click.testing import CliRunner

    from vantage.cli.main import cli

    views, size = _views(np.random.default_rng(1), 8)  # k3 undetermined (the test above)
    path = tmp_path / "views.json"
    path.write_text(json.dumps({"image_size": list(size), "object_points": views[0].object_points_mm.tolist(),
                                "views": [{"name": v.name, "image_points": v.image_points_px.tolist()}
                                          for v in views]}))
    docs = {}
    for named in ([], ["--model", "k1k2p1p2k3"]):
        res = CliRunner().invoke(cli, ["calibrate", "--correspondences", str(path), "--resample", "0", "--json",
                                       *named])
        assert res.exit_code == 0, res.output
        docs[bool(named)] = json.loads(res.output)
    assert docs[False]["dist_model"] == "k1k2p1p2" and "dist_model" in docs[False]["verdict"]["checks"]
    assert docs[True]["dist_model"] == "k1k2p1p2k3" and "dist_model" not in docs[True]["verdict"]["checks"]
