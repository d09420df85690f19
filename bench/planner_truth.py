"""The planner's error model against the simulator's truth, on imports kept by `bench.planner_calibration --keep DIR`:
`python -m bench.planner_truth DIR [--held-out] [--draws N]` (bench/README.md, row 21).

Per kept render (cell, seed) the first-order model is built from the import's OWN views — its shared camera model
(px), every used view's pose (cam_from_board, mm) and seen corners, OpenCV's jacobians — not from the planner's
reconstruction of the cell, so it is the model the planner approximates, with nothing of the planner's geometry
or visibility in it. Printed:

* `intrinsics`: the shared solve's error against the true camera (fx fy cx cy px, distortion) in units of the
  covariance σ²·S⁻¹ that model predicts (S the Schur complement of every view's normal equations, σ the session's
  pooled residual σ as the planner estimates it): RMS of z = error / σ_predicted per parameter and mean χ²/p
  (1 if the predicted covariance is the spread over renders).
* `parts`: each location's registration residual split, with the truth, into its pose part (the views posed
  again with the TRUE intrinsics from the same detected corners, minus the true board centres) and its
  shared-intrinsics part (the import's poses minus those), each projected onto the registration's residual
  space (`plan_propagation.registration_projection`) as mean square per stop (mm²), measured against predicted
  (σ²·G·C⁻¹·Gᵀ and σ²·H·S⁻¹·Hᵀ): Σ measured / Σ predicted over all locations and renders, and per candidate.
* `rho`: Spearman ρ over the candidates' means (the means over seeds, as `planner_calibration`) of this model's
  prediction (√ of its expected mean square) against the measured overall; and the ρ an exact first-order
  prediction would reach with these candidates and seeds, 10/50/90 % over `--draws` Monte Carlo draws of the
  whole joint Gaussian of every render — the intrinsics error δk ~ N(0, σ²S⁻¹) common to all its locations, each
  pose −C⁻¹·B·δk plus its own N(0, σ²C⁻¹), the tracker's 0.02 mm — (`joint`), and with δk drawn apart per
  location (`independent`, what `planner_calibration`'s `if_exact` assumes).

`--per-view`: each view's σ its own residual σ (the corners' errors are independent of the pose fit's
residuals for Gaussian noise, so this is not the measurement's own scatter fed back); `--weighted`: the
intrinsics' covariance of a solve weighing each view by 1/σ_v² instead of the import's unweighted one (with
`--per-view`, the two differ). Not a timed benchmark: figures of accuracy, written with the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.planner_calibration import CELLS, HELD_OUT, _scenario

#: The tracker's σ per axis the planner assumes for a session, mm (`services.plan.SESSION_TRACKER_NOISE_MM`).
TRACKER_MM = 0.02


@dataclass
class LocationModel:
    """One location of one render: per used view the centre jacobian G (3, 6) in the tracker frame (mm per rad,
    mm), C⁻¹ (6, 6) and B = JpᵀJi (6, p) at unit σ; P (3M, 3M) the registration's projection; the measured
    pose and intrinsics parts (mm², mean square per stop) and the import's overall (mm)."""

    cell: int
    seed: int
    label: str
    overall_mm: float
    G: list[Any] = field(default_factory=list)
    Cinv: list[Any] = field(default_factory=list)
    B: list[Any] = field(default_factory=list)
    P: Any = None
    measured: dict[str, float] = field(default_factory=dict)
    predicted: dict[str, float] = field(default_factory=dict)


@dataclass
class RenderModel:
    """One kept render: σ (px), S⁻¹ (p, p) at unit σ, the intrinsics error (p,) and its locations."""

    cell: int
    seed: int
    sigma_px: float
    S_inv: Any
    delta: Any
    locations: list[LocationModel]


def _centre_jacobian(rvec: Any, tvec: Any, centre: Any) -> tuple[Any, Any]:
    """(the board centre in the camera frame (3,) mm, its jacobian (3, 6) in (rvec rad, tvec mm)), by central
    differences of the rotation."""
    import cv2

    G = np.zeros((3, 6))
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1e-7
        G[:, k] = (cv2.Rodrigues(rvec + step)[0] @ centre - cv2.Rodrigues(rvec - step)[0] @ centre) / 2e-7
    G[:, 3:] = np.eye(3)
    return cv2.Rodrigues(rvec)[0] @ centre + tvec, G


