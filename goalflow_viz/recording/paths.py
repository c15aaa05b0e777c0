"""Every Rerun entity path and timeline goalflow-viz writes: one scheme, imported by the logger and the blueprint.

All 3D entities live under `/world`, which is the *current* ego frame of the scene (rear axle, x forward, y left,
z up, metres; `ViewCoordinates.RIGHT_HAND_Z_UP`). Nothing else in the package spells a path literal.

```
/world                                  view coordinates (static)
/world/ego/box                          the ego footprint at the current frame (static)
/world/ego/cameras/<CAM_X0>             Transform3D + Pinhole (static), EncodedImage (current frame)
/world/ego/lidar                        the merged LiDAR cloud of the current frame, coloured by height
/world/ego_track/history                the ego's past rear-axle poses (LineStrips3D + Points3D)
/world/ego_track/human_future           the human (ground-truth) future
/world/ego_track/box                    the ego footprint at each frame (`frame` timeline)
/world/map/drivable_area                filled drivable area (Mesh3D, static)
/world/map/lanes                        lane and lane-connector outlines (static)
/world/map/centerlines                  baseline paths (static)
/world/map/crosswalks                   crosswalk fill + outline (static)
/world/map/route                        route roadblocks, highlighted (static)
/world/agents                           AnnotationContext of the agent classes (static)
/world/agents/boxes                     ground-truth agents, every frame (`frame` timeline)
/world/agents/future_tracks             each current agent's future centre track
/world/agents/sensitivity               `scene --sensitivity`: each current agent within the planning range,
                                        coloured by how much removing it changes the plan (legend in /summary)
/world/perception/agents                predicted agent boxes (existence > 0.5)
/world/goals/{distance,dac,final}       the whole vocabulary coloured by one score (one entity per map)
/world/goals/selected                   the goal that conditioned the samples
/world/goals/top_k                      the top-k vocabulary points averaged into a predicted goal
/world/goals/ground_truth               the human 4 s endpoint
/world/plan/samples                     all M sampled trajectories, one batched LineStrips3D (M, 8, 3)
/world/plan/chosen                      the trajectory scorer's pick
/world/plan/shadow                      the goal-free shadow trajectory (mean of the goal-free samples)
/world/plan/shadow_samples              the goal-free samples the shadow averages
/world/plan/output                      what the planner outputs (chosen or shadow), labelled with why
/world/plan/denoise                     x_t of every sample at each flow step (`denoise_step` timeline)
/world/plan/by_outcome/<outcome>        the samples grouped by PDM outcome (safe, collision, off_road,
                                        other_failure), per-sample sub-metrics attached (when metrics exist)
/world/plan/reference/output            the plan compared against (a pinned plan, or plan B of a compare
                                        recording): its output trajectory, magenta
/world/plan/reference/chosen            ... its chosen trajectory, when that differs from its output
/world/whatif/removed                   what-if recordings: each agent an edit took out, a grey ghost outline
                                        labelled with its track token (the view frame: the edited current frame)
/world/whatif/moved_from                ... each moved or shifted agent's logged box, dashed (one strip per dash)
/world/whatif/moves                     ... an arrow from each moved agent's logged centre to its edited one
/world/whatif/added                     ... each vehicle an edit added, outlined and labelled with its track token
/world/whatif/ego_logged                ... the ego's logged box, dashed, when an edit moved its start
/world/ego/cameras/<CAM_X0>/whatif_note ... "cameras not edited" written on a logged image of an edited scene
/world/metrics_v22/...                  v2.2 recordings only: the geometry behind the output's failing sub-metrics
                                        (metrics.v2.explain): tlc/{connector,ego}, intersections,
                                        lk/{corridor,failing_run}, ddc/{off_route,window}, ttc/{ego,agent},
                                        ec/{output,previous}
/model_input/lidar_histogram            the LiDAR histogram the model saw (image, forward up)
/bev/feature                            F_bev as a (C, H, W) tensor
/bev/pca                                a PCA false-colour image of F_bev
/bev/semantic                           AnnotationContext (static) + predicted BEV SegmentationImage
/legend/{distance,dac,final}/bar        a colour bar image per score map
/legend/{distance,dac,final}/range      the colour map and value range as markdown
/plan_decision                          which trajectory was output and why (markdown)
/metrics/<trajectory>/<metric>          Scalars: nc, dac, ttc, ep, comfort, pdms of the output, chosen, shadow and
                                        human trajectories (when metrics exist)
/metrics/output/hc_signals/<signal>     v2.2, HC failing: each comfort signal over the logged past + plan against
                                        its bounds (a 2D plot: x = 10 per s, y = 10 per bound)
/metrics/why_failed                     one line: the output's first failing sub-metric and its time step
/metrics/{a,b}/<trajectory>/<metric>    `scene --compare*` only: plan A's and plan B's sub-metrics side by side
/summary                                the scene summary (markdown)
/log                                    TextLog: warnings (e.g. random weights) and notes
/replan/params/<field>                  interactive only: every numeric PlanParams field as Scalars per re-plan
/replan/latency_ms/<stage>              interactive only: each stage's milliseconds per re-plan
/replan/summary                         interactive only: the re-plan's parameters, decision and metrics
```

The Viser control page has its own scene tree (not Rerun entities), also spelled here: `/controls/goal_handle`
(the draggable goal-override handle), `/controls/agent_handle` (the what-if panel's handle of the selected
agent) and `/preview/<layer>` (the light 3D preview's layers).

Timelines: `frame` (sequence, index into the scene's frames), `timestamp` (NAVSIM microseconds as a timestamp),
`denoise_step` (sequence, 0 = noise x_0 .. S = plan) and `replan` (sequence, one per interactive re-plan).
"""

