"""NAVSIM v2.2 EPDMS aggregation: EP normalisation, / 16 vs / 14, the scorer's / 14 pdm_score, the human penalty
filter (off, the v2.2 tag's recompute, pre-#151 columns only), and the v2.2 TTC horizon."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.metrics.v2.epdms import (
    HUMAN_FILTER_COLUMNS_ONLY,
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
from goalflow_core.metrics.v2.ttc import ttc_last_start_step, ttc_within_horizon

ONE = np.ones(1)


def _rows(**values: float) -> ScorerRows:
    metrics = {"nc": 1.0, "dac": 1.0, "ddc": 1.0, "tlc": 1.0, "ep": 1.0, "ttc": 1.0, "lk": 1.0, "hc": 1.0}
    metrics.update(values)
    return scorer_rows(**{k: np.atleast_1d(v) for k, v in metrics.items()})


def test_weights_are_the_yaml_ones() -> None:
    assert EPDMSWeights().array.tolist() == [5.0, 5.0, 2.0, 2.0, 2.0]


@pytest.mark.parametrize(("values", "ec", "expected"), [
    ({}, 1.0, 1.0),
    ({}, np.nan, 1.0),
    ({"lk": 0.0}, 1.0, 14 / 16),
    ({"lk": 0.0}, np.nan, 12 / 14),
    ({}, 0.0, 14 / 16),
    ({"ep": 0.5, "ttc": 0.0}, 1.0, (2.5 + 0 + 2 + 2 + 2) / 16),
    ({"ep": 0.5, "ttc": 0.0}, np.nan, (2.5 + 0 + 2 + 2) / 14),
    ({"hc": 0.0, "nc": 0.5}, 1.0, 0.5 * 14 / 16),
    ({"ddc": 0.5, "tlc": 1.0}, np.nan, 0.5),
    ({"tlc": 0.0}, 1.0, 0.0),
])
def test_epdms_divides_by_16_or_by_14_without_ec(values: dict[str, float], ec: float, expected: float) -> None:
    assert final_scores(_rows(**values), np.array([ec]))[0] == pytest.approx(expected, abs=1e-15)


def test_the_scorers_own_pdm_score_leaves_ec_out() -> None:
    rows = _rows(lk=0.0, nc=0.5)
    assert rows.pdm_score[0] == pytest.approx(0.5 * 12 / 14, abs=1e-15)
    assert rows.multiplicative_metrics_prod.tolist() == [0.5]
    assert rows.weighted_metrics.tolist() == [[1.0, 1.0, 0.0, 1.0, 0.0]]  # EC slot 0 until compute_final_scores


def test_epdms_helper_matches_rows_then_final_scores() -> None:
    ec = np.array([1.0, np.nan, 0.0])
    args = [np.array([1.0, 0.5, 1.0]), np.ones(3), np.array([1.0, 1.0, 0.5]), np.ones(3), np.array([0.8, 1.0, 0.3]),
            np.array([1.0, 0.0, 1.0]), np.ones(3), np.array([0.0, 1.0, 1.0])]
    np.testing.assert_array_equal(epdms(*args, ec), final_scores(scorer_rows(*args), ec))


def test_a_row_without_weights_scores_nan() -> None:
    rows = scorer_rows(ONE, ONE, ONE, ONE, ONE, ONE, ONE, ONE, EPDMSWeights(0, 0, 0, 0, 2))
    assert np.isnan(final_scores(rows, np.array([np.nan]))[0])


# --- EP ----------------------------------------------------------------------------------------------------------

def test_progress_is_normalised_by_the_best_masked_progress_and_clipped() -> None:
    # [PDM-Closed 10 m, candidate 20 m with a multiplier 0]: the norm is 10 m, the candidate's EP clips to 1.
    np.testing.assert_array_equal(normalised_progress_v2(np.array([10.0, 20.0]), np.array([1.0, 0.0])), [1.0, 1.0])
    np.testing.assert_allclose(normalised_progress_v2(np.array([10.0, 4.0]), np.array([1.0, 1.0])), [1.0, 0.4])
    # the norm is masked (20 m x 0.5), the divided progress is not: the reference gets clip(20 / 10) = 1
    np.testing.assert_allclose(normalised_progress_v2(np.array([20.0, 8.0]), np.array([0.5, 1.0])), [1.0, 0.8])


def test_progress_below_the_threshold_is_one_for_every_proposal() -> None:
    np.testing.assert_array_equal(normalised_progress_v2(np.array([4.0, 1.0]), np.array([1.0, 0.0])), [1.0, 1.0])
    np.testing.assert_array_equal(normalised_progress_v2(np.array([5.0, 1.0]), np.array([1.0, 1.0])), [1.0, 1.0])


def test_pairwise_progress_is_each_candidate_with_the_reference() -> None:
    raw = np.array([0.0, 3.0, 12.0, 30.0, 8.0])
    multiplier = np.array([1.0, 1.0, 0.5, 0.0, 1.0])
    reference_raw, reference_multiplier = 10.0, 1.0
    pairwise = pairwise_progress_v2(raw, multiplier, reference_raw * reference_multiplier)
    expected = [normalised_progress_v2(np.array([reference_raw, r]), np.array([reference_multiplier, m]))[1]
                for r, m in zip(raw, multiplier, strict=True)]
    np.testing.assert_array_equal(pairwise, expected)
    assert pairwise_progress_v2(np.array([3.0]), ONE, 4.0).tolist() == [1.0]


# --- the human penalty filter ------------------------------------------------------------------------------------

def test_filter_off_or_synthetic_scene_changes_nothing() -> None:
    agent, human = _rows(dac=0.0), _rows(dac=0.0)
    assert apply_human_filter(agent, human, HUMAN_FILTER_OFF) is agent
    assert apply_human_filter(agent, human, HUMAN_FILTER_RECOMPUTE, is_original_scene=False) is agent
    with pytest.raises(ValueError):
        apply_human_filter(agent, human, "v2.2")


def test_recompute_rescues_into_the_score_columns_only_does_not() -> None:
    agent, human = _rows(dac=0.0, lk=0.0), _rows(dac=0.0, lk=0.0)
    assert final_scores(agent, np.array([1.0]))[0] == 0.0
    fixed = apply_human_filter(agent, human, HUMAN_FILTER_RECOMPUTE)
    assert fixed.drivable_area_compliance.tolist() == [1.0] and fixed.lane_keeping.tolist() == [1.0]
    assert final_scores(fixed, np.array([1.0]))[0] == 1.0
    assert fixed.pdm_score.tolist() == agent.pdm_score.tolist()  # the tag skips pdm_score and does not recompute it
    shown = apply_human_filter(agent, human, HUMAN_FILTER_COLUMNS_ONLY)
    assert shown.drivable_area_compliance.tolist() == [1.0] and shown.lane_keeping.tolist() == [1.0]
    assert final_scores(shown, np.array([1.0]))[0] == 0.0  # the score still uses the stored product and weights


def test_a_human_half_rescues_nothing_an_agent_half_is_rescued_by_a_human_zero() -> None:
    agent = _rows(nc=0.0, ddc=0.5)
    human = _rows(nc=0.5, ddc=0.5)
    for mode in (HUMAN_FILTER_RECOMPUTE, HUMAN_FILTER_COLUMNS_ONLY):
        kept = apply_human_filter(agent, human, mode)
        assert kept.no_at_fault_collisions.tolist() == [0.0]
        assert kept.driving_direction_compliance.tolist() == [0.5]
    rescued = apply_human_filter(_rows(nc=0.5), _rows(nc=0.0), HUMAN_FILTER_RECOMPUTE)
    assert rescued.no_at_fault_collisions.tolist() == [1.0]
    assert final_scores(rescued, np.array([np.nan]))[0] == 1.0


def test_recompute_keeps_the_other_weighted_metrics_and_ec() -> None:
    agent = _rows(ttc=0.0, ep=0.6, hc=0.0)
    human = _rows(ttc=0.0)
    fixed = apply_human_filter(agent, human, HUMAN_FILTER_RECOMPUTE)
    assert fixed.weighted_metrics.tolist() == [[0.6, 1.0, 1.0, 0.0, 0.0]]
    assert final_scores(fixed, np.array([1.0]))[0] == pytest.approx((3.0 + 5 + 2 + 0 + 2) / 16, abs=1e-15)
    assert final_scores(fixed, np.array([np.nan]))[0] == pytest.approx((3.0 + 5 + 2 + 0) / 14, abs=1e-15)


def test_pre_151_also_overwrites_the_pdm_score_column() -> None:
    agent, human = _rows(dac=0.0), _rows(dac=0.0)
    assert human.pdm_score.tolist() == [0.0]
    shown = apply_human_filter(agent, human, HUMAN_FILTER_COLUMNS_ONLY)
    assert shown.pdm_score.tolist() == [1.0]
    assert apply_human_filter(agent, human, HUMAN_FILTER_RECOMPUTE).pdm_score.tolist() == [0.0]


def test_nothing_rescued_leaves_the_row_as_it_was() -> None:
    agent, human = _rows(ttc=0.0), _rows(lk=0.5)
    fixed = apply_human_filter(agent, human, HUMAN_FILTER_RECOMPUTE)
    for name in ("time_to_collision_within_bound", "multiplicative_metrics_prod", "weighted_metrics", "pdm_score"):
        np.testing.assert_array_equal(getattr(fixed, name), getattr(agent, name))


def test_one_human_row_filters_many_candidates() -> None:
    agent = scorer_rows(np.array([1.0, 0.0, 0.5]), np.array([0.0, 1.0, 0.0]), np.ones(3), np.ones(3), np.ones(3),
                        np.ones(3), np.ones(3), np.ones(3))
    fixed = apply_human_filter(agent, _rows(dac=0.0), HUMAN_FILTER_RECOMPUTE)
    assert fixed.drivable_area_compliance.tolist() == [1.0, 1.0, 1.0]
    assert fixed.multiplicative_metrics_prod.tolist() == [1.0, 0.0, 0.5]
    np.testing.assert_allclose(final_scores(fixed, np.full(3, np.nan)), [1.0, 0.0, 0.5])


# --- TTC horizon -------------------------------------------------------------------------------------------------

def test_ttc_checks_start_steps_up_to_31() -> None:
    assert ttc_last_start_step() == 31
    assert ttc_last_start_step(40, (0, 3, 6)) == 34
    ttc = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    step = np.array([-1, 0, 31, 32, 40])
    v2, v2_step = ttc_within_horizon(ttc, step)
    assert v2.tolist() == [1.0, 0.0, 0.0, 1.0, 1.0]
    assert v2_step.tolist() == [-1, 0, 31, -1, -1]
