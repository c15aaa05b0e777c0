"""NAVSIM v2.2's EPDMS aggregation: EP normalisation, the scorer's rows, the human penalty filter and the final
score. Pure numpy, no I/O.

EPDMS = NC x DAC x DDC x TLC x (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16, formed in three places (refs/tags/v2.2):
1. `PDMScorer._aggregate_pdm_scores` (pdm_scorer.py): EP = clip(raw / max(raw x multipliers), 0, 1) over the
   proposals scored together ([PDM-Closed, candidate] in pdm_score), or 1 for all when that maximum is <= 5 m;
   its `pdm_score` leaves EC out (/ 14). Each row also stores `multiplicative_metrics_prod`, `weighted_metrics`
   (EP, TTC, LK, HC, 0 for EC) and `weighted_metrics_array` (5, 5, 2, 2, 2);
2. the human penalty filter (evaluate/pdm_score.py, `human_penalty_filter: True` in the scorer yaml, original
   scenes only): the logged human trajectory is scored alone; each column in which the human gets exactly 0 is set
   to 1 for the agent. At the v2.2 tag (the fix of NAVSIM issue #151) `multiplicative_metrics_prod` and the first
   four `weighted_metrics` are then recomputed from the filtered columns (`pdm_score` is skipped and stays as it
   was); before #151 (the April 2025 "version2.2" commits) only the columns changed, `pdm_score` included, so the
   final score ignored the filter. A human 0.5 (NC, DDC) rescues nothing; an agent 0.5 is rescued to 1 like a 0;
3. `compute_final_scores` (run_pdm_score_one_stage.py): score = multiplicative_metrics_prod x sum(weighted_metrics
   x weights) / sum(weights) with EC written into the EC slot, or EC and its weight set to 0 where EC is NaN (/ 14).

The human's run passes no past trajectory (HC = 1) and is scored as the only proposal (EP = 1: its raw progress
is its own normaliser, or the 5 m threshold applies), so EP and HC are never rescued; NC (0 only), DAC, DDC (0
only), TLC, TTC and LK can be. Feeding this filter human scores computed any other way rescues what NAVSIM would not.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

HUMAN_FILTER_OFF = "off"
HUMAN_FILTER_RECOMPUTE = "recompute"  # the v2.2 tag (after the #151 fix): the filter changes the score
HUMAN_FILTER_COLUMNS_ONLY = "columns_only"  # v2.2 before #151: only the shown columns change
HUMAN_FILTER_MODES: tuple[str, ...] = (HUMAN_FILTER_OFF, HUMAN_FILTER_RECOMPUTE, HUMAN_FILTER_COLUMNS_ONLY)

PROGRESS_DISTANCE_THRESHOLD_M = 5.0
EC_INDEX = 4  # WeightedMetricIndex.TWO_FRAME_EXTENDED_COMFORT
SUB_METRIC_COLUMNS: tuple[str, ...] = (
    "no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance", "traffic_light_compliance",
    "ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort",
)


@dataclass(frozen=True)
class EPDMSWeights:
    """The weighted metrics' weights (pdm_scorer.yaml), in WeightedMetricIndex order EP, TTC, LK, HC, EC."""

    progress: float = 5.0
    ttc: float = 5.0
    lane_keeping: float = 2.0
    history_comfort: float = 2.0
    extended_comfort: float = 2.0

    @property
    def array(self) -> np.ndarray:
        """(5,) float64 weights in WeightedMetricIndex order."""
        return np.array([self.progress, self.ttc, self.lane_keeping, self.history_comfort, self.extended_comfort],
                        dtype=np.float64)