from __future__ import annotations

from goalflow_core.data.types import CAMERA_NAMES
from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES

APPLICATION_ID = "goalflow_viz"

# Timelines.
TIMELINE_FRAME = "frame"
TIMELINE_TIMESTAMP = "timestamp"
TIMELINE_DENOISE_STEP = "denoise_step"
TIMELINE_REPLAN = "replan"

WORLD = "/world"

EGO = f"{WORLD}/ego"
EGO_BOX = f"{EGO}/box"
CAMERAS = f"{EGO}/cameras"
LIDAR = f"{EGO}/lidar"

EGO_TRACK = f"{WORLD}/ego_track"
EGO_HISTORY = f"{EGO_TRACK}/history"
EGO_HUMAN_FUTURE = f"{EGO_TRACK}/human_future"
EGO_TRACK_BOX = f"{EGO_TRACK}/box"

MAP = f"{WORLD}/map"
MAP_DRIVABLE = f"{MAP}/drivable_area"
MAP_LANES = f"{MAP}/lanes"
MAP_CENTERLINES = f"{MAP}/centerlines"
MAP_CROSSWALKS = f"{MAP}/crosswalks"
MAP_ROUTE = f"{MAP}/route"

AGENTS = f"{WORLD}/agents"
AGENT_BOXES = f"{AGENTS}/boxes"
AGENT_FUTURE_TRACKS = f"{AGENTS}/future_tracks"
AGENT_SENSITIVITY = f"{AGENTS}/sensitivity"  # recording.sensitivity: one colour per agent

PERCEPTION = f"{WORLD}/perception"
PREDICTED_AGENTS = f"{PERCEPTION}/agents"

GOALS = f"{WORLD}/goals"
SCORE_MAPS: tuple[str, ...] = ("distance", "dac", "final")
GOAL_SELECTED = f"{GOALS}/selected"
GOAL_TOP_K = f"{GOALS}/top_k"
GOAL_GROUND_TRUTH = f"{GOALS}/ground_truth"

PLAN = f"{WORLD}/plan"
PLAN_SAMPLES = f"{PLAN}/samples"
PLAN_CHOSEN = f"{PLAN}/chosen"
PLAN_SHADOW = f"{PLAN}/shadow"
PLAN_SHADOW_SAMPLES = f"{PLAN}/shadow_samples"
PLAN_OUTPUT = f"{PLAN}/output"
PLAN_DENOISE = f"{PLAN}/denoise"
PLAN_OUTCOMES = f"{PLAN}/by_outcome"
OUTCOMES: tuple[str, ...] = ("safe", "collision", "off_road", "other_failure")  # metrics.pdm OUTCOME_*
PLAN_REFERENCE = f"{PLAN}/reference"
PLAN_REFERENCE_OUTPUT = f"{PLAN_REFERENCE}/output"
PLAN_REFERENCE_CHOSEN = f"{PLAN_REFERENCE}/chosen"

# What-if edits (recording.whatif): what the edits took out or moved, drawn beside the edited scene.
WHATIF = f"{WORLD}/whatif"
WHATIF_REMOVED = f"{WHATIF}/removed"
WHATIF_MOVED_FROM = f"{WHATIF}/moved_from"
WHATIF_MOVES = f"{WHATIF}/moves"
WHATIF_ADDED = f"{WHATIF}/added"
WHATIF_EGO_LOGGED = f"{WHATIF}/ego_logged"
WHATIF_ENTITIES: tuple[str, ...] = (WHATIF_REMOVED, WHATIF_MOVED_FROM, WHATIF_MOVES, WHATIF_ADDED, WHATIF_EGO_LOGGED)

# v2.2's sub-metric geometry of the output trajectory (recording.streams.log_metric_explanation).
METRICS_V22 = f"{WORLD}/metrics_v22"
V22_TLC_CONNECTOR = f"{METRICS_V22}/tlc/connector"
V22_TLC_EGO = f"{METRICS_V22}/tlc/ego"
V22_INTERSECTIONS = f"{METRICS_V22}/intersections"
V22_LK_CORRIDOR = f"{METRICS_V22}/lk/corridor"
V22_LK_RUN = f"{METRICS_V22}/lk/failing_run"
V22_DDC_OFF_ROUTE = f"{METRICS_V22}/ddc/off_route"
V22_DDC_WINDOW = f"{METRICS_V22}/ddc/window"
V22_TTC_EGO = f"{METRICS_V22}/ttc/ego"
V22_TTC_AGENT = f"{METRICS_V22}/ttc/agent"
V22_EC_OUTPUT = f"{METRICS_V22}/ec/output"
V22_EC_PREVIOUS = f"{METRICS_V22}/ec/previous"

