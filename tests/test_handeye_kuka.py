"""A real robot set, imported as recorded: RWHE-Calib kuka_2 (28 images 1920×1200, a 24×17 board of 15 mm
squares standing still, the camera on a KUKA flange, the controller's 4×4 poses in metres with no word on
their direction). The tool must find the units and the direction itself, and then match OpenCV's best
closed form (Tsai, Park, Horaud) refined on the same corners: board-centre error and leave-one-out error
within 10 %. And the same set imported as recorded through the import (session.json naming its pose file,
its images under one location): the direction, the units and the solve stated in the report. Detecting the
28 views is the slow part of each, and nothing is cached on disk."""

from __future__ import annotations

import io
import json
import zipfile

import cv2
import numpy as np
import pytest

from tests.conftest import shared_path
from tests.sessions_support import wait_for_job
from vantage.core import handeye as he
from vantage.core import handeye_checks as hc
from vantage.core.board import Board
from vantage.core.handeye_intrinsics import opencv_third, warm_third
from vantage.core.handeye_refine import RefinementProblem, invert, refine
from vantage.core.robot_pose_files import read_matrix_poses

pytestmark = pytest.mark.slow

BOARD = Board(cols=24, rows=17, square_mm=15.0)


def _opencv_refined(F, C, corners, K, dist, keep, method):
    """OpenCV's eye-in-hand closed form (cam2gripper = flange_from_cam) on the stops `keep`, refined over the
    same corners by the same reprojection cost: (flange_from_cam, base_from_board), mm."""
    Fk, Ck = F[keep], C[keep]
    R, t = cv2.calibrateHandEye(list(Fk[:, :3, :3]), list(Fk[:, :3, 3:]), list(Ck[:, :3, :3]), list(Ck[:, :3, 3:]),
                                method=method)
    Y = np.eye(4)
    Y[:3, :3], Y[:3, 3] = R, t.ravel()
    Z = he._average_flange_from_board(Fk, Y, Ck)  # base_from_board from every stop, rotation-averaged
    problem = RefinementProblem(invert(Fk), BOARD.object_points(), corners[keep], K, dist, Y, Z)
    return problem.transforms(refine(problem).x)


