"""`analysis.adjustment: joint`: the joint adjustment (`vantage.core.joint_adjustment`) as a stage after the
sequential measurement of every location, replacing each location's hand-eye numbers with the joint ones.

The stage is called from one marked hook in the import (`import_run`); it takes the measured locations as the
sequential path left them and returns them with their `handeye` dicts updated: base_from_cam and
flange_from_board (mm), the per-stop board-centre errors recomputed from them, and an `adjustment` block saying
which path produced the numbers ("joint", or "sequential" when the adjustment failed or did not improve), its
RMS and s (px) and σ of base_from_cam (deg, mm) from its covariance. Locations without a hand-eye result, or
whose views lack detected corners, are left as they are. Units: mm, px, deg.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vantage.core import handeye as he_core
from vantage.core.board import Board
from vantage.core.joint_adjustment import Blocks, LocationData, adjust
from vantage.core.projection import intrinsic_vector
from vantage.core.result import LocationResult
from vantage.core.rotation import matrix_from_rvec


def _pose(rvec: Any, tvec: Any) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = matrix_from_rvec(np.asarray(rvec, dtype=np.float64)), np.asarray(tvec, dtype=np.float64)
    return T


def adjust_measured(board: Board, measured: list[tuple[LocationResult, Any, dict[str, Any] | None]],
                    robot: dict[str, np.ndarray], *, shared: bool, skew: bool = False
                    ) -> list[tuple[LocationResult, Any, dict[str, Any] | None]]:
    """`measured` ((result, registration, handeye dict) per location, as `resolve.measure_location` gives them)
    with the hand-eye of every location that has one replaced by the joint adjustment's (module docstring).
    `robot` stop → base_from_flange (4, 4) mm; `shared`: one camera model for every location (the session's
    `analysis.intrinsics` is "shared"), else one per location."""
    P = board.object_points()
    idx, locs, intr0 = [], [], []
    X0 = None
    for i, (result, _, he) in enumerate(measured):
        if not he or "base_from_cam" not in he:
            continue
        views = [v for v in result.used_views() if v.stop in robot and v.corners_px is not None
                 and len(v.corners_px) == len(P)]
        if len(views) < he_core.MIN_STOPS:
            continue
        X0 = np.asarray(he["flange_from_board"], dtype=np.float64) if X0 is None else X0
        m = result.model
        intr0.append(intrinsic_vector(m.fx, m.fy, m.cx, m.cy, m.skew, m.dist))
        idx.append(i)
        locs.append(LocationData(result.label, tuple(v.stop for v in views),
                                 [np.asarray(v.corners_px, dtype=np.float64) for v in views],
                                 [np.arange(len(P))] * len(views),
                                 np.array([_pose(v.rvec, v.tvec_mm) for v in views]),
                                 base_from_flange=np.array([robot[v.stop] for v in views]),
                                 base_from_cam=np.asarray(he["base_from_cam"], dtype=np.float64)))
    if not locs:
        return measured
    joint = adjust(locs, P, intr0[:1] if shared else intr0, result.model.dist_model, shared=shared,
                   blocks=Blocks(skew=skew), flange_from_board0=X0)
    out = list(measured)
    for i, loc, la in zip(idx, locs, joint.locations, strict=True):
        result, registration, he = measured[i]
        assert he is not None and la.base_from_cam is not None and joint.flange_from_board is not None
        new = dict(he)
        if joint.source == "joint":
            F = np.asarray(loc.base_from_flange)
            C = la.cam_from_board
            errors = he_core.centre_errors(la.base_from_cam, joint.flange_from_board, F, C, board.centre_board())
            norms = np.linalg.norm(errors, axis=1)
            new.update(base_from_cam=la.base_from_cam.tolist(), flange_from_board=joint.flange_from_board.tolist(),
                       ex_mm=float(np.mean(np.abs(errors[:, 0]))), ey_mm=float(np.mean(np.abs(errors[:, 1]))),
                       ez_mm=float(np.mean(np.abs(errors[:, 2]))), overall_mm=float(np.mean(norms)),
                       rms_mm=float(np.sqrt(np.mean(norms**2))), max_mm=float(np.max(norms)))
        new["adjustment"] = he_core.json_safe({
            "source": joint.source, "rms_px": joint.rms_px, "sigma_px": joint.sigma_px,
            "shared_intrinsics": shared, "iterations": joint.nfev, "warnings": joint.warnings,
            "base_from_cam_sd": None if la.sd_base_from_cam_rotation_deg is None else {
                "rotation_deg": la.sd_base_from_cam_rotation_deg.tolist(),
                "translation_mm": la.sd_base_from_cam_translation_mm.tolist() if
                la.sd_base_from_cam_translation_mm is not None else None,
                "method": "covariance of the joint adjustment, s²(JᵀJ)⁻¹ with the residuals' own scale"},
            "sequential": {"base_from_cam": he["base_from_cam"], "flange_from_board": he["flange_from_board"],
                           "kept": "the solvers, the leave-one-out errors and their jackknife σ"},
        })
        out[i] = (result, registration, new)
    return out
