"""Benchmark 17: the re-solve after excluding one view against the import of the same session
(`python -m bench.run --only 17`, or `python -m bench.resolve [--repeats N] [--bursts K]` on its own).

The session is the demo's scene (`vantage demo`: 6 locations × 8 stops on a pick-and-place path, tracker and
robot, shared intrinsics, resampled σ), rendered once. Each round imports it into a fresh migrated data dir
(`start_import` + `run_import`, 1 detection worker: timed), then runs the re-solve job of excluding one view
at LOC2 (`start_resolve` + `run_resolve`, the job the page starts: timed), then its undo (timed, reported
beside). The figure is the median over rounds of re-solve / import of the same round (the two back to back,
so the machine's load is nearly the same for both), with its min…max and the 1-minute load. Both jobs run with
one BLAS thread, as the job runner runs them (`vantage.jobs.blas`).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from bench.common import summary

TARGET = 0.15


def demo_scene(root: Path, bursts: int = 0, quick: bool = False) -> Path:
    """The zip of the demo's scene (seed 4, as `vantage demo`) under `root`, rendered once; `bursts` frames per
    stop (0: none, as the demo). `quick`: 2 locations × 4 stops of 640×480 px (`bench.run --quick`)."""
    from vantage.core.simulate import Scenario, simulate_session, with_overrides

    folder = root / f"resolve-demo-b{bursts}{'-quick' if quick else ''}"
    zip_path = folder.with_name(folder.name + ".zip")
    if not zip_path.exists():
        shutil.rmtree(folder, ignore_errors=True)
        small = {"locations": 2, "stops": 4, "image_size": (640, 480)} if quick else {}
        scenario = with_overrides(Scenario(), path="pickplace", robot=True, burst=bursts or None, **small)
        simulate_session(scenario, folder, 4, zip_output=True)
    return zip_path


def one_round(root: Path, zip_path: Path, label: str = "LOC2", stop: str = "02", workers: int = 1) -> dict[str, Any]:
    """Wall seconds of the import, of the re-solve excluding `stop` at `label`, and of its undo, in one fresh
    data dir (removed after; `workers`: VANTAGE_WORKERS of both jobs), with the re-solve job's progress steps."""
    from bench.fixtures import data_dir
    from vantage.jobs.blas import one_blas_thread
    from vantage.services import importer, resolve
    from vantage.store.db import make_engine, make_session_factory

    settings = data_dir(root, "resolve", workers)
    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    upload = importer.new_upload_path(settings)
    shutil.copyfile(zip_path, upload)
    steps: list[str] = []
    try:
        t0 = time.perf_counter()
        with factory() as db, db.begin():
            ticket = importer.start_import(db, settings, upload)
        with one_blas_thread():  # as the job runner runs every job
            importer.run_import(factory, settings, ticket, lambda *a, **k: None)
        t_import = time.perf_counter() - t0
        _mark_done(factory, ticket.job_id)

        def resolved(exclude: list[str]) -> float:
            t = time.perf_counter()
            with factory() as db, db.begin():
                job = resolve.start_resolve(db, ticket.session_id, label, exclude)
            with one_blas_thread():
                resolve.run_resolve(factory, settings, job.job_id, lambda f, step: steps.append(step))
            return time.perf_counter() - t

        t_exclude = resolved([stop])
        t_undo = resolved([])
        return {"import_s": t_import, "resolve_s": t_exclude, "undo_s": t_undo, "steps": steps}
    finally:
        engine.dispose()
        shutil.rmtree(settings.data_dir, ignore_errors=True)


def _mark_done(factory: Any, job_id: str) -> None:
    """Mark the import job done, as the server's job runner does after `run_import` (untimed)."""
    from vantage.store.models import Job, JobStatus

    with factory() as db, db.begin():
        job = db.get(Job, job_id)
        job.status, job.progress, job.step = JobStatus.DONE, 1.0, "done"


def measure(root: Path, repeats: int, bursts: int = 0, quick: bool = False, workers: int = 1) -> dict[str, Any]:
    """`repeats` rounds (after one untimed warm-up round, not with `quick`) of `one_round` on the demo scene with
    `workers` workers: the ratios, the seconds and the 1-minute load at each round."""
    zip_path = demo_scene(root, bursts, quick)
    if not quick:
        one_round(root, zip_path, workers=workers)  # warm-up: page cache, lazy imports
    rounds, loads = [], []
    for _ in range(repeats):
        rounds.append(one_round(root, zip_path, workers=workers))
        loads.append(os.getloadavg()[0])
    ratios = [r["resolve_s"] / r["import_s"] for r in rounds]
    return {"ratios": ratios, "undo_ratios": [r["undo_s"] / r["import_s"] for r in rounds],
            "import_s": summary([r["import_s"] for r in rounds]),
            "resolve_s": summary([r["resolve_s"] for r in rounds]),
            "undo_s": summary([r["undo_s"] for r in rounds]), "load_1min": summary(loads),
            "steps": rounds[-1]["steps"]}


def bench_resolve(ctx: Any) -> dict[str, Any]:
    """Row 17 of `bench.run`."""
    from bench.common import result

    repeats = 1 if ctx.quick else 9  # the ratio's rounds spread ± 20 %: the median of nine
    m = measure(ctx.root, repeats, quick=ctx.quick)
    st = summary(m["ratios"])
    return result(17, "re-solve after excluding one view, demo session (6 × 8 images, shared intrinsics, robot)",
                  st["median"], "× its import", f"<= {TARGET}",
                  f"the import of the same session in the same round, median {m['import_s']['median']:.2f} s",
                  repeats, st, undo_over_import=summary(m["undo_ratios"]), resolve_s=m["resolve_s"],
                  undo_s=m["undo_s"], import_s=m["import_s"], load_1min=m["load_1min"], steps=m["steps"])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.resolve", description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--bursts", type=int, default=0, help="burst frames per stop (0: none, as the demo)")
    parser.add_argument("--workers", type=int, default=1, help="VANTAGE_WORKERS of the import and the re-solve "
                        "(row 17: 1)")
    args = parser.parse_args(argv)
    root = Path(__file__).resolve().parent / "out"
    root.mkdir(parents=True, exist_ok=True)
    m = measure(root, args.repeats, args.bursts, workers=args.workers)
    st = summary(m["ratios"])
    print(json.dumps({"ratio_resolve_over_import": st, "target": f"<= {TARGET}", "meets": st["median"] <= TARGET,
                      **{k: v for k, v in m.items() if k != "ratios"}}, indent=1, ensure_ascii=False))


if __name__ == "__main__":
    main()
