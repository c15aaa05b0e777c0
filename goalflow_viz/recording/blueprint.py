"""The Rerun layout a reviewer gets on opening a scene, built next to the entity paths it names.

```
+-------------------------------------------+------------------------------+
| Tabs: Scene 3D/BEV | Goal: final |        |  camera grid (NAVSIM 3x3)    |
|       Goal: distance | Goal: DAC |        |   L0   F0   R0               |
|       BEV features                        |   L1  BEV   R1               |
|                                           |   L2   B0   R2               |
|  (large 3D view, chase camera)            +------------------------------+
|                                           | Tabs: Summary | Decision |Log|
+-------------------------------------------+------------------------------+
```

Camera views pull in the 3D trajectories, goals and agent boxes, so Rerun projects them through each Pinhole; they
show the output, chosen, shadow and reference (pinned / plan B) trajectories, and the sample batch is one toggle away
(hidden by default: 128 wide samples would cover every tile). A v2.2 recording's failing geometry
(`/world/metrics_v22`: red connectors, TTC boxes, the LK corridor and run) is projected there too, and its HC
signal plots get a tab of their own.
The three score maps are separate entities: the main view shows the final score; the distance and DAC clouds
are hidden there (toggle them in the blueprint panel) and each has its own tab with its colour legend.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun as rr
import rerun.blueprint as rrb

from goalflow_core.data.types import CAMERA_NAMES
from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES
from goalflow_core.model.plan_limits import param_scalars, plot_of
from goalflow_core.model.types import PlanParams
from goalflow_viz.recording import paths

# NAVSIM's plot_cameras_frame arrangement; None is the BEV cell.
CAMERA_GRID: tuple[tuple[str | None, ...], ...] = (
    ("CAM_L0", "CAM_F0", "CAM_R0"),
    ("CAM_L1", None, "CAM_R1"),
    ("CAM_L2", "CAM_B0", "CAM_R2"),
)
# What each camera view projects on top of its image (CAMERA_HIDDEN_OVERLAYS start hidden).
CAMERA_OVERLAYS: tuple[str, ...] = (
    paths.PLAN_SAMPLES, paths.PLAN_CHOSEN, paths.PLAN_SHADOW, paths.PLAN_OUTPUT, f"{paths.PLAN_REFERENCE}/**",
    paths.EGO_HUMAN_FUTURE, paths.AGENT_BOXES, paths.GOAL_SELECTED,
    # v2.2's failing geometry where the camera helps: the red connectors, TTC's boxes and LK's corridor
    paths.V22_TLC_CONNECTOR, paths.V22_TTC_EGO, paths.V22_TTC_AGENT, paths.V22_LK_CORRIDOR, paths.V22_LK_RUN,
    # a what-if scene's removed agents (ghosts) and moved agents' logged boxes: on a logged image they mark the
    # agents the image still shows
    paths.WHATIF_REMOVED, paths.WHATIF_MOVED_FROM, paths.WHATIF_ADDED,
)
CAMERAS_NOT_EDITED_VIEW = "cameras not edited"  # the camera views' name suffix in a what-if recording of a real log
CAMERA_HIDDEN_OVERLAYS: tuple[str, ...] = (paths.PLAN_SAMPLES,)
SCENE_TAB_TITLE = "Scene"
_SCENE_CONTEXT: tuple[str, ...] = (
    f"{paths.MAP}/**", paths.EGO_BOX, paths.AGENT_BOXES, paths.EGO_HUMAN_FUTURE, paths.PLAN_OUTPUT,
    paths.GOAL_SELECTED, paths.GOAL_TOP_K, paths.GOAL_GROUND_TRUTH,
)
_HIDDEN = rrb.EntityBehavior(visible=False)
_TITLES = {"final": "Goal: final score", "distance": "Goal: distance score", "dac": "Goal: DAC score"}


def _main_view(samples_by_outcome: bool) -> rrb.Spatial3DView:
    hidden = {paths.score_map(kind): _HIDDEN for kind in paths.SCORE_MAPS if kind != "final"}
    hidden.update({paths.PLAN_SHADOW_SAMPLES: _HIDDEN, paths.EGO_TRACK_BOX: _HIDDEN})
    if samples_by_outcome:  # the outcome groups cover every sample, coloured; the plain batch is one toggle away
        hidden[paths.PLAN_SAMPLES] = _HIDDEN
    return rrb.Spatial3DView(
        name="Scene 3D / BEV",
        origin=paths.WORLD,
        contents=[f"+ {paths.WORLD}/**", f"- {paths.CAMERAS}/**", f"- {paths.PLAN_DENOISE}"],
        overrides=hidden,
        eye_controls=rrb.EyeControls3D(position=(-22.0, 0.0, 28.0), look_target=(14.0, 0.0, 0.0), eye_up=(0, 0, 1)),
        background=(20, 20, 25),
        line_grid=rrb.LineGrid3D(visible=False),
    )


def _bev_cell() -> rrb.Spatial3DView:
    # Straight down, forward up and the ego's left on the left (eye_up = +x).
    return rrb.Spatial3DView(
        name="BEV",
        origin=paths.WORLD,
        contents=[f"+ {paths.MAP}/**", f"+ {paths.AGENTS}/**", paths.EGO_BOX, paths.LIDAR, paths.score_map("final"),
                  paths.PLAN_SAMPLES, paths.PLAN_OUTPUT, f"{paths.PLAN_REFERENCE}/**", paths.EGO_HUMAN_FUTURE,
                  paths.GOAL_SELECTED, f"{paths.METRICS_V22}/**", f"{paths.WHATIF}/**"],
        eye_controls=rrb.EyeControls3D(position=(12.0, 0.0, 55.0), look_target=(12.0, 0.0, 0.0), eye_up=(1, 0, 0)),
        background=(20, 20, 25),
        line_grid=rrb.LineGrid3D(visible=False),
    )


def _camera_view(name: str, cameras_edited: bool = True) -> rrb.Spatial2DView:
    title = name if cameras_edited else f"{name} · {CAMERAS_NOT_EDITED_VIEW}"
    return rrb.Spatial2DView(name=title, origin=paths.camera(name), contents=["$origin/**", *CAMERA_OVERLAYS],
                             overrides={path: _HIDDEN for path in CAMERA_HIDDEN_OVERLAYS})


def camera_grid(camera_names: Sequence[str] = CAMERA_NAMES, cameras_edited: bool = True) -> rrb.Grid:
    """NAVSIM's 3x3 grid [[L0, F0, R0], [L1, BEV, R1], [L2, B0, R2]]; absent cameras leave an empty text cell.
    `cameras_edited` False (a what-if scene of a real log): each camera view's name says "cameras not edited"."""
    cells: list[rrb.View] = []
    for row in CAMERA_GRID:
        for name in row:
            if name is None:
                cells.append(_bev_cell())
            elif name in camera_names:
                cells.append(_camera_view(name, cameras_edited))
            else:
                cells.append(rrb.TextDocumentView(name=f"{name} (absent)", origin=paths.camera(name)))
    return rrb.Grid(*cells, grid_columns=3, name="Cameras")


