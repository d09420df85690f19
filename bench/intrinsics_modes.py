"""The three `analysis.intrinsics` modes on simulated sessions with ground truth:
`python -m bench.intrinsics_modes [--seeds N]` prints, per mode, the error of fx and of the principal
point against the truth, the error of the recommended d0 against the true balanced position, the
recommendation's 95 % interval width and how often it contains the truth (the README's justification of
the default mode; tests/test_uncertainty.py asserts the coverage).

Each seed is a different scene of the default scenario (6 locations × 8 stops along a 1.33 m rail, the
board's tilts drawn per seed) with one corner-noise draw (`bench.corner_sim`); the pipeline is the
service's own (`solve_location`, `intrinsics.apply_mode`, `recommend`). `file` mode uses an intrinsics set
of one more noise draw of every location's views (48 views, as a dedicated intrinsics image set would).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench import corner_sim
from vantage.core import resampling
from vantage.core.calibration import CalibrationOptions
from vantage.core.recommendation import LocationInput, recommend

MODES = ("per_location", "shared", "file")
OPTIONS = CalibrationOptions()


@dataclass(frozen=True)
class ModeResult:
    """One mode on one seed: errors against the truth (px, mm) and the recommendation's interval (mm)."""

    mode: str
    fx_err_px: float  # mean over locations of |fx − truth|
    pp_err_px: float  # mean over locations of ‖(cx, cy) − truth‖
    d0_err_mm: float  # recommended d − true balanced d
    interval_mm: tuple[float, float] | None
    covered: bool
    basis: str | None


def run_seed(seed: int, resample: int = resampling.DEFAULT_GROUPS) -> list[ModeResult]:
    """Every mode on the scene of `seed` (corner noise draw `seed` too)."""
    from vantage.services import analysis
    from vantage.services import intrinsics as intrinsics_svc

    sc = corner_sim.scene(seed)
    truth_d = corner_sim.true_balanced_d(sc) - float(sc.d_mm[0])
    base = []
    for k, label in enumerate(sc.labels):
        views = corner_sim.draw_views(sc, k, seed)
        base.append(analysis.solve_location(label, sc.board, {v.name: v.image_points_px for v in views},
                                            sc.model.image_size, {}, OPTIONS, resample=resample))
    intr_views = [v for k in range(len(sc.labels)) for v in corner_sim.draw_views(sc, k, 10_000 + seed)]
    intr_views = [type(v)(f"{i:03d}", v.image_points_px, v.object_points_mm) for i, v in enumerate(intr_views)]
    out = []
    for mode in MODES:
        file_shared = intrinsics_svc.correspondence_set_model(sc.board, intr_views, sc.model.image_size, OPTIONS,
                                                              resample, "intrinsics/") if mode == "file" else None
        outcomes = intrinsics_svc.apply_mode(mode, sc.board, base, OPTIONS, resample, file_shared)
        inputs = [LocationInput(o.label, float(sc.d_mm[k]), o.delta_y_mean_mm,
                                o.uncertainty.get("delta_y_mean_sigma_mm"), is_reference=k == 0)
                  for k, o in enumerate(outcomes)]
        rec = recommend(inputs)
        assert rec is not None and rec.d_mm is not None
        iv = rec.interval_mm
        out.append(ModeResult(
            mode=mode,
            fx_err_px=float(np.mean([abs(o.model.fx - sc.model.fx) for o in outcomes])),
            pp_err_px=float(np.mean([math.hypot(o.model.cx - sc.model.cx, o.model.cy - sc.model.cy)
                                     for o in outcomes])),
            d0_err_mm=rec.d_mm - truth_d, interval_mm=iv,
            covered=bool(iv is not None and iv[0] <= truth_d <= iv[1]), basis=rec.basis))
    return out


def summarise(results: list[ModeResult]) -> dict[str, dict[str, Any]]:
    """Per mode: mean fx and principal-point errors (px), RMS and max |d0 error| (mm), median interval
    width (mm), coverage (fraction of seeds whose interval contains the truth)."""
    table: dict[str, dict[str, Any]] = {}
    for mode in MODES:
        rs = [r for r in results if r.mode == mode]
        widths = [r.interval_mm[1] - r.interval_mm[0] for r in rs if r.interval_mm is not None]
        table[mode] = {
            "seeds": len(rs), "fx_err_px": float(np.mean([r.fx_err_px for r in rs])),
            "pp_err_px": float(np.mean([r.pp_err_px for r in rs])),
            "d0_rms_err_mm": float(np.sqrt(np.mean([r.d0_err_mm ** 2 for r in rs]))),
            "d0_max_err_mm": float(np.max(np.abs([r.d0_err_mm for r in rs]))),
            "median_interval_mm": float(np.median(widths)) if widths else None,
            "coverage": float(np.mean([r.covered for r in rs])),
        }
    return table


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=20)
    args = p.parse_args(argv)
    results = [r for seed in range(args.seeds) for r in run_seed(seed)]
    print("| mode | seeds | fx error (px) | principal point error (px) | d0 RMS error (mm) | d0 max error (mm) "
          "| median 95 % interval (mm) | interval contains the truth |")
    print("|---|---|---|---|---|---|---|---|")
    for mode, t in summarise(results).items():
        print(f"| {mode} | {t['seeds']} | {t['fx_err_px']:.2f} | {t['pp_err_px']:.2f} | {t['d0_rms_err_mm']:.2f} | "
              f"{t['d0_max_err_mm']:.2f} | {t['median_interval_mm']:.1f} | {100 * t['coverage']:.0f} % |")


if __name__ == "__main__":
    main()
