"""The viewer layout: the formation and the event log beside one tab per figure group.

Sent as the application's *default* blueprint (as ``rr.script_setup`` does): a
layout the user rearranged in the viewer is kept, and "reset blueprint"
brings this one back.
"""

from __future__ import annotations

from collections.abc import Sequence

from auvform_mj.config.scenario import AXES, CHANNELS
from auvform_mj.outputs.rerun.scene import Scene

TIMELINE = "sim_time"
_UNITS = {"x": "m", "y": "m", "psi": "rad"}
_RATE_UNITS = {"x": "m/s", "y": "m/s", "psi": "rad/s"}
_ACC_UNITS = {"x": "m/s²", "y": "m/s²", "psi": "rad/s²"}
_TAU_UNITS = {"surge": "N", "sway": "N", "yaw": "N·m"}


def blueprint(scene: Scene, active_tab: int = 0):
    """The layout: the formation and the event log beside one tab per figure group."""
    import rerun as rr
    import rerun.blueprint as rrb

    # The whole run on every time axis: Rerun's default window follows the cursor
    # and hides the transient the paper's figures are about.
    duration = float(scene.scenario.scenario.duration)
    whole = rrb.TimeAxis(
        view_range=rr.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seconds=0.0), end=rrb.TimeRangeBoundary.absolute(seconds=duration)
        )
    )

    def series(origin: str, name: str, contents: list | None = None):
        return rrb.TimeSeriesView(origin=origin, name=name, contents=contents or "$origin/**", axis_x=whole)

    def per_component(group: str, label: str, units: dict, refs: Sequence[str] = ()):
        views = []
        for c in AXES:
            contents = [f"/plots/{group}/{v}/{c}" for v in scene.names]
            contents += [r.format(c=c) for r in refs]
            views.append(series(f"/plots/{group}", f"{label} {c} ({units[c]})", contents))
        return views

    fig3 = series(
        "/plots/distance",
        "Fig. 3: leader-follower distance (m)",
        ["/plots/distance/**", "/plots/reference/apf_spacing", "/plots/reference/bound_T/distance"],
    )
    x1_refs = ["/plots/reference/settle_tol/**", "/plots/reference/bound_T/x1/{c}"]
    fig8 = rrb.Vertical(*per_component("x1", "x1", _UNITS, x1_refs), name="Fig. 8: x1")
    fig9 = rrb.Vertical(*per_component("x2", "x2", _RATE_UNITS, ["/plots/reference/bound_T/x2/{c}"]), name="Fig. 9: x2")
    fig10 = rrb.Grid(
        *[series(f"/plots/tau/{v}/{ch}", f"{v} tau {ch} ({_TAU_UNITS[ch]})") for v in scene.names for ch in CHANNELS],
        grid_columns=3,
        name="Fig. 10: tau",
    )
    fig11 = rrb.Grid(
        *[series(f"/plots/disturbance/{v}/{c}", f"{v} d {c} ({_ACC_UNITS[c]})") for v in scene.names for c in AXES],
        grid_columns=3,
        name="Figs. 11-12: d_hat vs d",
    )
    sliding = rrb.Vertical(*per_component("s", "S", _RATE_UNITS), name="S (eq. 32)")
    link = (
        [
            rrb.Vertical(
                series("/plots/link/age", "age of the leader information (s)"),
                series("/plots/link/formation_error", "formation error (m)"),
                name="Link",
            )
        ]
        if scene.link
        else []
    )
    clearance = series("/plots/clearance", "hull clearance, surface to surface (m)")  # sim/hulls.py
    docs = rrb.Horizontal(
        rrb.TextDocumentView(origin="/scenario", name="scenario.toml"),
        rrb.TextDocumentView(origin="/summary", name="summary"),
        name="Scenario",
    )
    # Look steeply down on the plane (about 65 deg), so the formation reads like Fig. 2.
    c, h = scene.floor_center, scene.floor_half
    eye = rrb.EyeControls3D(
        position=[c[0], c[1] - 0.7 * h[1], 1.6 * max(h[0], h[1])], look_target=[c[0], c[1], 0.0], eye_up=[0.0, 0.0, 1.0]
    )
    left = rrb.Vertical(
        rrb.Spatial3DView(origin="/world", name="Formation", eye_controls=eye),
        rrb.TextLogView(origin="/log", name="Events"),
        row_shares=[4, 1],
    )
    # Following: a live run shows its newest sample; a saved one opens on its end, plots complete.
    tabs = rrb.Tabs(
        fig3, fig8, fig9, fig10, fig11, sliding, clearance, *link, docs, name="Paper figures", active_tab=active_tab
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, tabs, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"),
    )