def test_kuka_2_as_recorded_direction_units_and_opencv_parity() -> None:
    folder = shared_path("datasets", "rwhe-kuka-2")
    images = sorted(folder.glob("im_*.png"))
    assert len(images) == 28
    P = BOARD.object_points().astype(np.float32)
    corners, size = [], None
    for path in images:
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        size = grey.shape[::-1]
        ok, c = cv2.findChessboardCornersSB(grey, (BOARD.cols, BOARD.rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        assert ok, path.name
        corners.append(c.reshape(-1, 2).astype(np.float64))
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera([P] * len(corners), [c.astype(np.float32) for c in corners],
                                                     size, None, None)
    assert rms < 0.5
    C = np.array([he.rigid(cv2.Rodrigues(r)[0], t) for r, t in zip(rvecs, tvecs, strict=True)])
    corners_px = np.array(corners)
    stops = [p.stem for p in images]
    # the intrinsics drift's solve of a third (from the views' poses, `warm_third`) lands on OpenCV's calibration
    # of the same third (`opencv_third`): fx, fy, cx, cy to 1e-9, their σ to 1e-5 (relative)
    rv, tv = np.array(rvecs).reshape(-1, 3), np.array(tvecs).reshape(-1, 3)
    for third in (slice(0, 9), slice(-9, None)):
        warm = warm_third(BOARD.object_points(), corners_px[third], K, dist, rv[third], tv[third])
        cv = opencv_third(BOARD.object_points(), corners_px[third], K, dist, size)
        assert warm is not None
        np.testing.assert_allclose(warm[0], cv[0], rtol=1e-9, atol=0)
        np.testing.assert_allclose(warm[1], cv[1], rtol=1e-5, atol=0)

    # units: detected, and stated
    pf = read_matrix_poses(folder / "RobotPosesVec.txt", stops=stops)
    assert pf.units == "m" and "metres" in pf.units_note
    # … and found from the motions alone, when the reader is told (wrongly) that the file is mm
    as_mm = read_matrix_poses(folder / "RobotPosesVec.txt", stops=stops, units="mm")
    pre_mm = hc.prepare(as_mm.poses.base_from_flange, C, "eye_to_hand", mount_declared=False, units_declared=False)
    assert pre_mm.refusal is None and pre_mm.scale == 1000.0 and pre_mm.mount == "eye_in_hand"
    # declared mm and wrong: refused with the reason, not solved
    refused = hc.prepare(as_mm.poses.base_from_flange, C, "eye_to_hand", mount_declared=False, units_declared=True)
    assert refused.refusal is not None and "units were declared" in refused.refusal

    # direction: the default eye-to-hand does not fit; the check says so and solves eye-in-hand
    F = pf.poses.base_from_flange
    pre = hc.prepare(F, C, "eye_to_hand", mount_declared=False, units_declared=False)
    direction = next(c for c in pre.checks if c.name == "pose direction and units")
    print(direction.message, "|", direction.value)
    assert pre.refusal is None and pre.mount == "eye_in_hand" and direction.status == "fixed"
    assert "eye-in-hand" in direction.message
    assert next(c for c in pre.checks if c.name == "image–pose pairing").status == "ok"
    # declared eye-to-hand: the poses are taken as tool→base instead — the same solve
    declared = hc.prepare(F, C, "eye_to_hand", mount_declared=True, units_declared=False)
    assert declared.mount == "eye_in_hand" and "tool→base" in declared.checks[1].message
    # a pairing shifted by one (a lost image) is named
    shifted, best = hc.pairing_check(invert(F[:-1]), C[1:])
    assert shifted.status == "fail" and best == -1, shifted

    centre = BOARD.centre_board()
    r = he.solve_hand_eye(stops, F, C, BOARD.object_points(), K, dist, centre, corners_px, mount=pre.mount,
                          loo="exact", shuffles=0)
    assert r.method == "refined" and r.loo_overall_mm is not None
    best_overall = best_loo = np.inf
    n = len(stops)
    for method in (cv2.CALIB_HAND_EYE_TSAI, cv2.CALIB_HAND_EYE_PARK, cv2.CALIB_HAND_EYE_HORAUD):
        Y, Z = _opencv_refined(F, C, corners_px, K, dist, np.arange(n), method)
        overall = float(np.linalg.norm(he._base_frame(he.centre_errors(Y, Z, invert(F), C, centre), F,
                                                      "eye_in_hand"), axis=1).mean())
        if overall < best_overall:
            best_overall, best_method = overall, method
    loo = []
    for i in range(n):
        Y, Z = _opencv_refined(F, C, corners_px, K, dist, np.arange(n) != i, best_method)
        loo.append(float(np.linalg.norm(he.centre_errors(Y, Z, invert(F[i:i + 1]), C[i:i + 1], centre)[0])))
    best_loo = float(np.mean(loo))
    print(f"kuka_2: vantage overall {r.overall_mm:.4f} mm, LOO {r.loo_overall_mm:.4f} mm; OpenCV best refined "
          f"overall {best_overall:.4f} mm, LOO {best_loo:.4f} mm; flange_from_cam t {r.flange_from_cam[:3, 3]}")
    assert r.overall_mm <= 1.10 * best_overall
    assert r.loo_overall_mm <= 1.10 * best_loo
    # and the eye-to-hand reading, as the tool used to take it, is far off: the check matters
    wrong = he.solve_hand_eye(stops, F, C, BOARD.object_points(), K, dist, centre, corners_px, mount="eye_to_hand",
                              loo="one_step", shuffles=0)
    assert wrong.overall_mm > 20 * r.overall_mm


def kuka_zip(folder, manifest_robot: dict) -> bytes:
    """The set as recorded, zipped as a session: its 28 images under location ``flange`` and its pose file
    beside session.json, unconverted."""
    manifest = {"format": "vantage-session/1", "name": "rwhe kuka_2", "board": {"cols": 24, "rows": 17,
                "square_mm": 15.0}, "camera": {"name": "kuka_2 camera"},
                "locations": [{"label": "flange", "d_mm": 0}], "robot": manifest_robot}
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        z.writestr("session.json", json.dumps(manifest))
        z.write(folder / "RobotPosesVec.txt", "RobotPosesVec.txt")
        for path in sorted(folder.glob("im_*.png")):
            z.write(path, f"flange/{path.name}")
    return buf.getvalue()


def test_kuka_2_imported_as_recorded_finds_direction_and_units(client) -> None:
    folder = shared_path("datasets", "rwhe-kuka-2")
    r = client.post("/api/v1/sessions/import", files={"archive": ("kuka.zip", kuka_zip(
        folder, {"poses": "RobotPosesVec.txt", "name": "KUKA"}), "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"], timeout_s=900.0)
    assert job["status"] == "done", job
    report = client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()
    he_ = report["locations"][0]["handeye"]
    checks = {c["name"]: c for c in he_["checks"]}
    direction = checks["pose direction and units"]
    print(he_["mount"], he_["overall_mm"], he_["loo_overall_mm"], "|", he_["pose_units"], "|", direction["message"])
    # the units read from the values (metres) and stated; the direction found from the motions: eye-in-hand
    assert "metres (detected" in he_["pose_units"]["note"] and he_["pose_units"]["rescaled_by"] == 1.0
    assert he_["mount"] == "eye_in_hand" and direction["status"] == "fixed" and "eye-in-hand" in direction["message"]
    assert checks["image–pose pairing"]["status"] == "ok"
    # tested on the real corners, the 28 stops in file-name order: the set's focal length and principal point
    # shrink along the capture (first third fx 1058.8, middle 1056.4, last 1055.4 px by OpenCV's own
    # calibration, while interleaved thirds agree within 0.4 px): a trend in capture order, named
    drift = checks["intrinsics drift"]
    print("intrinsics drift:", drift["status"], drift["value"])
    assert drift["status"] == "warn" and "first third" in drift["value"] and "fx -0.2" in drift["value"]
    assert he_["robot"]["rotation"] == "matrix" and he_["robot"]["n_poses"] == 28
    # solved as well as the hand-made comparison above does with OpenCV's own calibration (0.56 mm there)
    assert he_["method"] == "refined" and he_["overall_mm"] < 1.0 and he_["loo_overall_mm"] < 1.2