def _location_model(loc: Any, scene: Any, model: Any, board: Any, cols: list[int], tracker: dict[str, Any],
                    info: dict[str, Any], index: int, seed: int, sigma: float, per_view: bool) -> LocationModel | None:
    """`LocationModel` of stored location `loc` (its used views with tracker readings; None with fewer than 3),
    its views' intrinsics information (the Schur complement S_v at unit σ) added in place to `info`'s sums
    "unweighted" (Σ S_v), "weighted" (Σ S_v·σ²/σ_v²) and "spread" (Σ S_v·σ_v²/σ²); `per_view`: σ_v each view's
    own residual σ (`corner_noise.view_rms_px`), else the pooled `sigma` (px) for every view."""
    import cv2

    from vantage.core import plan_propagation as prop
    from vantage.core.corner_noise import view_rms_px
    from vantage.store.results import location_result, registration_of

    reg = next((r for r in loc.registrations if r.n_frames == 1), None)
    if reg is None or loc.overall_error_mm is None:
        return None
    K_true, dist_true = scene.model.K, np.asarray(scene.model.dist, dtype=np.float64)
    obj, centre = board.object_points(), board.centre_board()
    R_reg = registration_of(reg).tracker_from_cam[:3, :3]
    li = scene.labels.index(loc.label)
    lm = LocationModel(index, seed, loc.label, float(loc.overall_error_mm))
    d_pose, d_intr, centres = [], [], []
    for v in location_result(loc).used_views():
        if v.stop not in tracker or v.corners_px is None or v.rvec is None or v.tvec_mm is None:
            continue
        det = np.asarray(v.corners_px, dtype=np.float64).reshape(-1, 2)
        ok = np.isfinite(det).all(axis=1)
        rv = np.asarray(v.rvec, dtype=np.float64).ravel()
        tv = np.asarray(v.tvec_mm, dtype=np.float64).ravel()
        _, J = cv2.projectPoints(obj[ok], rv, tv, model.K, model.dist)
        Jp, Ji = J[:, :6], J[:, 6:10 + len(model.dist)][:, cols]
        w = (sigma / view_rms_px(v.residuals_px)[0]) ** 2 if per_view and v.residuals_px is not None else 1.0
        C, B = Jp.T @ Jp, Jp.T @ Ji
        S_v = Ji.T @ Ji - B.T @ np.linalg.solve(C, B)
        info["unweighted"] += S_v
        info["weighted"] += w * S_v
        info["spread"] += S_v / w
        C, B = w * C, w * B                                            # pose covariance σ²·C⁻¹/w = σ_v²·C⁻¹
        c_import, G = _centre_jacobian(rv, tv, centre)
        _, r2, t2 = cv2.solvePnP(obj[ok], det[ok], K_true, dist_true, rv.copy(), tv.copy(), True,
                                 flags=cv2.SOLVEPNP_ITERATIVE)
        c_true_k = cv2.Rodrigues(r2)[0] @ centre + t2.ravel()
        T = scene.views[li][scene.stop_ids.index(v.stop)].cam_from_board
        c_true = T[:3, :3] @ centre + T[:3, 3]
        lm.G.append(R_reg @ G)
        lm.Cinv.append(np.linalg.inv(C))
        lm.B.append(B)
        d_pose.append(R_reg @ (c_true_k - c_true))
        d_intr.append(R_reg @ (c_import - c_true_k))
        centres.append(R_reg @ c_import)
    if len(centres) < 3:
        return None
    M = len(centres)
    lm.P = prop.registration_projection(np.array(centres)[None], np.ones((1, M)))[0]
    lm.measured = {"pose": float(np.sum((lm.P @ np.concatenate(d_pose)) ** 2) / M),
                   "intrinsics": float(np.sum((lm.P @ np.concatenate(d_intr)) ** 2) / M)}
    return lm