def normalised_progress_v2(raw_progress_m: np.ndarray, multiplier: np.ndarray,
                           threshold_m: float = PROGRESS_DISTANCE_THRESHOLD_M) -> np.ndarray:
    """EP (P,) of P proposals scored together: clip(raw / max(raw x multiplier), 0, 1), or 1 for every proposal
    when that maximum is <= threshold_m. Unlike v1.1, the unmasked raw progress is divided (clipped to 1), and a
    proposal with multiplier 0 keeps its EP (v1.1 zeroes it below the threshold)."""
    raw = np.asarray(raw_progress_m, dtype=np.float64)
    norm = np.max(raw * np.asarray(multiplier, dtype=np.float64))
    if norm > threshold_m:
        return np.clip(raw / norm, 0.0, 1.0)
    return np.ones(len(raw), dtype=np.float64)


def pairwise_progress_v2(raw_progress_m: np.ndarray, multiplier: np.ndarray, reference_masked_progress_m: float,
                         threshold_m: float = PROGRESS_DISTANCE_THRESHOLD_M) -> np.ndarray:
    """EP (M,) of M candidates each scored beside PDM-Closed alone, as pdm_score does it: candidate i is
    normalised by max(reference raw x reference multipliers, raw_i x multiplier_i) (`normalised_progress_v2` on
    the pair; the reference's multipliers being v2.2's NC x DAC x DDC x TLC)."""
    raw = np.asarray(raw_progress_m, dtype=np.float64)
    norm = np.maximum(raw * np.asarray(multiplier, dtype=np.float64), float(reference_masked_progress_m))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.clip(raw / np.where(norm > threshold_m, norm, 1.0), 0.0, 1.0)
    return np.where(norm > threshold_m, ratio, 1.0)


@dataclass(frozen=True)
class ScorerRows:
    """v2.2 PDMResults rows of M proposals (the columns a scorer row carries), (M,) float64 each unless stated.

    Attributes:
        no_at_fault_collisions, drivable_area_compliance, driving_direction_compliance, traffic_light_compliance:
            the multipliers (NC, DAC, DDC, TLC).
        ego_progress, time_to_collision_within_bound, lane_keeping, history_comfort: EP, TTC, LK, HC.
        multiplicative_metrics_prod: the stored multiplier product.
        weighted_metrics: (M, 5) the stored EP, TTC, LK, HC, EC (EC 0 until compute_final_scores).
        weighted_metrics_array: (5,) the weights.
        pdm_score: the scorer's score, EC left out (/ 14).
    """

    no_at_fault_collisions: np.ndarray
    drivable_area_compliance: np.ndarray
    driving_direction_compliance: np.ndarray
    traffic_light_compliance: np.ndarray
    ego_progress: np.ndarray
    time_to_collision_within_bound: np.ndarray
    lane_keeping: np.ndarray
    history_comfort: np.ndarray
    multiplicative_metrics_prod: np.ndarray
    weighted_metrics: np.ndarray
    weighted_metrics_array: np.ndarray
    pdm_score: np.ndarray


def scorer_rows(nc: np.ndarray, dac: np.ndarray, ddc: np.ndarray, tlc: np.ndarray, ep: np.ndarray, ttc: np.ndarray,
                lk: np.ndarray, hc: np.ndarray, weights: EPDMSWeights | None = None) -> ScorerRows:
    """The scorer's rows from the sub-metrics (M,) each (`score_proposals` + `_aggregate_pdm_scores`; EP already
    normalised, e.g. by `pairwise_progress_v2`)."""
    weights = weights or EPDMSWeights()
    columns = [np.atleast_1d(np.asarray(c, dtype=np.float64)) for c in (nc, dac, ddc, tlc, ep, ttc, lk, hc)]
    m = max(len(c) for c in columns)
    nc, dac, ddc, tlc, ep, ttc, lk, hc = (np.broadcast_to(c, (m,)).copy() for c in columns)
    multipliers = np.stack([nc, dac, tlc, ddc])  # MultiMetricIndex order
    product = multipliers.prod(axis=0)
    weighted = np.stack([ep, ttc, lk, hc, np.zeros(m)], axis=1)  # (M, 5)
    w = weights.array
    mask = np.ones(len(w), dtype=bool)
    mask[EC_INDEX] = False
    with np.errstate(divide="ignore", invalid="ignore"):  # all-zero weights: NaN, as NAVSIM's division gives
        score = (weighted.T[mask] * w[mask, None]).sum(axis=0) / w[mask].sum()
    return ScorerRows(nc, dac, ddc, tlc, ep, ttc, lk, hc, product, weighted, w, product * score)


