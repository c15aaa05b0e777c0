"""Goal-point DAC labels (GoalFlow's shadow vehicle) on a known polygon and on the scenario GPKG."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import box

from goalflow_core.data.map_types import MapPatch
from goalflow_core.errors import InvalidParameter
from goalflow_core.metrics import goal_dac_labels


def test_labels_on_a_known_rectangle() -> None:
    # Drivable [0, 20] x [-5, 5]; the Pacifica spans x - 1.127 .. x + 4.049 and y +- 1.1485 around the rear axle.
    area = box(0.0, -5.0, 20.0, 5.0)
    goals = np.array([
        [5.0, 0.0, 0.0],        # fully inside -> 1
        [17.0, 0.0, 0.0],       # front at 21.05 -> 0
        [10.0, 3.5, 0.0],       # left side at 4.65 -> 1
        [10.0, 4.0, 0.0],       # left side at 5.15 -> 0
        [10.0, 0.0, np.pi / 2],  # turned left: front at y 4.05 -> 1
        [10.0, 2.0, np.pi / 2],  # front at y 6.05 -> 0
        [1.0, 0.0, 0.0],        # rear bumper at -0.127 -> 0
        [1.2, 0.0, 0.0],        # rear bumper at 0.073 -> 1
    ])
    assert goal_dac_labels(goals, area).tolist() == [1, 0, 1, 0, 1, 0, 0, 1]


def test_labels_on_the_scenario_map(scenario_patch: MapPatch) -> None:
    goals = np.array([
        [20.0, 0.0, 0.0],     # ego lane -> 1
        [20.0, -6.0, 0.0],    # right of the road -> 0
        [20.0, 5.0, np.pi],   # oncoming roadblock: DAC ignores direction -> 1
        [50.0, 6.0, 0.0],     # intersection -> 1
        [80.0, 5.0, 0.0],     # beyond the intersection the road ends at y = 1.75 -> 0
    ])
    assert goal_dac_labels(goals, scenario_patch).tolist() == [1, 0, 1, 1, 0]


def test_8192_goals_are_vectorised() -> None:
    rng = np.random.default_rng(0)
    goals = np.column_stack([rng.uniform(-10, 30, 8192), rng.uniform(-10, 10, 8192), rng.uniform(-3, 3, 8192)])
    area = box(0.0, -5.0, 20.0, 5.0)
    labels = goal_dac_labels(goals, area)
    assert labels.shape == (8192,) and set(np.unique(labels)) == {0.0, 1.0}
    # Every goal whose centre is outside the rectangle must be 0 (spot check of the vectorised path).
    assert labels[(goals[:, 0] < 0) | (goals[:, 0] > 20) | (np.abs(goals[:, 1]) > 5)].max() == 0.0


def test_bad_goal_shape_is_rejected() -> None:
    with pytest.raises(InvalidParameter, match="goal poses"):
        goal_dac_labels(np.zeros((5, 2)), box(0, 0, 1, 1))