def render_model(kept: Path, cells: list[dict[str, Any]], index: int, seed: int, per_view: bool = False,
                 weighted: bool = False) -> RenderModel:
    """The first-order model of the import kept in `kept/cell{index}-s{seed}` (module docstring); `per_view`:
    σ of each view its own residual σ; `weighted`: the intrinsics' covariance of a solve weighing each view by
    1/σ_v² (what the planner's shaped model gave before) instead of the import's unweighted solve's."""
    from sqlalchemy import select

    from vantage.core import plan_propagation as prop
    from vantage.core.plan_session import corner_noise_from_residuals
    from vantage.core.simulate.scene import build_scene
    from vantage.services import plan as plan_service
    from vantage.services.analysis import board_from_spec
    from vantage.services.sessions import get_session
    from vantage.settings import Settings
    from vantage.store.db import make_engine, make_session_factory
    from vantage.store.models import Session as SessionRow
    from vantage.store.results import camera_model

    scene = build_scene(_scenario(cells[index]), seed)
    dist_true = np.asarray(scene.model.dist, dtype=np.float64)
    engine = make_engine(Settings(data_dir=kept / f"cell{index}-s{seed}", workers=1).resolved_database_url)
    try:
        with make_session_factory(engine)() as db:
            session = get_session(db, db.scalars(select(SessionRow.id)).one())
            located = [loc for loc in session.locations if loc.calibration is not None and loc.views]
            cal = located[0].calibration
            assert cal is not None
            model = camera_model(cal)
            b = session.board_spec
            board = board_from_spec(b)
            sigma = corner_noise_from_residuals([plan_service._measured(loc) for loc in located], cal.dist_model,
                                                "shared")
            cols, _ = prop.free_intrinsics(model, cal.dist_model, False)
            tracker = {r.stop_id: np.array([r.x_mm, r.y_mm, r.z_mm]) for r in session.tracker_readings}
            info = {k: np.zeros((len(cols), len(cols))) for k in ("unweighted", "weighted", "spread")}
            pending = []
            for loc in located:
                lm = _location_model(loc, scene, model, board, cols, tracker, info, index, seed, sigma, per_view)
                if lm is not None:
                    pending.append(lm)
            if weighted:
                S_inv = np.linalg.inv(info["weighted"])
            else:
                inv = np.linalg.inv(info["unweighted"])
                S_inv = inv @ info["spread"] @ inv
                S_inv = 0.5 * (S_inv + S_inv.T)
            for lm in pending:
                M = len(lm.G)
                pose = np.zeros((3 * M, 3 * M))
                H = np.zeros((3 * M, len(cols)))
                for m, (G, Ci, B) in enumerate(zip(lm.G, lm.Cinv, lm.B, strict=True)):
                    pose[3 * m:3 * m + 3, 3 * m:3 * m + 3] = G @ Ci @ G.T
                    H[3 * m:3 * m + 3] = G @ Ci @ B
                lm.predicted = {"pose": sigma**2 * float(np.trace(lm.P @ pose @ lm.P.T)) / M,
                                "intrinsics": sigma**2 * float(np.trace(lm.P @ H @ S_inv @ H.T @ lm.P.T)) / M,
                                "tracker": TRACKER_MM**2 * float(np.trace(lm.P)) / M}
            truth = np.r_[scene.model.fx, scene.model.fy, scene.model.cx, scene.model.cy, dist_true]
            est = np.r_[model.fx, model.fy, model.cx, model.cy, np.zeros(len(dist_true))]
            est[4:4 + len(model.dist)] = model.dist
            return RenderModel(index, seed, sigma, S_inv, (est - truth)[cols], pending)
    finally:
        engine.dispose()


def _overall_draws(render: RenderModel, lm: LocationModel, dk: Any, rng: Any) -> Any:
    """(draws,) overall errors (mm, mean ‖e‖ over the stops) of `lm` for intrinsics errors `dk` (p, draws) at
    unit σ, each view's own pose noise and the tracker's drawn from `rng`."""
    s = render.sigma_px
    draws = dk.shape[1]
    e = []
    for G, Ci, B in zip(lm.G, lm.Cinv, lm.B, strict=True):
        own = np.linalg.cholesky(Ci) @ rng.standard_normal((6, draws))
        e.append(s * (G @ (own - Ci @ B @ dk)) + TRACKER_MM * rng.standard_normal((3, draws)))
    r = lm.P @ np.concatenate(e)
    return np.linalg.norm(r.reshape(len(lm.G), 3, draws), axis=1).mean(axis=0)