def apply_human_filter(agent: ScorerRows, human: ScorerRows, mode: str = HUMAN_FILTER_RECOMPUTE,
                       is_original_scene: bool = True) -> ScorerRows:
    """The agent's rows (M,) after the human penalty filter, the human's rows having one row (or M).

    mode: "recompute" (the v2.2 tag), "columns_only" (before #151) or "off"; synthetic scenes are never filtered.
    """
    if mode not in HUMAN_FILTER_MODES:
        raise ValueError(f"human filter mode must be one of {HUMAN_FILTER_MODES}, got {mode!r}")
    if mode == HUMAN_FILTER_OFF or not is_original_scene:
        return agent
    m = len(agent.pdm_score)
    names = SUB_METRIC_COLUMNS + (("pdm_score",) if mode == HUMAN_FILTER_COLUMNS_ONLY else ())
    changes: dict[str, np.ndarray] = {}
    modified = np.zeros(m, dtype=bool)
    for name in names:
        rescued = np.broadcast_to(np.asarray(getattr(human, name)) == 0, (m,))
        changes[name] = np.where(rescued, 1.0, getattr(agent, name))
        modified |= rescued
    filtered = replace(agent, **changes)
    if mode == HUMAN_FILTER_COLUMNS_ONLY:
        return filtered
    product = (filtered.no_at_fault_collisions * filtered.drivable_area_compliance
               * filtered.driving_direction_compliance * filtered.traffic_light_compliance)
    weighted = agent.weighted_metrics.copy()
    recomputed = np.stack([filtered.ego_progress, filtered.time_to_collision_within_bound, filtered.lane_keeping,
                           filtered.history_comfort], axis=1)
    weighted[modified, :EC_INDEX] = recomputed[modified]
    return replace(filtered, multiplicative_metrics_prod=np.where(modified, product, agent.multiplicative_metrics_prod),
                   weighted_metrics=weighted)


def final_scores(rows: ScorerRows, extended_comfort: np.ndarray) -> np.ndarray:
    """EPDMS (M,) as compute_final_scores forms the `score` column: EC (M,) (NaN: no predecessor) written into the
    EC slot, or EC and its weight zeroed where NaN; a row whose weights all vanish scores NaN."""
    ec = np.broadcast_to(np.asarray(extended_comfort, dtype=np.float64), rows.pdm_score.shape)
    weighted = rows.weighted_metrics.copy()
    weights = np.tile(rows.weighted_metrics_array, (len(ec), 1))
    missing = np.isnan(ec)
    weighted[missing, EC_INDEX] = 0.0
    weights[missing, EC_INDEX] = 0.0
    weighted[~missing, EC_INDEX] = ec[~missing]
    weighted_sum = (weighted * weights).sum(axis=1)
    total = weights.sum(axis=1)
    total[total == 0.0] = np.nan
    return rows.multiplicative_metrics_prod * (weighted_sum / total)


def epdms(nc: np.ndarray, dac: np.ndarray, ddc: np.ndarray, tlc: np.ndarray, ep: np.ndarray, ttc: np.ndarray,
          lk: np.ndarray, hc: np.ndarray, ec: np.ndarray, weights: EPDMSWeights | None = None) -> np.ndarray:
    """EPDMS (M,) of unfiltered sub-metrics (M,) each; ec NaN where there is no predecessor (/ 14)."""
    return final_scores(scorer_rows(nc, dac, ddc, tlc, ep, ttc, lk, hc, weights), ec)
