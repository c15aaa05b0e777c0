"""Per-trajectory PDM-style metrics (floor 2: imports goalflow_core.data and geometry only).

Entry points:
- the one scoring path every view uses (metrics.scoring): `build_scoring_context(scene)` -> ScoringContext (NAVSIM's
  metric cache: proximal map, GT observation, PDM-Closed reference), then `score_plan(context, named, samples)`
  -> PlanScores (a TrajectoryMetrics row per trajectory, each scored beside PDM-Closed); v2.2's EC takes
  `previous_frame=previous_frame_of(dataset, scene, plan)` (metrics.previous_frame);
- the pieces: `build_scene_context` / `scene_context_from_scene` -> SceneContext, `score_trajectories(trajectories
  (M, 8, 3), scene_context, MetricsConfig(...), reference_progress_m=None)` -> TrajectoryMetrics (NC, DAC, DAC last
  point, DDC, TTC, EP, comfort, PDMS, first-failure steps, outcome), `pdm_closed_reference` (metrics.pdm_closed);
- `goal_dac_labels(goal_poses (N, 3), drivable_or_patch)` -> (N,) GoalFlow shadow-vehicle DAC labels.
"""

from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES, savgol_coeffs, savgol_filter
from goalflow_core.metrics.goal_dac import drivable_area_of, goal_dac_labels
from goalflow_core.metrics.observation import AgentObservation, build_observation, observation_from_scene
from goalflow_core.metrics.pdm import (
    OUTCOME_COLLISION,
    OUTCOME_OFF_ROAD,
    OUTCOME_OTHER,
    OUTCOME_SAFE,
    VERSION_V1_0,
    VERSION_V1_1,
    VERSION_V2_2,
    MetricsConfig,
    PreviousPlan,
    SceneContext,
    TrajectoryMetrics,
    build_scene_context,
    given_centerline,
    scene_context_from_scene,
    score_states,
    score_trajectories,
)
from goalflow_core.metrics.pdm_closed import PDMClosedConfig, PDMClosedReference, pdm_closed_reference
from goalflow_core.metrics.previous_frame import PreviousFrame, previous_frame_of
from goalflow_core.metrics.route import RouteCenterline, build_route_centerline
from goalflow_core.metrics.scoring import PlanScores, ScoringContext, build_scoring_context, score_plan
from goalflow_core.metrics.states import (
    STATE_MODE_INTERPOLATED,
    STATE_MODE_LQR,
    EgoStates,
    LQRParams,
    compute_states,
    interpolate_poses,
    interpolated_states,
    simulate_lqr_bicycle,
)

__all__ = [
    "COMFORT_CHECK_NAMES", "OUTCOME_COLLISION", "OUTCOME_OFF_ROAD", "OUTCOME_OTHER", "OUTCOME_SAFE",
    "STATE_MODE_INTERPOLATED", "STATE_MODE_LQR", "VERSION_V1_0", "VERSION_V1_1", "VERSION_V2_2",
    "AgentObservation", "EgoStates", "LQRParams", "MetricsConfig", "PDMClosedConfig", "PDMClosedReference",
    "PlanScores", "PreviousFrame", "PreviousPlan", "RouteCenterline", "SceneContext", "ScoringContext",
    "build_scoring_context", "pdm_closed_reference", "previous_frame_of", "score_plan",
    "TrajectoryMetrics", "build_observation", "build_route_centerline", "build_scene_context", "compute_states",
    "drivable_area_of", "given_centerline", "goal_dac_labels", "interpolate_poses", "interpolated_states",
    "observation_from_scene", "savgol_coeffs", "savgol_filter", "scene_context_from_scene", "score_states",
    "score_trajectories", "simulate_lqr_bicycle",
]