def summarise(renders: list[RenderModel], draws: int, seed: int = 0) -> dict[str, Any]:
    """The figures of the module docstring."""
    from scipy.stats import spearmanr

    z = np.array([r.delta[:4] / (r.sigma_px * np.sqrt(np.diag(r.S_inv))[:4]) for r in renders])
    chi2 = [float(r.delta @ np.linalg.solve(r.S_inv, r.delta)) / r.sigma_px**2 / len(r.delta) for r in renders]
    locs = [lm for r in renders for lm in r.locations]
    parts = {k: sum(lm.measured[k] for lm in locs) / sum(lm.predicted[k] for lm in locs)
             for k in ("pose", "intrinsics")}
    cands = sorted({(lm.cell, lm.label) for lm in locs})
    per_candidate = {}
    for key in cands:
        mine = [lm for lm in locs if (lm.cell, lm.label) == key]
        per_candidate[f"cell{key[0]} {key[1]}"] = {
            k: float(sum(lm.measured[k] for lm in mine) / sum(lm.predicted[k] for lm in mine))
            for k in ("pose", "intrinsics")}
    predicted = [float(np.mean([np.sqrt(sum(lm.predicted.values())) for lm in locs if (lm.cell, lm.label) == k]))
                 for k in cands]
    measured = [float(np.mean([lm.overall_mm for lm in locs if (lm.cell, lm.label) == k])) for k in cands]
    rng = np.random.default_rng(seed)
    sims: dict[tuple[int, str], list[tuple[Any, Any]]] = {}
    for r in renders:
        L = np.linalg.cholesky(r.S_inv)
        common = L @ rng.standard_normal((len(r.delta), draws))
        for lm in r.locations:
            apart = L @ rng.standard_normal((len(r.delta), draws))
            sims.setdefault((lm.cell, lm.label), []).append((_overall_draws(r, lm, common, rng),
                                                             _overall_draws(r, lm, apart, rng)))
    expect = [float(np.mean([j.mean() for j, _ in sims[k]])) for k in cands]
    bounds = {}
    for name, which in (("joint", 0), ("independent", 1)):
        rho = [spearmanr(expect, [np.mean([s[which][d] for s in sims[k]]) for k in cands]).statistic
               for d in range(draws)]
        bounds[name] = [float(v) for v in np.percentile(rho, [10, 50, 90])]
    return {"renders": len(renders), "candidates": len(cands), "locations": len(locs),
            "intrinsics": {"z_rms_fx_fy_cx_cy": [float(v) for v in np.sqrt((z**2).mean(axis=0))],
                           "chi2_per_parameter_mean": float(np.mean(chi2))},
            "parts_measured_over_predicted": parts, "per_candidate": per_candidate,
            "rho": {"this_model_vs_measured_means": float(spearmanr(predicted, measured).statistic),
                    "exact_prediction_p10_p50_p90": bounds}}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("kept", type=Path, help="the --keep DIR of a `bench.planner_calibration` run")
    parser.add_argument("--held-out", action="store_true", help="the kept sessions are of HELD_OUT's cells")
    parser.add_argument("--draws", type=int, default=400, help="Monte Carlo draws of the exact-prediction bound")
    parser.add_argument("--per-view", action="store_true", help="σ of each view its own residual σ (not pooled)")
    parser.add_argument("--weighted", action="store_true",
                        help="the intrinsics' covariance of a solve weighing views by 1/σ_v² (the old shaped form)")
    args = parser.parse_args(argv)
    cells = HELD_OUT if args.held_out else CELLS
    load = [os.getloadavg()[0]]
    renders = []
    for d in sorted(args.kept.glob("cell*-s*")):
        index, seed = int(d.name[4:d.name.index("-")]), int(d.name.split("-s")[1])
        renders.append(render_model(args.kept, cells, index, seed, args.per_view, args.weighted))
    load.append(os.getloadavg()[0])
    print(json.dumps({**summarise(renders, args.draws), "cells": "held-out" if args.held_out else "tuning",
                      "sigma": "per view" if args.per_view else "pooled",
                      "intrinsics_covariance": "weighted" if args.weighted else "unweighted (the import's)",
                      "load_1min": [min(load), max(load)]}, indent=2))


if __name__ == "__main__":
    main()
