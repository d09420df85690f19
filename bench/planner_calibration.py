"""The planner's prediction against renders of cells it was not tuned to (bench/README.md, row 21):
`python -m bench.planner_calibration [--cells N] [--seeds K]`.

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
consecutive predictions differ by more than the lower one's band). Not a timed benchmark: figures of
accuracy, written with the machine's load.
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


@dataclass(frozen=True)
class Row:
    """One location of one cell and seed: predicted overall (mm) with its 10–90 % band, measured (mm)."""

    cell: int
    seed: int
    label: str
    predicted_mm: float
    p10_mm: float
    p90_mm: float
    measured_mm: float


def _scenario(overrides: dict[str, Any]) -> Any:
    from vantage.core.simulate import Scenario
    from vantage.core.simulate.scenario import scenario_from_dict

    d = Scenario().to_dict()
    for key, block in overrides.items():
        d[key] = {**d[key], **block}
    d["rail"]["d_mm"] = None
    return scenario_from_dict(d)


def run_cell(root: Path, index: int, seed: int) -> tuple[list[Row], dict[str, Any]]:
    """Render, import and plan cell `index` with `seed`; its locations' rows and the plan's assumptions."""
    from bench.fixtures import data_dir
    from vantage.core.simulate import simulate_session
    from vantage.services import importer
    from vantage.services.plan import plan_session
    from vantage.store.db import make_engine, make_session_factory

    folder = root / f"cell{index}-s{seed}"
    gt = simulate_session(_scenario(CELLS[index]), folder, seed, zip_output=True, workers=1)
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
        with factory() as db:
            out = plan_session(db, ticket.session_id)
    finally:
        engine.dispose()
        shutil.rmtree(settings.data_dir, ignore_errors=True)
        shutil.rmtree(folder, ignore_errors=True)
        gt.zip_path.unlink(missing_ok=True)
    rows = [Row(index, seed, r["label"], r["predicted_overall_mm"], r["predicted_overall_p10_mm"],
                r["predicted_overall_p90_mm"], r["measured_overall_mm"]) for r in out["own_locations"]["rows"]
            if r["predicted_overall_mm"] is not None and r["measured_overall_mm"] is not None]
    return rows, out["assumptions"]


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
            "locations": len(rows), "ratio_mean": float(ratio.mean()), "ratio_median": float(np.median(ratio)),
            "ratio_p10": float(np.percentile(ratio, 10)), "ratio_p90": float(np.percentile(ratio, 90)),
            "inside_band": float(inside), "rho_all": rho_all, "rho_separated_subset": rho_sub,
            "separated_subset_n": len(sub), "separated_pairs": pairs, "separated_concordance": concord,
            "per_cell": per_cell}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=len(CELLS), help="how many of the cells (from the first)")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per cell (each a different scene draw)")
    parser.add_argument("--first-seed", type=int, default=1, help="the first seed (seeds first … first + K − 1)")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows and figures here")
    parser.add_argument("--summarise", type=Path, nargs="+", default=None,
                        help="only summarise the rows of these --json files (earlier runs, e.g. other seeds)")
    args = parser.parse_args(argv)
    if args.summarise:
        saved = [json.loads(p.read_text()) for p in args.summarise]
        rows = [Row(**r) for d in saved for r in d["rows"]]
        figures = summarise(rows)
        figures["load_1min"] = [min(d["figures"]["load_1min"][0] for d in saved),
                                max(d["figures"]["load_1min"][1] for d in saved)]
        print(json.dumps(figures, indent=2))
        return
    from vantage.errors import VantageError

    root = Path(tempfile.mkdtemp(prefix="planner-calibration-"))
    rows: list[Row] = []
    modes = set()
    sigmas: list[float] = []
    load = [os.getloadavg()[0]]
    try:
        for c in range(min(args.cells, len(CELLS))):
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                try:
                    got, assumptions = run_cell(root, c, seed)
                except VantageError as exc:  # a cell the import refuses is reported, not counted
                    print(f"cell {c} seed {seed}: skipped: {str(exc)[:200]}", flush=True)
                    continue
                modes.add(assumptions["intrinsics"])
                rows.extend(got)
                load.append(os.getloadavg()[0])
                sigmas.append(assumptions["corner_noise_px"])
                head = f"cell {c} seed {seed} (σ {assumptions['corner_noise_px']:.4f} px from the residuals): "
                print(head + ", ".join(
                    f"{r.label} {r.measured_mm:.4f}/{r.predicted_mm:.4f} [{r.p10_mm:.4f}–{r.p90_mm:.4f}]" for r in got),
                    flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    figures = summarise(rows)
    figures["intrinsics_modes"] = sorted(modes)
    figures["load_1min"] = [min(load), max(load)]
    figures["sigma_px_range"] = [min(sigmas), max(sigmas)] if sigmas else None
    print(json.dumps(figures, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps({"figures": figures, "rows": [r.__dict__ for r in rows]}, indent=2))


if __name__ == "__main__":
    main()
