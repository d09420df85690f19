"""A plan as a Rerun recording: the candidates as points coloured by predicted error, in the plan's world.

The world is the cell's (the simulator's world frame) or the session's (its tracker frame when it is
registered, as in the session's own scene), mm. Colour: green (least predicted overall error) to red
(most); unusable candidates grey; the best candidate larger and labelled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

from vantage_viewer.recording import APPLICATION_ID, recording_id


def _colours(errors: list[float | None]) -> np.ndarray:
    values = np.array([np.nan if e is None else e for e in errors], dtype=np.float64)
    out = np.tile(np.array([150, 150, 150], dtype=np.uint8), (len(values), 1))
    ok = np.isfinite(values)
    if ok.any():
        lo, hi = np.nanmin(values), np.nanmax(values)
        t = (values[ok] - lo) / (hi - lo) if hi > lo else np.zeros(ok.sum())
        out[ok] = np.column_stack([255 * t, 200 * (1 - t) + 55, np.full_like(t, 60)]).astype(np.uint8)
    return out


def log_plan(rec: rr.RecordingStream, plan: dict[str, Any]) -> None:
    """Log the candidates (world/plan/candidates) and the best one (world/plan/best) to `rec`."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    cands = plan["candidates"]
    positions = np.array([c["position_mm"] for c in cands], dtype=np.float64)
    errors = [c["predicted_overall_mm"] for c in cands]
    labels = [f"{c['predicted_overall_mm']:.3f} mm" if c["usable"] else "unusable: " + c["reasons"][0]
              for c in cands]
    rec.log("world/plan/candidates", rr.Points3D(positions, colors=_colours(errors), radii=8.0, labels=labels,
                                                 show_labels=False), static=True)
    if plan.get("best"):
        best = plan["best"]
        rec.log("world/plan/best", rr.Points3D([best["position_mm"]], colors=[[46, 125, 50]], radii=20.0,
                                               labels=[f"best: {best['predicted_overall_mm']:.3f} mm"]), static=True)


def plan_recording_bytes(plan: dict[str, Any]) -> bytes:
    """The .rrd of a plan; a session's plan shares the session recording's id, so opening both files
    (`rerun session.rrd plan.rrd`) shows the candidates in the session's own scene."""
    session_id = plan.get("session_id")
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id(session_id) if session_id else "vantage-plan")
    memory = rec.memory_recording()
    log_plan(rec, plan)
    rec.flush()
    return memory.drain_as_bytes()


def save_plan(plan: dict[str, Any], path: Path) -> None:
    """Write the plan's recording to `path` (.rrd)."""
    Path(path).write_bytes(plan_recording_bytes(plan))
