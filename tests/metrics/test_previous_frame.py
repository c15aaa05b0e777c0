"""EC's previous frame (issue 25): the predecessor token of a split, and its plan paired row by row."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.data.types import Scene
from goalflow_core.errors import SceneNotFound
from goalflow_core.metrics.pdm import MetricsConfig, PreviousPlan
from goalflow_core.metrics.previous_frame import previous_frame_of
from goalflow_core.metrics.scoring import build_scoring_context, score_plan
from goalflow_core.metrics.states import compute_states

V22 = MetricsConfig(version="v2.2", human_filter="off")


@pytest.fixture(scope="module")
def every_frame(small_split) -> NavsimDataset:
    data_root, split, maps_root = small_split
    return NavsimDataset(data_root, split, maps_root=maps_root, scene_filter=SceneFilter(frame_interval=1))


def test_the_predecessor_is_the_scene_half_a_second_earlier_in_the_same_log(every_frame):
    rows = {row.token: row for row in every_frame.index_rows()}
    paired = 0
    for token, row in rows.items():
        previous = every_frame.previous_token(token)
        if previous is None:
            earlier = [r for r in rows.values() if r.log_name == row.log_name and r.timestamp_us < row.timestamp_us]
            assert earlier == [], f"{token} has earlier scenes in its log but no predecessor"
            continue
        paired += 1
        assert rows[previous].log_name == row.log_name  # on an every-frame split it is a scene of the split
        assert abs(row.timestamp_us - rows[previous].timestamp_us - 500_000) <= 50_000
    assert 0 < paired < len(rows)  # each log's first scene has none
    with pytest.raises(SceneNotFound):
        every_frame.previous_token("not-a-token")


def test_a_strided_split_still_pairs_a_scene_with_the_frame_before_it(small_split, every_frame):
    data_root, split, maps_root = small_split
    strided = NavsimDataset(data_root, split, maps_root=maps_root, scene_filter=SceneFilter(frame_interval=2))
    token = next(t for t in strided.tokens() if every_frame.previous_token(t) is not None)
    previous = strided.previous_token(token)
    assert previous == every_frame.previous_token(token) and previous not in strided
    scene = strided.load_previous_scene(token)
    assert scene is not None and scene.token == previous
    assert scene.current_frame.timestamp_us == every_frame.load_scene(previous).current_frame.timestamp_us


def _named(scene: Scene) -> dict[str, np.ndarray]:
    human = scene.future_trajectory(8).astype(np.float64)
    drift = human.copy()
    drift[:, 1] += 1.5 * np.sin(np.linspace(0.5, 4.0, 8) * np.pi / 2)  # a weave: its yaw rate is not the human's
    return {"output": drift, "human": human}


def test_each_named_row_meets_its_own_previous_trajectory_and_samples_meet_the_output(every_frame):
    token = next(t for t in every_frame.tokens() if every_frame.previous_token(t) is not None)
    scene = every_frame.load_scene(token)
    previous = previous_frame_of(every_frame, scene, _named)
    assert previous is not None and previous.token == every_frame.previous_token(token)
    assert previous.interval_s == pytest.approx(0.5, abs=0.05)
    context = build_scoring_context(scene, V22)
    named = _named(scene)
    samples = np.stack([named["human"], named["output"]])
    scores = score_plan(context, named, samples, previous_frame=previous)

    before = every_frame.load_previous_scene(token)
    ego = before.current_frame.ego
    states = compute_states(np.stack([previous.trajectories["output"], previous.trajectories["human"]]),
                            ego.velocity_ego, ego.acceleration_ego, V22.state_mode)
    for name, row in (("output", 0), ("human", 1)):
        alone = PreviousPlan.of(states, row, previous.interval_s)
        expected = score_plan(context, {name: named[name]}, previous_plan=alone).row(name)["ec"]
        assert scores.row(name)["ec"] == expected
    against_output = PreviousPlan.of(states, 0, previous.interval_s)
    # the pairing matters: the human is consistent with the previous human, not with the previous (weaving) output
    assert scores.row("human")["ec"] == 1.0
    assert score_plan(context, {"human": named["human"]}, previous_plan=against_output).row("human")["ec"] == 0.0
    for i in range(2):
        expected = score_plan(context, {"s": samples[i]}, previous_plan=against_output).row("s")["ec"]
        assert scores.scores.ec[i] == expected
    assert not np.isnan(scores.scores.ec).any()
    assert np.isnan(score_plan(context, named).row("output")["ec"])  # no previous frame: EC is NaN


def test_the_first_scene_of_a_log_has_no_previous_frame(every_frame):
    token = next(t for t in every_frame.tokens() if every_frame.previous_token(t) is None)
    assert previous_frame_of(every_frame, every_frame.load_scene(token), _named) is None
