"""`analysis.adjustment: joint` through the whole import: rendered images of a simulated robot cell (detection,
calibration, the sequential hand-eye), then the joint adjustment stage; the report says which path produced
the numbers and keeps the sequential ones beside them."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tests.sessions_support import wait_for_job
from vantage.core.board import Board
from vantage.core.handeye import rotation_angle_deg
from vantage.core.joint_errors import chain_errors
from vantage.core.simulate import simulate_session
from vantage.core.simulate.cells import eye_in_hand_close

pytestmark = pytest.mark.slow


def _zip(folder: Path, analysis: dict, robot: dict | None = None, tracker: dict | None = None) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for p in sorted(folder.rglob("*")):
            rel = p.relative_to(folder).as_posix()
            if not p.is_file() or rel == "ground_truth.json":
                continue
            data = p.read_bytes()
            if rel == "session.json":
                doc = json.loads(data)
                doc["name"] = doc["name"] + " joint"
                doc.setdefault("analysis", {}).update(analysis)
                doc["robot"].update(robot or {})
                if tracker is not None:
                    doc["tracker"] = tracker
                data = json.dumps(doc).encode()
            z.writestr(rel, data)
    return buf.getvalue()


def _true_overall_mm(truth: dict, mount: str, used: set[str]) -> float:
    """The overall error's truth over the stops `used` (`vantage.core.joint_errors`): the chain's error at the true
    flange poses and board transform."""
    stops = [s for s in truth["robot"]["stops"] if s["stop"] in used]
    b = truth["board"]
    centre_board_mm = Board(cols=b["cols"], rows=b["rows"], square_mm=b["square_mm"]).centre_board()
    F = np.array([s["base_from_flange_reported"]["matrix"] for s in stops])
    F_true = np.array([s["base_from_flange_true"]["matrix"] for s in stops])
    board = np.asarray(truth["flange_from_board" if mount == "eye_to_hand" else "base_from_board"]["matrix"])
    return float(np.linalg.norm(chain_errors(mount, F, F_true, board, centre_board_mm), axis=1).mean())


def _check_overall_sd(he: dict, truth: dict, mount: str) -> None:
    """The overall error's 95 % interval from the joint covariance holds its truth."""
    sd = he["adjustment"]["overall_sd"]
    true_mm = _true_overall_mm(truth, mount, {row["stop"] for row in he["per_stop"]})
    print(f"{mount}: overall {he['overall_mm']:.4f} mm (σ {sd['sd_mm']:.4f}, 95 % {sd['interval_95_mm']}), "
          f"truth {true_mm:.4f} mm")
    assert sd["overall_mm"] == pytest.approx(he["overall_mm"])
    assert sd["interval_95_mm"][0] <= true_mm <= sd["interval_95_mm"][1], (sd, true_mm)