LIDAR_HISTOGRAM = "/model_input/lidar_histogram"

BEV = "/bev"
BEV_FEATURE = f"{BEV}/feature"
BEV_PCA = f"{BEV}/pca"
BEV_SEMANTIC = f"{BEV}/semantic"

LEGEND = "/legend"
PLAN_DECISION = "/plan_decision"
SUMMARY = "/summary"
LOG = "/log"

METRICS = "/metrics"
METRIC_TRAJECTORIES: tuple[str, ...] = ("output", "chosen", "shadow", "human")
METRICS_WHY_FAILED = f"{METRICS}/why_failed"
HC_SIGNALS = f"{METRICS}/output/hc_signals"
COMPARE_SIDES: tuple[str, ...] = ("a", "b")  # plan A (as usual) and plan B (at PLAN_REFERENCE) of a comparison

# Interactive-only entities (recording.log_replan, an interactive re-plan), under one root.
REPLAN_ROOT = "/replan"
REPLAN_PARAMS = f"{REPLAN_ROOT}/params"
REPLAN_LATENCY = f"{REPLAN_ROOT}/latency_ms"
REPLAN_SUMMARY = f"{REPLAN_ROOT}/summary"

# Viser scene nodes of the control page (a separate tree from Rerun's).
VISER_GOAL_HANDLE = "/controls/goal_handle"
VISER_AGENT_HANDLE = "/controls/agent_handle"  # the what-if panel's drag handle of the selected agent
VISER_PREVIEW = "/preview"


def camera(name: str) -> str:
    """The entity of one camera (Transform3D + Pinhole + image), e.g. `/world/ego/cameras/CAM_F0`."""
    if name not in CAMERA_NAMES:
        raise ValueError(f"unknown camera {name!r}; expected one of {', '.join(CAMERA_NAMES)}")
    return f"{CAMERAS}/{name}"


def camera_note(name: str) -> str:
    """The note drawn on one camera's image (its 2D space), e.g. `/world/ego/cameras/CAM_F0/whatif_note`."""
    return f"{camera(name)}/whatif_note"


def plan_outcome(outcome: str) -> str:
    """The samples of one PDM outcome group (see OUTCOMES)."""
    if outcome not in OUTCOMES:
        raise ValueError(f"unknown outcome {outcome!r}; expected one of {', '.join(OUTCOMES)}")
    return f"{PLAN_OUTCOMES}/{outcome}"


def trajectory_metric(trajectory: str, metric: str) -> str:
    """The scalar series of one sub-metric of one named trajectory, e.g. `/metrics/chosen/nc`."""
    if trajectory not in METRIC_TRAJECTORIES:
        raise ValueError(f"unknown trajectory {trajectory!r}; expected one of {', '.join(METRIC_TRAJECTORIES)}")
    return f"{METRICS}/{trajectory}/{metric}"


def hc_signal(name: str) -> str:
    """The plot of one of HC's six comfort signals (metrics.comfort.COMFORT_CHECK_NAMES) of the output."""
    if name not in COMFORT_CHECK_NAMES:
        raise ValueError(f"unknown comfort signal {name!r}; expected one of {', '.join(COMFORT_CHECK_NAMES)}")
    return f"{HC_SIGNALS}/{name}"


def compare_metric(side: str, trajectory: str, metric: str) -> str:
    """One sub-metric of one named trajectory of plan A or B of a comparison, e.g. `/metrics/b/output/pdms`."""
    if side not in COMPARE_SIDES:
        raise ValueError(f"unknown comparison side {side!r}; expected one of {', '.join(COMPARE_SIDES)}")
    trajectory_metric(trajectory, metric)  # checks the trajectory name
    return f"{METRICS}/{side}/{trajectory}/{metric}"


def replan_param(name: str) -> str:
    """The scalar series of one PlanParams field over the re-plans."""
    return f"{REPLAN_PARAMS}/{name}"


def replan_latency(stage: str) -> str:
    """The scalar series of one stage's milliseconds over the re-plans."""
    return f"{REPLAN_LATENCY}/{stage}"


def preview_node(layer: str) -> str:
    """The Viser scene node of one preview layer, e.g. `/preview/samples`."""
    return f"{VISER_PREVIEW}/{layer}"


def score_map(kind: str) -> str:
    """The vocabulary cloud coloured by one score: `distance`, `dac` or `final`."""
    _check_score_kind(kind)
    return f"{GOALS}/{kind}"


def legend_bar(kind: str) -> str:
    """The colour-bar image of one score map."""
    _check_score_kind(kind)
    return f"{LEGEND}/{kind}/bar"


def legend_range(kind: str) -> str:
    """The markdown legend (colour map, value range) of one score map."""
    _check_score_kind(kind)
    return f"{LEGEND}/{kind}/range"


def _check_score_kind(kind: str) -> None:
    if kind not in SCORE_MAPS:
        raise ValueError(f"unknown score map {kind!r}; expected one of {', '.join(SCORE_MAPS)}")
