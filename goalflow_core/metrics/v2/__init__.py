"""NAVSIM v2.2's EPDMS sub-metrics that v1.1 does not have, as self-contained pure functions (issue 25).

Wired into the one scoring path by `MetricsConfig(version="v2.2")` (metrics.pdm's v2.2 branch of score_states,
metrics.scoring's v2.2 context, PDM-Closed's v2.2 proposal scoring); v1.1 stays the default. Each function takes the
arrays it needs and follows NAVSIM's code at refs/tags/v2.2 (commit 359c7f7):
- inputs: what v2.2's metric cache and log-replay policy take from a scene (the 4-s observation without the tracks
  overlapping the ego at t = 0, the red on-route connectors per step, the logged past for HC);
- signals: v2.2's comfort signal extraction (windows 8 / 15 / 5, centre-shifted accelerations, bicycle yaw rates);
- history_comfort: HC over the logged past resampled at 0.1 s followed by the 41 simulated states;
- extended_comfort: EC between this frame's plan and the previous frame's, its predecessor mapping, NaN without one;
- lane: LK (20 steps > 0.5 m off the PDM-Closed centerline, intersections skipped) and v2.2's DDC;
- ttc: v2.2's TTC horizon (start steps 0 .. 31) applied to the v1.1 TTC's first failing step;
- epdms: EP normalisation, the scorer's rows (/ 14), the human penalty filter (v2.2 tag and pre-#151) and the final
  score (/ 16, or / 14 without EC).
"""

from goalflow_core.metrics.v2.epdms import (
    HUMAN_FILTER_COLUMNS_ONLY,
    HUMAN_FILTER_MODES,
    HUMAN_FILTER_OFF,
    HUMAN_FILTER_RECOMPUTE,
    EPDMSWeights,
    ScorerRows,
    apply_human_filter,
    epdms,
    final_scores,
    normalised_progress_v2,
    pairwise_progress_v2,
    scorer_rows,
)
from goalflow_core.metrics.v2.extended_comfort import (
    EC_FEATURES,
    EC_THRESHOLDS,
    extended_comfort,
    extended_comfort_features,
    extended_comfort_from_rms,
    extended_comfort_rms,
    observation_interval_s,
    overlap_offset,
    previous_tokens,
)
from goalflow_core.metrics.v2.history_comfort import (
    HistoryStates,
    comfort_signals_v2,
    history_comfort,
    history_comfort_checks,
    history_sample_times_us,
    interpolate_history,
    padded_comfort_inputs,
)
from goalflow_core.metrics.v2.lane import (
    centerline_deviation,
    driving_direction_v2,
    in_intersections,
    lane_keeping,
    lane_keeping_from_deviation,
)
from goalflow_core.metrics.v2.signals import bicycle_yaw_rates, centre_acceleration
from goalflow_core.metrics.v2.ttc import ttc_last_start_step, ttc_within_horizon

__all__ = [
    "EC_FEATURES", "EC_THRESHOLDS", "HUMAN_FILTER_COLUMNS_ONLY", "HUMAN_FILTER_MODES", "HUMAN_FILTER_OFF",
    "HUMAN_FILTER_RECOMPUTE", "EPDMSWeights", "HistoryStates", "ScorerRows", "apply_human_filter",
    "bicycle_yaw_rates", "centerline_deviation", "centre_acceleration", "comfort_signals_v2", "driving_direction_v2",
    "epdms", "extended_comfort", "extended_comfort_features", "extended_comfort_from_rms", "extended_comfort_rms",
    "final_scores", "history_comfort", "history_comfort_checks", "history_sample_times_us", "in_intersections",
    "interpolate_history", "lane_keeping", "lane_keeping_from_deviation", "normalised_progress_v2",
    "observation_interval_s", "overlap_offset", "padded_comfort_inputs", "pairwise_progress_v2", "previous_tokens",
    "scorer_rows", "ttc_last_start_step", "ttc_within_horizon",
]
