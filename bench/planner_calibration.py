"""The planner's prediction against renders of cells it was not tuned to (bench/README.md, row 21):
`python -m bench.planner_calibration [--cells N] [--seeds K] [--held-out]`.

Each cell is the default scenario with the camera, the rail and the stops changed (image size and lens,
rail start, length and number of locations, aim point, stop count and path). Per cell and seed the
simulator renders the session (small images, few stops), the service imports it (`start_import` +
`run_import`, the import's default analysis: intrinsics `shared`) and the planner plans from the stored
session (`services.plan.plan_session`: its calibration, stops and residual σ, in the session's own
intrinsics mode). Each location is a candidate: its predicted overall detection error (mm, with its
10–90 % band) against the measured one the import stored.

Printed: the mean and median of measured/predicted over every location of every cell, the fraction of
measured values inside their own band, Spearman's ρ over all the locations, and ρ over the pairs of
locations whose predictions differ by more than the band (the pairs a single measurement can rank:
the fraction of such pairs ranked the same way, as a concordance, and ρ on a greedy subset whose
consecutive predictions differ by more than the lower one's band). Each session is planned twice, with
one pooled σ ("pooled") and with σ per view shaped by its own residuals ("shaped", `core.corner_noise`),
and the figures are printed per model. `view_fit`: how each posed view's residual σ (px) depends on what
the planner knows before mounting (square px, obliquity, distance), per session demeaned, with R².
`--held-out`: the cells of `HELD_OUT` instead, never used while choosing the model. `--keep DIR` keeps
each imported session (DIR/cell{c}-s{seed}); `--replan` (with `--keep`) renders nothing and plans the kept
sessions again with the planner as it is now, so a change of the model is judged on the same imports.
`means_rho_all_p10_p50_p90`: ρ over the candidates' means with the renders resampled (`bootstrap`) and with
each measurement drawn from its own predicted spread (`if_exact`: what an exact prediction would reach with
these candidates and seeds). `bench.planner_truth DIR` takes the kept imports against the simulator's truth
(the intrinsics' error against its predicted covariance, the error split into its pose and shared-intrinsics
parts, and the exact-prediction bound with the intrinsics error common to a render's locations). Not a timed
benchmark: figures of accuracy, written with the machine's load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Cells the planner was not tuned to: overrides of the default scenario (fields of `vantage simulate
#: --scenario`, lengths mm). Small images and few stops keep a render + import to seconds.
CELLS: list[dict[str, Any]] = [
    {"camera": {"width_px": 960, "height_px": 720, "pixel_size_um": 6.45},
     "path": {"stops": 6}, "rail": {"locations": 5}},
    {"camera": {"width_px": 960, "height_px": 720, "pixel_size_um": 6.45, "lens_mm": 6.5},
     "path": {"stops": 6, "kind": "pickplace"}, "rail": {"locations": 5, "length_mm": 1000.0}},
    {"camera": {"width_px": 1024, "height_px": 768, "pixel_size_um": 6.05, "lens_mm": 10.0},
     "path": {"stops": 7}, "rail": {"locations": 4, "start_mm": [-700.0, -1200.0, 450.0], "length_mm": 1200.0}},
    {"camera": {"width_px": 960, "height_px": 720, "pixel_size_um": 6.45, "dist": [-0.2, 0.1, 0.0, 0.0, 0.0]},
     "path": {"stops": 5, "kind": "pickplace"}, "rail": {"locations": 6, "aim_point_mm": [50.0, 0.0, -40.0]}},
    {"camera": {"width_px": 960, "height_px": 720, "pixel_size_um": 6.45, "lens_mm": 11.0},
     "path": {"stops": 6}, "rail": {"locations": 5, "start_mm": [-900.0, -1300.0, 300.0], "length_mm": 1400.0}},
]

#: Held-out cells (`--held-out`), never looked at while choosing the corner-noise model
#: (`vantage.core.corner_noise`): candidates that differ by more than one measurement's band, from rails
#: that are longer (1.5–2.0 m), closer to the path (0.8–1.3 m), or run towards the work area (cell 2: the
#: viewing distance changes along it). Chosen for their geometry only; cells 0 and 1 replaced two that the
#: simulator refused (a rail along the line of sight, a rail too long for the stops' tilt limits).
HELD_OUT: list[dict[str, Any]] = [
    {"camera": {"width_px": 960, "height_px": 720, "pixel_size_um": 6.45},
     "path": {"stops": 6}, "rail": {"locations": 5, "start_mm": [-900.0, -1300.0, 450.0], "length_mm": 1800.0}},
    {"camera": {"width_px": 960, "height_px": 720, "pixel_size_um": 6.45, "lens_mm": 6.5},
     "path": {"stops": 7}, "rail": {"locations": 6, "start_mm": [-1100.0, -1000.0, 380.0], "length_mm": 1500.0}},
    {"camera": {"width_px": 1024, "height_px": 768, "pixel_size_um": 6.05, "lens_mm": 10.0},
     "path": {"stops": 7}, "rail": {"locations": 5, "start_mm": [300.0, -2200.0, 550.0],
                                    "direction": [-0.2, 1.0, 0.0], "length_mm": 1250.0}},
    {"camera": {"width_px": 960, "height_px": 720, "pixel_size_um": 6.45, "lens_mm": 6.5},
     "path": {"stops": 7}, "rail": {"locations": 5, "start_mm": [-1000.0, -800.0, 350.0], "length_mm": 2000.0}},
]


@dataclass(frozen=True)
class Row:
    """One location of one cell and seed: predicted overall (mm) with its 10–90 % band, measured (mm);
    `model`: the corner noise the prediction assumed ("pooled": one σ; "shaped": `corner_noise`)."""

    cell: int
    seed: int
    label: str
    predicted_mm: float
    p10_mm: float
    p90_mm: float
    measured_mm: float
    model: str = "pooled"


def _scenario(overrides: dict[str, Any]) -> Any:
    from vantage.core.simulate import Scenario
    from vantage.core.simulate.scenario import scenario_from_dict

    d = Scenario().to_dict()
    for key, block in overrides.items():
        d[key] = {**d[key], **block}
    d["rail"]["d_mm"] = None
    return scenario_from_dict(d)


@dataclass(frozen=True)
class ViewRow:
    """One posed view of one location: its residual σ (px per axis, `corner_noise.view_rms_px`), seen corners,
    and what the planner knows of it before mounting (`corner_noise.view_geometry`: square px at the board
    centre, obliquity degrees, distance mm of the board centre)."""

    cell: int
    seed: int
    label: str
    rms_px: float
    corners: int
    square_px: float
    obliquity_deg: float
    distance_mm: float


def _view_rows(session: Any, index: int, seed: int) -> list[ViewRow]:
    from vantage.core.corner_noise import view_geometry, view_rms_px
    from vantage.store.results import location_result

    board = session.board_spec
    centre = np.array([(board.cols - 1) * board.square_mm / 2, (board.rows - 1) * board.square_mm / 2, 0.0])
    out = []
    for loc in session.locations:
        if loc.calibration is None:
            continue
        for v in location_result(loc).used_views():
            if v.residuals_px is None or not v.residuals_px.size:
                continue
            T = v.cam_from_board
            square, oblique = view_geometry(T[:3, :3], T[:3, 3], loc.calibration.fx, board.square_mm, centre)
            rms, n = view_rms_px(v.residuals_px)
            out.append(ViewRow(index, seed, loc.label, rms, n, float(square), float(oblique),
                               float(np.linalg.norm(T[:3, :3] @ centre + T[:3, 3]))))
    return out


def view_fit(views: list[ViewRow]) -> dict[str, Any]:
    """Step 1 of the corner-noise question: ordinary least squares of log(view σ) on each property alone
    and on log square + log sec θ together, with R², per cell demeaned (each cell and seed has its own
    pooled σ, so only the spread within a session says how σ depends on the view)."""
    keys = sorted({(v.cell, v.seed) for v in views})
    y = np.log([v.rms_px for v in views])
    group = np.array([keys.index((v.cell, v.seed)) for v in views])
    feats = {"log_square_px": np.log([v.square_px for v in views]),
             "log_sec_obliquity": -np.log(np.cos(np.radians([v.obliquity_deg for v in views]))),
             "log_distance_mm": np.log([v.distance_mm for v in views])}

    def demean(a: Any) -> Any:
        a = np.asarray(a, dtype=np.float64).copy()
        for g in range(len(keys)):
            a[group == g] -= a[group == g].mean()
        return a

    yd = demean(y)
    out: dict[str, Any] = {"views": len(views), "sessions": len(keys), "sd_log_sigma_within": float(yd.std())}
    for combo in (["log_square_px"], ["log_sec_obliquity"], ["log_distance_mm"],
                  ["log_square_px", "log_sec_obliquity"]):
        X = np.column_stack([demean(feats[k]) for k in combo])
        coef, *_ = np.linalg.lstsq(X, yd, rcond=None)
        resid = yd - X @ coef
        dof = max(len(yd) - len(keys) - len(combo), 1)
        cov = np.linalg.inv(X.T @ X) * float(resid @ resid) / dof
        out[" + ".join(combo)] = {"coef": [float(c) for c in coef], "se": [float(e) for e in np.sqrt(np.diag(cov))],
                                  "r2": 1.0 - float(resid @ resid) / float(yd @ yd)}
    return out


def _plan_rows(factory: Any, session_id: int, index: int, seed: int
               ) -> tuple[list[Row], dict[str, Any], list[ViewRow]]:
    """Plan stored session `session_id` (cell `index`, `seed`) once with each corner-noise model: its
    locations' rows (both models), the shaped plan's assumptions and its posed views (`ViewRow`)."""
    from vantage.services.plan import plan_session
    from vantage.services.sessions import get_session

    with factory() as db:
        outs = {m: plan_session(db, session_id, noise_shape=m == "shaped") for m in ("pooled", "shaped")}
        views = _view_rows(get_session(db, session_id), index, seed)
    rows = [Row(index, seed, r["label"], r["predicted_overall_mm"], r["predicted_overall_p10_mm"],
                r["predicted_overall_p90_mm"], r["measured_overall_mm"], m)
            for m, out in outs.items() for r in out["own_locations"]["rows"]
            if r["predicted_overall_mm"] is not None and r["measured_overall_mm"] is not None]
    return rows, outs["shaped"]["assumptions"], views


def run_cell(root: Path, cells: list[dict[str, Any]], index: int, seed: int, keep: Path | None = None
             ) -> tuple[list[Row], dict[str, Any], list[ViewRow]]:
    """Render, import and plan cell `cells[index]` with `seed` (`_plan_rows`). `keep`: the imported data dir
    is moved to `keep/cell{index}-s{seed}` (for `replan`) instead of deleted."""
    from bench.fixtures import data_dir
    from vantage.core.simulate import simulate_session
    from vantage.services import importer
    from vantage.store.db import make_engine, make_session_factory

    folder = root / f"cell{index}-s{seed}"
    gt = simulate_session(_scenario(cells[index]), folder, seed, zip_output=True, workers=1)
    assert gt.zip_path is not None
    settings = data_dir(root, f"cell{index}", workers=1)
    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    try:
        upload = importer.new_upload_path(settings)
        shutil.copyfile(gt.zip_path, upload)
        with factory() as db, db.begin():
            ticket = importer.start_import(db, settings, upload)
        importer.run_import(factory, settings, ticket, lambda *a, **k: None)
        out = _plan_rows(factory, ticket.session_id, index, seed)
    finally:
        engine.dispose()
        if keep is not None and settings.data_dir.exists():
            keep.mkdir(parents=True, exist_ok=True)
            shutil.rmtree(keep / folder.name, ignore_errors=True)
            shutil.move(str(settings.data_dir), keep / folder.name)
        shutil.rmtree(settings.data_dir, ignore_errors=True)
        shutil.rmtree(folder, ignore_errors=True)
        gt.zip_path.unlink(missing_ok=True)
    return out


def replan(kept: Path, index: int, seed: int) -> tuple[list[Row], dict[str, Any], list[ViewRow]]:
    """`_plan_rows` of the session imported earlier into `kept/cell{index}-s{seed}` (`run_cell(keep=…)`),
    with the planner as it is now: a change of the model judged on the same renders and imports."""
    from sqlalchemy import select

    from vantage.settings import Settings
    from vantage.store.db import make_engine, make_session_factory
    from vantage.store.models import Session as SessionRow

    settings = Settings(data_dir=kept / f"cell{index}-s{seed}", workers=1)
    engine = make_engine(settings.resolved_database_url)
    try:
        factory = make_session_factory(engine)
        with factory() as db:
            session_id = db.scalars(select(SessionRow.id)).one()
        return _plan_rows(factory, session_id, index, seed)
    finally:
        engine.dispose()


def truth_rows(kept: Path, cells: list[dict[str, Any]], index: int, seed: int) -> list[Row]:
    """Against the simulator's truth, for the session kept in `kept/cell{index}-s{seed}`: per location, the
    planner's known-intrinsics prediction (σ per view) against the overall error (mm) the import's own
    registration leaves when every view is posed again (solvePnP) from its detected corners with the TRUE
    intrinsics (model "true_intrinsics"), and the shared prediction against the import's measurement (model
    "import"): what of the error is the poses' and what the shared intrinsics'."""
    import cv2
    from sqlalchemy import select

    from vantage.core.plan_session import plan_measured
    from vantage.core.registration import register
    from vantage.core.simulate.scene import build_scene
    from vantage.services import plan as plan_service
    from vantage.services.analysis import board_from_spec
    from vantage.services.sessions import get_session
    from vantage.settings import Settings
    from vantage.store.db import make_engine, make_session_factory
    from vantage.store.models import Session as SessionRow
    from vantage.store.results import camera_model, location_result

    scene = build_scene(_scenario(cells[index]), seed)
    K, dist = scene.model.K, np.asarray(scene.model.dist, dtype=np.float64)
    settings = Settings(data_dir=kept / f"cell{index}-s{seed}", workers=1)
    engine = make_engine(settings.resolved_database_url)
    out: list[Row] = []
    try:
        with make_session_factory(engine)() as db:
            session = get_session(db, db.scalars(select(SessionRow.id)).one())
            located = [loc for loc in session.locations if loc.calibration is not None and loc.views]
            ref = next((loc for loc in located if loc.is_reference), located[0])
            assert ref.calibration is not None
            b = session.board_spec
            board = board_from_spec(b)
            obj, centre = board.object_points(), board.centre_board()
            measured = [plan_service._measured(loc) for loc in located]
            preds = {mode: {r["label"]: r for r in plan_measured(
                camera_model(ref.calibration), board, measured, dist_model=ref.calibration.dist_model,
                tracker_noise_mm=plan_service.SESSION_TRACKER_NOISE_MM, intrinsics=mode, samples=3,
            )["own_locations"]["rows"]} for mode in ("known", "shared")}
            tracker = {r.stop_id: np.array([r.x_mm, r.y_mm, r.z_mm]) for r in session.tracker_readings}
            for loc in located:
                c, p = [], []
                for v in location_result(loc).used_views():
                    if v.stop not in tracker or v.corners_px is None:
                        continue
                    det = np.asarray(v.corners_px, dtype=np.float64).reshape(-1, 2)
                    ok = np.isfinite(det).all(axis=1)
                    _, rvec, tvec = cv2.solvePnP(obj[ok], det[ok], K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
                    c.append(cv2.Rodrigues(rvec)[0] @ centre + tvec.ravel())
                    p.append(tracker[v.stop])
                known, shared = preds["known"].get(loc.label), preds["shared"].get(loc.label)
                if len(c) < 3 or loc.overall_error_mm is None or known is None or shared is None:
                    continue
                true_mm = register(np.array(c), np.array(p), allow_degenerate=True).overall_mm
                pairs = (("true_intrinsics", known, true_mm), ("import", shared, loc.overall_error_mm))
                for model, pred, meas in pairs:
                    if pred["predicted_overall_mm"] is not None:
                        out.append(Row(index, seed, loc.label, pred["predicted_overall_mm"],
                                       pred["predicted_overall_p10_mm"], pred["predicted_overall_p90_mm"],
                                       float(meas), model))
    finally:
        engine.dispose()
    return out


def separated_concordance(rows: list[Row]) -> tuple[float | None, int]:
    """(fraction of pairs ranked the same by prediction and measurement, number of pairs) over the pairs
    whose predictions differ by more than the lower one's 10–90 % band width (mm)."""
    agree = total = 0
    for i, a in enumerate(rows):
        for b in rows[i + 1:]:
            lo, hi = (a, b) if a.predicted_mm <= b.predicted_mm else (b, a)
            if hi.predicted_mm - lo.predicted_mm > lo.p90_mm - lo.p10_mm:
                total += 1
                agree += hi.measured_mm > lo.measured_mm
    return (agree / total if total else None), total


