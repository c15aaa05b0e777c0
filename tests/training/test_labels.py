"""Distance-score targets and DAC labels against hand-computed values; the release's label file format."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from shapely.geometry import box

from goalflow_core.data.map_types import MapPatch
from goalflow_core.errors import CorruptLogError
from goalflow_core.model.goal import imitation_target
from goalflow_core.training.labels import (
    cached_dac_labels,
    dac_label_path,
    dac_labels_for_patch,
    distance_score_targets,
    load_dac_labels,
    squared_goal_distances,
)


def test_distance_targets_match_hand_computed_softmax_of_squared_3d_distance() -> None:
    vocab = np.array([[10.0, 0.0, 0.0], [11.0, 0.0, 0.0], [10.0, 1.0, 1.0]])
    gt = np.array([10.0, 0.0, 0.5])
    d2 = squared_goal_distances(gt, vocab)
    np.testing.assert_allclose(d2, [0.25, 1.25, 1.25])  # heading counts, squared, unscaled
    w = np.exp([-0.25, -1.25, -1.25])
    np.testing.assert_allclose(distance_score_targets(gt, vocab), w / w.sum(), rtol=1e-12)
    # identical to the model's training target (the release formula in torch)
    torch_target = imitation_target(torch.tensor(gt[None], dtype=torch.float64), torch.tensor(vocab))
    np.testing.assert_allclose(torch_target[0].numpy(), w / w.sum(), rtol=1e-12)


def test_distance_targets_are_stable_far_from_every_point() -> None:
    target = distance_score_targets(np.array([500.0, 0.0, 0.0]), np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    assert np.isfinite(target).all() and target[1] == pytest.approx(1.0)


def _road_patch() -> MapPatch:
    road = box(-10.0, -4.0, 60.0, 4.0)  # 8 m wide road along x
    return MapPatch(location="test", radius=64.0, roadblocks={"1": road}, drivable_area=road)


def test_dac_labels_place_the_pacifica_footprint_at_each_pose() -> None:
    vocab = np.array([
        [20.0, 0.0, 0.0],           # centred on the road
        [20.0, 3.5, 0.0],           # rear axle inside, left side at y = 3.5 + 1.15 > 4
        [20.0, 0.0, math.pi / 2],   # across the road: the front bumper is 4.049 m ahead of the axle, y > 4
        [80.0, 0.0, 0.0],           # beyond the road end
        [58.0, 0.0, 0.0],           # rear axle inside, front overhang past x = 60
    ])
    labels = dac_labels_for_patch(vocab, _road_patch())
    assert labels.dtype == np.float64
    np.testing.assert_array_equal(labels, [1.0, 0.0, 0.0, 0.0, 0.0])
    shifted = dac_labels_for_patch(np.array([[20.0, -0.2, math.pi / 2]]), _road_patch())
    assert shifted[0] == 1.0  # 0.2 m back across the road the whole footprint fits (y in [-1.327, 3.849])


def test_dac_labels_cache_uses_the_release_file_format(tmp_path) -> None:
    vocab = np.array([[20.0, 0.0, 0.0], [80.0, 0.0, 0.0]])
    labels = cached_dac_labels(tmp_path, "tok1", vocab, _road_patch())
    np.testing.assert_array_equal(labels, [1.0, 0.0])
    path = dac_label_path(tmp_path, "tok1")
    assert path.name == "tok1.gz.npz"
    with np.load(path) as blob:
        assert list(blob.keys()) == ["array1"] and blob["array1"].dtype == np.float64
    # a cache hit does not need the map any more
    np.testing.assert_array_equal(cached_dac_labels(tmp_path, "tok1", vocab, None), [1.0, 0.0])
    assert load_dac_labels(tmp_path, "missing") is None
    with pytest.raises(CorruptLogError, match="expected"):
        load_dac_labels(tmp_path, "tok1", size=3)