def _score_tab(kind: str) -> rrb.Horizontal:
    view = rrb.Spatial3DView(
        name=_TITLES[kind],
        origin=paths.WORLD,
        contents=[*_SCENE_CONTEXT, paths.score_map(kind)],
        eye_controls=rrb.EyeControls3D(position=(12.0, 0.0, 80.0), look_target=(12.0, 0.0, 0.0), eye_up=(1, 0, 0)),
        background=(20, 20, 25),
        line_grid=rrb.LineGrid3D(visible=False),
    )
    legend = rrb.Vertical(
        rrb.Spatial2DView(name=f"{kind} colour bar", origin=paths.legend_bar(kind)),
        rrb.TextDocumentView(name=f"{kind} range", origin=paths.legend_range(kind)),
        row_shares=[1, 1],
    )
    return rrb.Horizontal(view, legend, column_shares=[5, 1], name=_TITLES[kind])


def _bev_features_tab() -> rrb.Horizontal:
    return rrb.Horizontal(
        rrb.TensorView(name="F_bev (C, H, W)", origin=paths.BEV_FEATURE,
                       scalar_mapping=rrb.TensorScalarMapping(colormap="viridis")),
        rrb.Vertical(
            rrb.Spatial2DView(name="F_bev PCA", origin=paths.BEV_PCA),
            rrb.Spatial2DView(name="BEV semantic (predicted)", origin=paths.BEV_SEMANTIC),
            rrb.Spatial2DView(name="LiDAR histogram (model input)", origin=paths.LIDAR_HISTOGRAM),
        ),
        column_shares=[1, 1],
        name="BEV features",
    )