def separated_subset(rows: list[Row]) -> list[Row]:
    """Rows in order of prediction, each kept only if its prediction exceeds the last kept one's by
    more than that one's band width: candidates that differ by more than the band."""
    kept: list[Row] = []
    for r in sorted(rows, key=lambda r: r.predicted_mm):
        if not kept or r.predicted_mm - kept[-1].predicted_mm > kept[-1].p90_mm - kept[-1].p10_mm:
            kept.append(r)
    return kept


def _candidate_means(rows: list[Row]) -> list[Row]:
    """One row per candidate (cell, location) with the mean over its seeds of prediction and measurement,
    and the band of that mean: the single band's width / √(seeds), centred on the mean prediction (the
    seeds' draws are independent). `seed` holds the number of seeds."""
    out = []
    for key in sorted({(r.cell, r.label) for r in rows}):
        mine = [r for r in rows if (r.cell, r.label) == key]
        pred = float(np.mean([r.predicted_mm for r in mine]))
        half = float(np.mean([r.p90_mm - r.p10_mm for r in mine])) / 2 / math.sqrt(len(mine))
        out.append(Row(key[0], len(mine), key[1], pred, pred - half, pred + half,
                       float(np.mean([r.measured_mm for r in mine]))))
    return out


def _rho_of_means(rows: list[Row]) -> float:
    from scipy.stats import spearmanr

    means = _candidate_means(rows)
    return float(spearmanr([m.predicted_mm for m in means], [m.measured_mm for m in means]).statistic)