def test_joint_adjustment_stage_in_the_import(client, simulated) -> None:
    """Eye-to-hand, 3 locations × 8 stops, with the robot's repeatability declared in session.json (here the
    simulator's own σ, so the figures are those of the matched prior: bench/joint_prior.py varies it)."""
    folder, _ = simulated(locations=3, stops=8, robot=True)
    truth = json.loads((folder / "ground_truth.json").read_text())
    declared = {"translation_mm": truth["robot"]["position_noise_mm"],
                "rotation_deg": truth["robot"]["rotation_noise_deg"]}
    # the tracker's σ declared as the simulator's noise: the figures are those of the matched weight
    tracker_declared = {"sigma_mm": truth["tracker"]["noise_mm"]}
    archive = _zip(folder, {"adjustment": "joint"}, {"repeatability": declared}, tracker_declared)
    r = client.post("/api/v1/sessions/import", files={"archive": ("s.zip", archive, "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    report = client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()
    joint_mm, seq_mm = [], []
    for loc, loc_true in zip(report["locations"], truth["locations"], strict=True):
        he = loc["handeye"]
        adj = he["adjustment"]
        assert adj["source"] == "joint", adj
        T = np.asarray(loc_true["base_from_cam"]["matrix"])
        B, S = np.asarray(he["base_from_cam"]), np.asarray(adj["sequential"]["base_from_cam"])
        joint_mm.append(float(np.linalg.norm(B[:3, 3] - T[:3, 3])))
        seq_mm.append(float(np.linalg.norm(S[:3, 3] - T[:3, 3])))
        rot = rotation_angle_deg(B[:3, :3], T[:3, :3])
        sd = adj["base_from_cam_sd"]
        print(f"{loc['label']}: joint {joint_mm[-1]:.3f} mm {rot:.4f}° (σ {sd['rotation_deg']} deg, "
              f"{sd['translation_mm']} mm), sequential {seq_mm[-1]:.3f} mm")
        assert rot < 4 * float(np.linalg.norm(sd["rotation_deg"])), (loc["label"], rot)
        assert len(he["per_stop"]) == 8 and np.isfinite(he["overall_mm"])
        _check_uncertainty_map(adj["uncertainty_map"], loc["label"])
        rep = adj["robot_repeatability"]
        assert rep["source"].startswith("declared") and (rep["position_mm"], rep["rotation_deg"]) == (
            declared["translation_mm"], declared["rotation_deg"]), rep
        _check_overall_sd(he, truth, "eye_to_hand")
    _check_tracker(report, truth)
    assert np.mean(joint_mm) < np.mean(seq_mm), (joint_mm, seq_mm)
    # the robot's flange poses adjusted as measurements (held exact it was 0.32–0.41 mm): seen 0.06–0.07 mm
    assert max(joint_mm) < 0.3, joint_mm
    page = client.get(f"/sessions/{r.json()['session_id']}")
    assert page.status_code == 200
    assert 'id="uncertainty-map"' in page.text and "Projection uncertainty at the working distance (px" in page.text
    # the page says what the flange poses were held to, and the overall error's σ and interval the report has
    first = report["locations"][0]["handeye"]["adjustment"]
    assert page.text.count('class="handeye-prior"') == 3 and first["robot_repeatability"]["source"] in page.text
    assert page.text.count('class="handeye-tracker" data-source="joint"') == 3
    assert f"registration error {first['tracker']['overall_mm']:.3f} mm" in page.text
    o = first["overall_sd"]
    assert f"σ {o['sd_mm']:.3f}; 95 % {o['interval_95_mm'][0]:.3f}–{o['interval_95_mm'][1]:.3f}" in page.text
    tk = first["tracker"]
    assert tk["tracker_sigma_mm"] == tracker_declared["sigma_mm"] and tk["tracker_sigma_source"].startswith(
        "declared"), tk["tracker_sigma_source"]
    assert f"σ {tk['tracker_sigma_mm']:.3f} mm per axis, {tk['tracker_sigma_source']}" in page.text
    # the declarations are stored with the session and written back by its export
    exported = client.get(f"/api/v1/sessions/{r.json()['session_id']}/export.zip")
    with zipfile.ZipFile(io.BytesIO(exported.content)) as z:
        manifest = json.loads(z.read("session.json"))
    assert manifest["robot"]["repeatability"] == declared and manifest["tracker"] == tracker_declared


def _check_tracker(report: dict, truth: dict) -> None:
    """The tracker joined the adjustment (pick-and-place: the readings span a plane and the board turns):
    tracker_from_base near the truth at the SMR points, the SMR point at the board centre, the misfit the tracker's
    noise; one block for the session's chain, the same in every location, with each location's sequential
    registration beside it."""
    blocks = [loc["handeye"]["adjustment"]["tracker"] for loc in report["locations"]]
    tk = blocks[0]
    same = [{k: v for k, v in b.items() if k != "sequential"} for b in blocks]  # the sequential one is per location
    assert all(b == same[0] for b in same) and tk["source"] == "joint" and tk["message"] is None, tk
    T = np.asarray(tk["tracker_from_base"])
    T_true = np.asarray(truth["tracker"]["tracker_from_world"]["matrix"]) @ np.asarray(
        truth["robot"]["world_from_base"]["matrix"])
    base_from_world = np.linalg.inv(np.asarray(truth["robot"]["world_from_base"]["matrix"]))
    q = np.array([base_from_world[:3, :3] @ s["smr_world_mm"] + base_from_world[:3, 3] for s in truth["stops"]])
    at_smr = np.linalg.norm(q @ T[:3, :3].T + T[:3, 3] - (q @ T_true[:3, :3].T + T_true[:3, 3]), axis=1).mean()
    smr_mm = float(np.linalg.norm(tk["smr_offset_mm"]))
    sd = tk["tracker_from_base_sd"]
    print(f"tracker: tracker_from_base at the SMR points {at_smr:.4f} mm (σ {sd['at_points_mm']:.4f}), SMR "
          f"{smr_mm:.4f} mm from the centre (σ {tk['smr_sd_mm']}), misfit {tk['overall_mm']:.4f} mm (σ "
          f"{tk['overall_sd']['sd_mm']:.4f}, 95 % {tk['overall_sd']['interval_95_mm']}); sequential "
          f"{tk['sequential']['overall_mm']:.4f} mm")
    assert at_smr < 0.06 and smr_mm < 0.06, (at_smr, smr_mm)
    assert 0.02 < tk["overall_mm"] < 0.04 and tk["overall_sd"]["overall_mm"] == tk["overall_mm"], tk["overall_mm"]
    assert tk["sequential"]["tracker_from_base"] is not None and tk["n_readings"] == len(truth["stops"])
    # the interval is the true chain's error: the tracker's own noise, measured − true reading
    noise_mm = float(np.mean([np.linalg.norm(np.subtract(s["smr_tracker_measured_mm"], s["smr_tracker_true_mm"]))
                              for s in truth["stops"]]))
    lo, hi = tk["overall_sd"]["interval_95_mm"]
    assert lo <= noise_mm <= hi, (lo, noise_mm, hi)


def _check_uncertainty_map(m: dict, label: str) -> None:
    """The map is titled, in px, at a working distance, and grows toward the image corners (fewer corners there
    than at the centre, where every view puts the board)."""
    assert m["unit"] == "px" and "working distance" in m["title"] and m["working_distance_mm"] > 0, m["title"]
    values = np.asarray(m["values"])
    assert values.shape == tuple(m["grid"]["shape"]) and np.all(np.isfinite(values)) and np.all(values > 0)
    rows, cols = values.shape
    centre = values[rows // 2, cols // 2]
    corners = [values[0, 0], values[0, -1], values[-1, 0], values[-1, -1]]
    print(f"{label}: σ map at {m['working_distance_mm']:.0f} mm: centre {centre:.4f} px, corners "
          f"{np.round(corners, 4).tolist()} px, median {m['median_px']:.4f}, max {m['max_px']:.4f} px")
    assert min(corners) > centre, (label, centre, corners)


def test_joint_adjustment_eye_in_hand_import(client, tmp_path) -> None:
    """Eye-in-hand through the import, in a cell of a real eye-in-hand arm's geometry (`simulate.cells.
    EYE_IN_HAND_CLOSE`: a 24×17 board of 15 mm about 420 mm from a 1920×1200 camera on the flange; rendered images,
    8 stops, intrinsics estimated): the dual chain's flange_from_cam and base_from_board from the joint adjustment
    within 0.3 mm / 0.02° of the truth and within 3σ of their own covariance (seed 4: flange_from_cam 0.078 mm /
    0.0082°, σ norm 0.044 mm / 0.0048°, base_from_board 0.055 mm / 0.0072°, as `python -m bench.eye_in_hand_cell`
    finds on the same renders without the import; it gives 8 seeds of both cells), and closer than the sequential
    path's (0.193 mm / 0.0172° on seed 4). The
    simulator's default eye-in-hand scene, a 150 × 105 mm board 1.6 m away, gives 0.63 mm / 0.065° on the same
    seed, σ 0.53 mm / 0.039°: its 8 views cannot meet the mark."""
    folder = tmp_path / "eye-in-hand-close"
    simulate_session(eye_in_hand_close(), folder, 4, workers=1)
    truth = json.loads((folder / "ground_truth.json").read_text())
    r = client.post("/api/v1/sessions/import",
                    files={"archive": ("s.zip", _zip(folder, {"adjustment": "joint"}), "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    report = client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()
    loc = report["locations"][0]
    he = loc["handeye"]
    adj = he["adjustment"]
    assert adj["source"] == "joint" and adj["mount"] == "eye_in_hand", adj
    T = np.asarray(truth["locations"][0]["flange_from_cam"]["matrix"])
    Y, S = np.asarray(he["flange_from_cam"]), np.asarray(adj["sequential"]["flange_from_cam"])
    err_mm = float(np.linalg.norm(Y[:3, 3] - T[:3, 3]))
    seq_mm = float(np.linalg.norm(S[:3, 3] - T[:3, 3]))
    rot = rotation_angle_deg(Y[:3, :3], T[:3, :3])
    Z, Z_true = np.asarray(he["base_from_board"]), np.asarray(truth["base_from_board"]["matrix"])
    board_mm, board_deg = float(np.linalg.norm(Z[:3, 3] - Z_true[:3, 3])), rotation_angle_deg(Z[:3, :3], Z_true[:3, :3])
    sd = adj["flange_from_cam_sd"]
    print(f"eye-in-hand import: flange_from_cam joint {err_mm:.3f} mm {rot:.4f}° (σ {sd['rotation_deg']} deg, "
          f"{sd['translation_mm']} mm), sequential {seq_mm:.3f} mm {rotation_angle_deg(S[:3, :3], T[:3, :3]):.4f}°; "
          f"base_from_board {board_mm:.3f} mm {board_deg:.4f}°")
    assert err_mm < 0.3 and rot < 0.02 and board_mm < 0.3 and board_deg < 0.02, (err_mm, rot, board_mm, board_deg)
    assert err_mm < 3 * float(np.linalg.norm(sd["translation_mm"])), err_mm
    assert rot < 3 * float(np.linalg.norm(sd["rotation_deg"])), rot
    # joint ≤ sequential: seed 4 gives 0.078 mm / 0.0082° against 0.193 mm / 0.0172°
    seq_deg = rotation_angle_deg(S[:3, :3], T[:3, :3])
    assert err_mm < seq_mm and rot < seq_deg, (err_mm, seq_mm, rot, seq_deg)
    assert np.isfinite(he["overall_mm"])
    _check_uncertainty_map(adj["uncertainty_map"], loc["label"])
    assert adj["robot_repeatability"]["source"].startswith("assumed"), adj["robot_repeatability"]
    _check_overall_sd(he, truth, "eye_in_hand")


def test_the_straight_line_import_keeps_the_sequential_registration_and_says_why(client, simulated) -> None:
    """The straight-line path (2 locations × 6 rendered stops): the readings cannot determine tracker_from_base's
    rotation about the line, so the joint adjustment leaves the tracker out; the report's tracker block says
    "sequential" with the reason, the hand-eye numbers stay the joint's, and the page prints the warning."""
    folder, _ = simulated(locations=2, stops=6, robot=True, path="linear")
    r = client.post("/api/v1/sessions/import",
                    files={"archive": ("s.zip", _zip(folder, {"adjustment": "joint"}), "application/zip")})
    assert r.status_code == 202, r.text
    job = wait_for_job(client, r.json()["job_url"])
    assert job["status"] == "done", job
    report = client.get(f"/api/v1/sessions/{r.json()['session_id']}/report").json()
    for loc in report["locations"]:
        adj = loc["handeye"]["adjustment"]
        tk = adj["tracker"]
        print(f"{loc['label']}: {tk['message']} (sequential: {tk['sequential']})")
        assert adj["source"] == "joint" and tk["source"] == "sequential", (adj["source"], tk["source"])
        assert "rotation of tracker_from_base" in tk["message"] and tk["message"] in adj["warnings"]
        assert "tracker_from_base" not in tk and "overall_mm" not in tk, sorted(tk)
        # the sequential registration meets the same line and says so itself
        assert tk["sequential"]["tracker_from_base"] is None and "collinear" in tk["sequential"]["message"]
    page = client.get(f"/sessions/{r.json()['session_id']}")
    assert page.text.count('class="handeye-tracker" data-source="sequential"') == 2
    assert "the joint adjustment leaves the tracker out" in page.text and "collinear" in page.text