HC_TAB_TITLE = "HC comfort signals"
# The HC plots' frame (geometry.series_plot units): the 1.5 s past to the 4 s plan, three bounds either way.
_HC_BOUNDS = rrb.VisualBounds2D(x_range=(-16.0, 41.0), y_range=(-32.0, 32.0))


def hc_signals_tab() -> rrb.Grid:
    """v2.2: HC's six comfort signals of the output, one plot each (logged past grey, plan red, bounds red, the
    samples out of bounds marked), drawn when HC fails."""
    plots = [rrb.Spatial2DView(name=f"HC: {name}", origin=paths.hc_signal(name), visual_bounds=_HC_BOUNDS)
             for name in COMFORT_CHECK_NAMES]
    return rrb.Grid(*plots, grid_columns=2, name=HC_TAB_TITLE)


def build_blueprint(
    camera_names: Sequence[str] = CAMERA_NAMES, active_tab: int = 0, samples_by_outcome: bool = False,
    metrics_v22: bool = False, cameras_edited: bool = True,
) -> rrb.Blueprint:
    """The default layout: large 3D/BEV + score/BEV tabs on the left; camera grid and summary on the right.

    `active_tab` picks the left tab shown first: 0 scene, 1-3 the final/distance/DAC score maps, 4 BEV features.
    `samples_by_outcome`: the recording has metrics: per-outcome sample groups, shown instead of the plain sample
    batch, and the "why did it fail" line as a tab next to the summary.
    `metrics_v22`: the recording scores NAVSIM v2.2: a last left tab plots HC's comfort signals (the v2.2
    geometry under `/world/metrics_v22` shows in the scene view, the BEV cell and the cameras either way).
    `cameras_edited` False: a what-if scene whose cameras are the logged ones (a real log): the camera views say so.
    """
    left = rrb.Tabs(
        _main_view(samples_by_outcome),
        *(_score_tab(kind) for kind in ("final", "distance", "dac")),
        _bev_features_tab(),
        *([hc_signals_tab()] if metrics_v22 else []),
        active_tab=active_tab,
    )
    right = rrb.Vertical(
        camera_grid(camera_names, cameras_edited),
        rrb.Tabs(
            rrb.TextDocumentView(name="Summary", origin=paths.SUMMARY),
            rrb.TextDocumentView(name="Decision", origin=paths.PLAN_DECISION),
            *([rrb.TextDocumentView(name="Why it failed", origin=paths.METRICS_WHY_FAILED)]
              if samples_by_outcome else []),
            rrb.TextLogView(name="Log", origin=paths.LOG),
        ),
        row_shares=[3, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(left, right, column_shares=[3, 2], name=SCENE_TAB_TITLE),
        rrb.TimePanel(timeline=paths.TIMELINE_FRAME, play_state="paused", state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        collapse_panels=False,
    )


def _series_view(name: str, origin: str, contents: Sequence[str] | None = None) -> rrb.TimeSeriesView:
    # The legend sits top right, away from the oldest re-plans on the left; the newest are where the cursor is.
    return rrb.TimeSeriesView(name=name, origin=origin, contents=list(contents) if contents else "$origin/**",
                              plot_legend=rrb.PlotLegend(corner="RightTop"))


def parameter_plot_groups() -> tuple[tuple[str, tuple[str, ...]], ...]:
    """(plot title, the parameter series it shows) per Re-plans plot, from the table's `plot` column in table
    order; the series no row groups are left to "Other parameters"."""
    groups: dict[str, list[str]] = {}
    for series in param_scalars(PlanParams(goal_override_xy=(0.0, 0.0))):
        title = plot_of(series)
        if title is not None:
            groups.setdefault(title, []).append(series)
    return tuple((title, tuple(names)) for title, names in groups.items())


def parameter_plots() -> rrb.Grid:
    """One plot per `parameter_plot_groups` group, plus "Other" for every parameter series no group names."""
    plot_groups = parameter_plot_groups()
    grouped = [paths.replan_param(name) for _, names in plot_groups for name in names]
    views = [_series_view(title, paths.REPLAN_PARAMS, [paths.replan_param(name) for name in names])
             for title, names in plot_groups]
    views.append(_series_view("Other parameters", paths.REPLAN_PARAMS,
                              [f"+ {paths.REPLAN_PARAMS}/**", *(f"- {path}" for path in grouped)]))
    return rrb.Grid(*views, grid_columns=2, name="Parameters")


def interactive_blueprint(camera_names: Sequence[str] = CAMERA_NAMES, metrics_v22: bool = False,
                          cameras_edited: bool = True) -> rrb.Blueprint:
    """The batch layout as a "Scene" tab plus a "Re-plans" tab (parameter plots by unit and scale, latency, output
    metrics, the re-plan summary). The time panel is on the `replan` timeline and follows the newest re-plan, so
    every view shows the plan just made; clicking or dragging the time cursor stops following and scrubs back
    through what was tried. The scene's streams are stamped at replan 0 (`recording.log_replan`); the per-frame
    agent and ego boxes show on `frame`. `metrics_v22`: the scene opens scored under v2.2 (its HC plots' tab)."""
    base = build_blueprint(camera_names, metrics_v22=metrics_v22, cameras_edited=cameras_edited)
    replans = rrb.Horizontal(
        rrb.Vertical(
            parameter_plots(),
            rrb.Horizontal(
                _series_view("Latency (ms)", paths.REPLAN_LATENCY),
                _series_view("Output metrics", f"{paths.METRICS}/output"),
            ),
            row_shares=[3, 1],
        ),
        rrb.Vertical(
            rrb.TextDocumentView(name="Re-plan", origin=paths.REPLAN_SUMMARY),
            rrb.TextDocumentView(name="Why it failed", origin=paths.METRICS_WHY_FAILED),
            row_shares=[4, 1],
        ),
        column_shares=[3, 2], name="Re-plans",
    )
    return rrb.Blueprint(
        rrb.Tabs(base.root_container, replans, active_tab=0),
        rrb.TimePanel(timeline=paths.TIMELINE_REPLAN, play_state="following"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        collapse_panels=False,
    )


def send_blueprint(rec: rr.RecordingStream, layout: rrb.Blueprint) -> None:
    """Send `layout` as the recording's default and make it the active one.

    A default alone does not win in a live viewer: the blueprint travels on its own stream, the viewer sees the
    recording's data first and builds its automatic layout, and a default only replaces a missing one. Each
    recording sends this once (batch: once; interactive: once per scene), so re-plans keep what the user arranged;
    a new scene opens in the designed layout."""
    rec.send_blueprint(layout, make_active=True, make_default=True)