def rho_intervals(rows: list[Row], draws: int = 400, seed: int = 0) -> dict[str, list[float]]:
    """10/50/90 % of Spearman ρ over the candidates' means (mm) two ways: `bootstrap`, the (cell, seed) renders
    resampled with replacement within each cell (how far the figure moves with other seeds); `if_exact`, each
    measurement replaced by a draw from its own predicted spread (normal, sd = (p90 − p10) / 2.563) — the ρ an
    exact prediction would reach with these candidates and seeds, the bound the measurement's scatter sets
    (draws independent per location: the shared intrinsics' common error in one render is not in it)."""
    rng = np.random.default_rng(seed)
    by_render: dict[int, dict[int, list[Row]]] = {}
    for r in rows:
        by_render.setdefault(r.cell, {}).setdefault(r.seed, []).append(r)
    boot, exact = [], []
    for _ in range(draws):
        picked: list[Row] = []
        for c, renders in by_render.items():
            keys = list(renders)
            for j, k in enumerate(rng.choice(keys, size=len(keys))):
                picked.extend(Row(c, 1000 * j + k, r.label, r.predicted_mm, r.p10_mm, r.p90_mm, r.measured_mm)
                              for r in renders[int(k)])
        boot.append(_rho_of_means(picked))
        exact.append(_rho_of_means([Row(r.cell, r.seed, r.label, r.predicted_mm, r.p10_mm, r.p90_mm,
                                        float(rng.normal(r.predicted_mm, (r.p90_mm - r.p10_mm) / 2.563)))
                                    for r in rows]))
    q = [10, 50, 90]
    return {"bootstrap": [float(v) for v in np.nanpercentile(boot, q)],
            "if_exact": [float(v) for v in np.nanpercentile(exact, q)]}


