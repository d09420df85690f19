"""The layout sent with every recording: the 3D world (plus camera- and pattern-centric tabs, as MATLAB's
showExtrinsics offers), the selected camera's image and undistorted image, and the per-view error charts."""

from __future__ import annotations

import rerun.blueprint as rrb

from vantage.errors import InvalidInputError
from vantage_viewer.boards import TIMELINE
from vantage_viewer.geometry import Placement
from vantage_viewer.handeye import ROBOT_ROOT, eye_in_hand_locations
from vantage_viewer.reader import SessionData
from vantage_viewer.scene import LABELLED_MAX, filter_path, location_path


def selected_location(session: SessionData, placement: Placement, label: str | None = None) -> str | None:
    """The location whose camera the layout shows: `label`, else the reference, else the first placed one."""
    labels = [loc.label for loc in session.locations]
    if label is not None:
        if label not in labels:
            raise InvalidInputError(f"session {session.id} has no location {label!r} (it has {', '.join(labels)})")
        return label
    ref = [loc.label for loc in session.locations if loc.is_reference and loc.camera is not None]
    placed = [lb for lb in labels if lb in placement.world_from_cam]
    first = ref or placed or labels
    return first[0] if first else None


def _filter_views(session: SessionData, label: str) -> list[rrb.View]:
    """Raw and filtered image of the location's filter comparison, when it has one."""
    loc = next((loc for loc in session.locations if loc.label == label), None)
    if loc is None or loc.best_filter is None or not loc.filter_frames:
        return []
    root = "/" + filter_path(label)
    return [rrb.Spatial2DView(name=f"{label}: raw frame (stop {loc.filter_stop})", origin=f"{root}/raw"),
            rrb.Spatial2DView(name=f"{label}: {loc.best_filter['filter']}", origin=f"{root}/filtered")]


def blueprint(session: SessionData, placement: Placement, selected: str | None = None) -> rrb.Blueprint:
    """Tabs of 3D views on the left; the selected camera's images and the error charts on the right."""
    label = selected_location(session, placement, selected)
    undistorted = [f"- /{location_path(loc.label, placement)}/camera/undistorted/**" for loc in session.locations]
    world_name = "World (tracker frame)" if placement.world == "tracker" else f"World ({placement.world_label} camera)"
    spatial = [rrb.Spatial3DView(name=world_name, origin="/world", contents=["+ /world/**", *undistorted])]
    right: list[rrb.View | rrb.Container] = []
    if label is not None:
        base = "/" + location_path(label, placement)
        root = "/world/**" if base.startswith("/world") else f"{base}/**"
        spatial.append(rrb.Spatial3DView(name=f"Camera-centric ({label})", origin=base,
                                         contents=[f"+ {root}", *undistorted]))
        right.append(rrb.Tabs(
            rrb.Spatial2DView(name=f"{label}: image, detected (green) and reprojected (magenta) corners",
                              origin=f"{base}/camera", contents=["+ $origin/**", "- $origin/undistorted/**"]),
            rrb.Spatial2DView(name=f"{label}: undistorted", origin=f"{base}/camera",
                              contents=["+ $origin/undistorted/**"]),
            *_filter_views(session, label),
        ))
    spatial.append(rrb.Spatial3DView(name="Pattern-centric (board frame)", origin="/pattern"))
    if eye_in_hand_locations(session):  # the camera rides on the flange: the robot's own frame comes first
        spatial.insert(0, rrb.Spatial3DView(name="Robot base frame (eye-in-hand: the camera on the flange)",
                                            origin=f"/{ROBOT_ROOT}"))
    n = len(session.locations)
    # A chart's legend is not scrolled: the charts get the share of the column their legend needs (one line per
    # location), and with many locations the time panel is collapsed to one row (its controls and the slider).
    legend = rrb.PlotLegend(corner=rrb.Corner2D.RightTop, visible=True)
    right.append(rrb.Tabs(rrb.TimeSeriesView(name="Reprojection RMS per view (px)", origin="/metrics/rms_px",
                                             plot_legend=legend),
                          rrb.TimeSeriesView(name="Δy per view (mm)", origin="/metrics/delta_y_mm",
                                             plot_legend=legend)))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Tabs(*spatial, active_tab=0),
            rrb.Vertical(*right, row_shares=chart_shares(n) if label is not None else [1]),
            column_shares=[3, 2],
        ),
        # paused: the viewer opens on the first stop instead of playing through them
        rrb.TimePanel(timeline=TIMELINE, state="expanded" if n <= LABELLED_MAX else "collapsed", play_state="paused"),
        rrb.BlueprintPanel(expanded=False),
        rrb.SelectionPanel(expanded=False),
    )


def chart_shares(n_locations: int) -> list[int]:
    """Row shares of the right column (the selected camera's images, the charts) for `n_locations` legend lines:
    2 : 3 up to six locations, then the charts grow by one share per two locations (12 locations: 2 : 6, three
    quarters of the column)."""
    return [2, max(3, (n_locations + 1) // 2)]
