"""goalflow_core.metrics.v2 against NAVSIM v2.2's own code on random inputs (tests/metrics/navsim_v22_side.py).

Skipped unless NAVSIM_V22_PYTHON names the python of a venv with NAVSIM at refs/tags/v2.2 and nuplan-devkit v1.2
(no torch needed). NAVSIM_PRE151_PDM_SCORE may name the pre-#151 navsim/evaluate/pdm_score.py
(`git show 359c7f7^:navsim/evaluate/pdm_score.py`) to check that filter too.

Agreement: the comfort signals to 1e-8 (the last rounded decimal may flip: this project's Savitzky-Golay is a
row-by-row matrix product, scipy's a convolution) with identical pass flags; EC's RMS to 1e-9 with identical
verdicts; the history, bicycle yaw rates, LK, DDC, EP, the scorer's and the final scores and the filtered columns
bitwise (yaw acceleration to rounding).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import shapely

from goalflow_core.metrics.comfort import COMFORT_CHECK_NAMES
from goalflow_core.metrics.v2.epdms import (
    HUMAN_FILTER_COLUMNS_ONLY,
    HUMAN_FILTER_OFF,
    HUMAN_FILTER_RECOMPUTE,
    SUB_METRIC_COLUMNS,
    apply_human_filter,
    final_scores,
    normalised_progress_v2,
    pairwise_progress_v2,
    scorer_rows,
)
from goalflow_core.metrics.v2.extended_comfort import (
    EC_FEATURES,
    extended_comfort_features,
    extended_comfort_from_rms,
    extended_comfort_rms,
)
from goalflow_core.metrics.v2.history_comfort import bound_checks, comfort_signals_v2, interpolate_history
from goalflow_core.metrics.v2.lane import driving_direction_v2, in_intersections, lane_keeping
from goalflow_core.metrics.v2.signals import bicycle_yaw_rates

NAVSIM_PYTHON = os.environ.get("NAVSIM_V22_PYTHON")
PRE151 = os.environ.get("NAVSIM_PRE151_PDM_SCORE")
HEADING, VX, AX, AY, STEERING, YAW_RATE, YAW_ACCELERATION = 2, 3, 5, 6, 7, 9, 10

pytestmark = pytest.mark.skipif(not NAVSIM_PYTHON, reason="NAVSIM_V22_PYTHON (a NAVSIM v2.2 venv) not set")


@pytest.fixture(scope="module")
def navsim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, np.ndarray]:
    out = tmp_path_factory.mktemp("navsim_v22") / "navsim.npz"
    script = Path(__file__).with_name("navsim_v22_side.py")
    args = [str(NAVSIM_PYTHON), str(script), str(out)] + ([PRE151] if PRE151 else [])
    subprocess.run(args, check=True, capture_output=True, text=True, timeout=600)
    with np.load(out) as data:
        return dict(data)


@pytest.mark.parametrize("n", [55, 56])
def test_history_comfort_signals_and_flags(navsim: dict[str, np.ndarray], n: int) -> None:
    states = navsim[f"hc{n}_states"]
    signals = comfort_signals_v2(states[..., HEADING], states[..., [AX, AY]], states[..., YAW_RATE],
                                 states[..., YAW_ACCELERATION])
    for name in COMFORT_CHECK_NAMES:
        np.testing.assert_allclose(signals[name], navsim[f"hc{n}_{name}"], atol=1.5e-8, rtol=0, err_msg=name)
    passed, _ = bound_checks(signals)
    np.testing.assert_array_equal(passed, navsim[f"hc{n}_comfortable"])
    assert 0 < passed.all(axis=-1).sum() < len(passed)  # both outcomes occur


def test_extended_comfort_features_rms_and_verdicts(navsim: dict[str, np.ndarray]) -> None:
    current, previous = navsim["ec_current"], navsim["ec_previous"]
    features = extended_comfort_features(current[:, :-5, HEADING], current[:, :-5][..., [AX, AY]])
    for mine, theirs in zip(EC_FEATURES, ("acceleration", "jerk", "yaw_rate", "yaw_accel"), strict=True):
        np.testing.assert_allclose(features[mine], navsim[f"ec_feature_{theirs}"], atol=1.5e-8, rtol=0)
    rms = extended_comfort_rms(current[..., HEADING], current[..., [AX, AY]], previous[..., HEADING],
                               previous[..., [AX, AY]], 0.500012)
    np.testing.assert_allclose(rms, navsim["ec_rms"], atol=1e-9, rtol=0)
    verdicts = extended_comfort_from_rms(rms)
    np.testing.assert_array_equal(verdicts, navsim["ec_ok"].astype(np.float64))
    assert 0 < verdicts.sum() < len(verdicts)


def test_history_resampling(navsim: dict[str, np.ndarray]) -> None:
    start = 0
    for i, length in enumerate(navsim["history_lengths"]):
        expected = navsim["history_arrays"][start:start + length]
        start += length
        history = interpolate_history(navsim["history_frames_us"][i], navsim["history_headings"][i],
                                      navsim["history_accelerations"][i])
        assert len(history) == length
        np.testing.assert_array_equal(history.acceleration, expected[:, [AX, AY]])
        np.testing.assert_allclose(history.headings, expected[:, HEADING], atol=1e-12, rtol=0)
        assert (expected[:, [STEERING, YAW_RATE, YAW_ACCELERATION]] == 0).all()
    assert set(navsim["history_lengths"].tolist()) == {14, 15}


def test_bicycle_yaw_rates(navsim: dict[str, np.ndarray]) -> None:
    states = navsim["bicycle_states"]
    yaw_rate, yaw_acceleration = bicycle_yaw_rates(states[..., VX], states[..., STEERING])
    np.testing.assert_array_equal(yaw_rate, states[..., YAW_RATE])
    np.testing.assert_allclose(yaw_acceleration, states[..., YAW_ACCELERATION], atol=1e-12, rtol=0)


def test_lane_keeping_and_driving_direction(navsim: dict[str, np.ndarray]) -> None:
    polygons = [shapely.box(*bounds) for bounds in navsim["lane_intersections"]]
    centres = navsim["lane_centres"]
    lk, _ = lane_keeping(centres, shapely.LineString([(-50, 0), (200, 0)]), polygons)
    np.testing.assert_array_equal(lk, navsim["lane_lk"])
    ddc, _, _ = driving_direction_v2(centres, navsim["lane_oncoming"], in_intersections(centres, polygons))
    np.testing.assert_array_equal(ddc, navsim["lane_ddc"])


def test_progress_normalisation_and_the_scorers_score(navsim: dict[str, np.ndarray]) -> None:
    for raw, multi, weighted, ep, score in zip(navsim["agg_raw"], navsim["agg_multi"], navsim["agg_weighted"],
                                               navsim["agg_ep"], navsim["agg_score"], strict=True):
        product = multi.prod(axis=0)  # rows NC, DAC, TLC, DDC
        mine = normalised_progress_v2(raw, product)
        np.testing.assert_array_equal(mine, ep)
        assert pairwise_progress_v2(raw[1:], product[1:], raw[0] * product[0])[0] == ep[1]
        rows = scorer_rows(multi[0], multi[1], multi[3], multi[2], mine, weighted[1], weighted[2], weighted[3])
        np.testing.assert_array_equal(rows.pdm_score, score)


@pytest.mark.parametrize(("variant", "mode"), [("tag", HUMAN_FILTER_RECOMPUTE), ("pre151", HUMAN_FILTER_COLUMNS_ONLY),
                                               ("off", HUMAN_FILTER_OFF)])
def test_human_filter_and_final_scores(navsim: dict[str, np.ndarray], variant: str, mode: str) -> None:
    if f"filter_{variant}_score" not in navsim:
        pytest.skip("NAVSIM_PRE151_PDM_SCORE not set")
    for i, (agent, human) in enumerate(zip(navsim["filter_agents"], navsim["filter_humans"], strict=True)):
        rows = apply_human_filter(scorer_rows(*agent[:, None]), scorer_rows(*human[:, None]), mode,
                                  bool(navsim["filter_original"][i]))
        columns = [getattr(rows, name)[0] for name in SUB_METRIC_COLUMNS] + [rows.pdm_score[0]]
        np.testing.assert_array_equal(columns, navsim[f"filter_{variant}_columns"][i])
        assert rows.multiplicative_metrics_prod[0] == navsim[f"filter_{variant}_prod"][i]
        np.testing.assert_array_equal(rows.weighted_metrics[0], navsim[f"filter_{variant}_weighted"][i])
        np.testing.assert_array_equal(final_scores(rows, navsim["filter_ec"][i:i + 1]),
                                      navsim[f"filter_{variant}_score"][i:i + 1])