def summarise(rows: list[Row]) -> dict[str, Any]:
    """The figures of bench/README.md row 21 (module docstring)."""
    from scipy.stats import spearmanr

    ratio = np.array([r.measured_mm / r.predicted_mm for r in rows])
    inside = np.mean([r.p10_mm <= r.measured_mm <= r.p90_mm for r in rows])
    rho_all = float(spearmanr([r.predicted_mm for r in rows], [r.measured_mm for r in rows]).statistic)
    sub = separated_subset(rows)
    rho_sub = (float(spearmanr([r.predicted_mm for r in sub], [r.measured_mm for r in sub]).statistic)
               if len(sub) >= 3 else None)
    concord, pairs = separated_concordance(rows)
    per_cell = {}
    for c in sorted({r.cell for r in rows}):
        mine = [r for r in rows if r.cell == c]
        per_cell[c] = {"n": len(mine), "ratio_mean": float(np.mean([r.measured_mm / r.predicted_mm for r in mine])),
                       "rho": (float(spearmanr([r.predicted_mm for r in mine], [r.measured_mm for r in mine]).statistic)
                               if len(mine) >= 3 else None)}
    means = _candidate_means(rows)
    sub_means = separated_subset(means)
    concord_means, pairs_means = separated_concordance(means)
    return {"candidates": len(means), "seeds_per_candidate": [min(m.seed for m in means), max(m.seed for m in means)],
            "means_ratio_mean": float(np.mean([m.measured_mm / m.predicted_mm for m in means])),
            "means_rho_all": float(spearmanr([m.predicted_mm for m in means],
                                             [m.measured_mm for m in means]).statistic),
            "means_separated_pairs": pairs_means, "means_separated_concordance": concord_means,
            "means_rho_separated_subset": (float(spearmanr([m.predicted_mm for m in sub_means],
                                                           [m.measured_mm for m in sub_means]).statistic)
                                           if len(sub_means) >= 3 else None),
            "means_separated_subset_n": len(sub_means),
            "means_rho_all_p10_p50_p90": rho_intervals(rows),
            "locations": len(rows), "ratio_mean": float(ratio.mean()), "ratio_median": float(np.median(ratio)),
            "ratio_p10": float(np.percentile(ratio, 10)), "ratio_p90": float(np.percentile(ratio, 90)),
            "inside_band": float(inside), "rho_all": rho_all, "rho_separated_subset": rho_sub,
            "separated_subset_n": len(sub), "separated_pairs": pairs, "separated_concordance": concord,
            "per_cell": per_cell}


def summarise_models(rows: list[Row]) -> dict[str, Any]:
    """`summarise` of each corner-noise model's rows (`Row.model`), keyed by model."""
    return {m: summarise([r for r in rows if r.model == m]) for m in sorted({r.model for r in rows})}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=len(CELLS), help="how many of the cells (from the first)")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per cell (each a different scene draw)")
    parser.add_argument("--first-seed", type=int, default=1, help="the first seed (seeds first … first + K − 1)")
    parser.add_argument("--held-out", action="store_true", help="the held-out cells (HELD_OUT) instead of CELLS")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows and figures here")
    parser.add_argument("--keep", type=Path, default=None,
                        help="keep each imported session's data dir here (cell{c}-s{seed}) for --replan")
    parser.add_argument("--replan", action="store_true",
                        help="no renders: plan again the sessions kept under --keep (those present)")
    parser.add_argument("--truth", action="store_true",
                        help="with --keep: the kept sessions against the simulator's truth (`truth_rows`)")
    parser.add_argument("--summarise", type=Path, nargs="+", default=None,
                        help="only summarise the rows of these --json files (earlier runs, e.g. other seeds)")
    args = parser.parse_args(argv)
    if args.summarise:
        saved = [json.loads(p.read_text()) for p in args.summarise]
        rows = [Row(**r) for d in saved for r in d["rows"]]
        figures = summarise_models(rows)
        views = [ViewRow(**v) for d in saved for v in d.get("views", [])]
        figures["view_fit"] = view_fit(views) if views else None
        figures["load_1min"] = [min(d["figures"]["load_1min"][0] for d in saved),
                                max(d["figures"]["load_1min"][1] for d in saved)]
        print(json.dumps(figures, indent=2))
        return
    from vantage.errors import VantageError

    cells = HELD_OUT if args.held_out else CELLS
    if args.truth:
        if args.keep is None:
            parser.error("--truth needs --keep DIR (the sessions kept by an earlier run)")
        truth = [r for c in range(min(args.cells, len(cells)))
                 for seed in range(args.first_seed, args.first_seed + args.seeds)
                 if (args.keep / f"cell{c}-s{seed}").exists() for r in truth_rows(args.keep, cells, c, seed)]
        print(json.dumps({"figures": summarise_models(truth), "load_1min": os.getloadavg()[0]}, indent=2))
        return
    root = Path(tempfile.mkdtemp(prefix="planner-calibration-"))
    rows: list[Row] = []
    views: list[ViewRow] = []
    modes = set()
    sigmas: list[float] = []
    load = [os.getloadavg()[0]]
    try:
        for c in range(min(args.cells, len(cells))):
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                if args.replan and (args.keep is None or not (args.keep / f"cell{c}-s{seed}").exists()):
                    continue
                try:
                    got, assumptions, got_views = (replan(args.keep, c, seed) if args.replan else
                                                   run_cell(root, cells, c, seed, args.keep))
                except VantageError as exc:  # a cell the import refuses is reported, not counted
                    print(f"cell {c} seed {seed}: skipped: {str(exc)[:200]}", flush=True)
                    continue
                modes.add(assumptions["intrinsics"])
                rows.extend(got)
                views.extend(got_views)
                load.append(os.getloadavg()[0])
                sigmas.append(assumptions["corner_noise_px"])
                head = f"cell {c} seed {seed} (σ {assumptions['corner_noise_px']:.4f} px from the residuals): "
                print(head + ", ".join(
                    f"{r.model[0]} {r.label} {r.measured_mm:.4f}/{r.predicted_mm:.4f} [{r.p10_mm:.4f}–{r.p90_mm:.4f}]"
                    for r in got) + f"; shape {assumptions.get('corner_noise_shape')}", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    figures = summarise_models(rows)
    figures["cells"] = "held-out" if args.held_out else "tuning"
    figures["intrinsics_modes"] = sorted(modes)
    figures["load_1min"] = [min(load), max(load)]
    figures["sigma_px_range"] = [min(sigmas), max(sigmas)] if sigmas else None
    figures["view_fit"] = view_fit(views) if views else None
    print(json.dumps(figures, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps({"figures": figures, "rows": [r.__dict__ for r in rows],
                                         "views": [v.__dict__ for v in views]}, indent=2))


if __name__ == "__main__":
    main()
