"""Training targets: future poses, the BEV semantic map (pixel mapping, classes, painting order), agent boxes."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString, Polygon, box

from goalflow_core.data.map_types import LaneElement, MapPatch
from goalflow_core.errors import GoalflowError
from goalflow_core.model.features import FeatureConfig
from goalflow_core.model.targets import (
    BEV_CENTERLINE,
    BEV_PEDESTRIANS,
    BEV_ROAD,
    BEV_STATIC,
    BEV_VEHICLES,
    BEV_WALKWAYS,
    agent_box_targets,
    bev_semantic_map,
    build_targets,
    future_poses,
    pixel_of,
)
from tests.model.feature_scenes import annotations, straight_scene

CFG = FeatureConfig.official()


def _lane(lane_id: str, polygon: Polygon, baseline: LineString, connector: bool = False) -> LaneElement:
    return LaneElement(id=lane_id, roadblock_id="rb", polygon=polygon, baseline=baseline, is_connector=connector)


def _patch(**kwargs) -> MapPatch:
    return MapPatch(location="us-nv-las-vegas-strip", radius=50.0, **kwargs)


def test_future_poses_are_local_and_half_a_second_apart() -> None:
    scene = straight_scene(current_pose=(100.0, 200.0, 0.3), step_m=2.0, num_future=11)
    poses = future_poses(scene, 11)
    assert poses.shape == (11, 3) and poses.dtype == np.float32
    np.testing.assert_allclose(poses[:, 0], 2.0 * np.arange(1, 12), atol=1e-4)
    np.testing.assert_allclose(poses[:, 1:], 0.0, atol=1e-4)
    with pytest.raises(GoalflowError, match="future frames"):
        future_poses(straight_scene(num_future=4), 11)


def test_pixel_mapping_x_is_row_and_y_left_is_larger_column() -> None:
    assert pixel_of(0.0, 0.0, CFG) == (0, 128)
    assert pixel_of(10.0, 0.0, CFG) == (40, 128)
    assert pixel_of(0.0, 5.0, CFG) == (0, 148)  # left -> larger column
    assert pixel_of(0.0, -5.0, CFG) == (0, 108)
    assert pixel_of(31.9, -31.9, CFG) == (127, 0)
    assert pixel_of(-0.1, 0.0, CFG) == (0, 128)  # truncation toward zero (official astype(int32))


def test_lane_rectangle_fills_the_expected_pixels() -> None:
    lane = _lane("1", box(4.0, -2.0, 8.0, 2.0), LineString([(100.0, 100.0), (101.0, 100.0)]))
    semantic = bev_semantic_map(_patch(lanes=(lane,)), annotations([]), CFG)
    assert semantic.shape == (128, 256) and semantic.dtype == np.int64
    # x 4..8 m -> rows 16..32, y -2..2 m -> columns 120..136; fillPoly includes the boundary pixels.
    assert (semantic[16:33, 120:137] == BEV_ROAD).all()
    assert semantic.sum() == 17 * 17 * BEV_ROAD
    # A lane on the left (y 4..6 m) lands at larger columns.
    left = bev_semantic_map(_patch(lanes=(_lane("2", box(4.0, 4.0, 8.0, 6.0), LineString()),)), annotations([]), CFG)
    rows, cols = np.nonzero(left)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (16, 32, 144, 152)


def test_centerline_is_drawn_three_pixels_wide_along_x() -> None:
    connector = _lane("c", box(0.0, -20.0, 1.0, -19.0), LineString([(2.0, 0.0), (30.0, 0.0)]), connector=True)
    semantic = bev_semantic_map(_patch(lanes=(connector,)), annotations([]), CFG)
    # Connector polygons are not road; their baselines are centerlines (official LANE + LANE_CONNECTOR).
    assert not (semantic == BEV_ROAD).any()
    assert (semantic[8:121, 127:130] == BEV_CENTERLINE).all()
    assert not semantic[:, 126].any() and not semantic[:, 130].any()
    assert not semantic[123:, :].any() and not semantic[:6, :].any()


def test_boxes_are_painted_by_class_and_bicycles_are_not() -> None:
    ann = annotations(
        [
            ("vehicle", (20.0, 10.0, 0.0, 4.0, 2.0, 1.5, 0.0)),  # rows 72..88, columns 164..172
            ("bicycle", (20.0, -10.0, 0.0, 2.0, 1.0, 1.5, 0.0)),
            ("traffic_cone", (10.0, -10.0, 0.0, 1.0, 1.0, 1.0, 0.0)),
            ("pedestrian", (5.0, 0.0, 0.0, 1.0, 1.0, 1.8, 0.0)),
        ]
    )
    semantic = bev_semantic_map(None, ann, CFG)
    assert (semantic[72:89, 164:173] == BEV_VEHICLES).all()
    assert (semantic == BEV_VEHICLES).sum() == 17 * 9
    assert semantic[pixel_of(20.0, -10.0, CFG)] == 0  # bicycle
    assert semantic[pixel_of(10.0, -10.0, CFG)] == BEV_STATIC
    assert semantic[pixel_of(5.0, 0.0, CFG)] == BEV_PEDESTRIANS
    # A box rotated by 90 degrees swaps its extent between rows and columns.
    rotated = bev_semantic_map(None, annotations([("vehicle", (20.0, 10.0, 0.0, 4.0, 2.0, 1.5, np.pi / 2))]), CFG)
    rows, cols = np.nonzero(rotated)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (76, 84, 160, 176)


def test_painting_order_later_classes_overwrite_earlier() -> None:
    lane = _lane("1", box(0.0, -8.0, 30.0, 8.0), LineString([(0.0, 0.0), (30.0, 0.0)]))
    walkway = box(10.0, -8.0, 30.0, -4.0)
    ann = annotations(
        [
            ("generic_object", (20.0, 0.0, 0.0, 6.0, 6.0, 1.0, 0.0)),  # over the centerline
            ("vehicle", (20.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0)),  # over the static object
            ("pedestrian", (20.0, 0.0, 0.0, 1.0, 1.0, 1.8, 0.0)),  # over the vehicle
        ]
    )
    semantic = bev_semantic_map(_patch(lanes=(lane,), walkways={"w": walkway}), ann, CFG)
    assert semantic[pixel_of(5.0, 5.0, CFG)] == BEV_ROAD
    assert semantic[pixel_of(20.0, -6.0, CFG)] == BEV_WALKWAYS  # walkway over road
    assert semantic[pixel_of(5.0, 0.0, CFG)] == BEV_CENTERLINE  # centerline over road
    assert semantic[pixel_of(20.0, 2.5, CFG)] == BEV_STATIC  # static object over the road
    assert semantic[pixel_of(21.5, 0.0, CFG)] == BEV_VEHICLES  # vehicle over static object and centerline
    assert semantic[pixel_of(20.0, 0.0, CFG)] == BEV_PEDESTRIANS
    assert semantic[pixel_of(5.0, 20.0, CFG)] == 0


def test_intersections_are_road_and_the_official_query_square_drops_far_corners() -> None:
    corner = box(29.0, 29.0, 31.0, 31.0)
    patch = _patch(intersections={"i": corner}, walkways={"w": box(2.0, -1.0, 3.0, 1.0)})
    aligned = bev_semantic_map(patch, annotations([]), CFG, ego_heading=0.0)
    assert aligned[pixel_of(30.0, 30.0, CFG)] == BEV_ROAD
    # At a 45 degree heading the global-axis-aligned +-32 m query square is a diamond |x| + |y| <= 45.3 m in the
    # ego frame: the corner at (30, 30) is not queried, the walkway near the ego still is.
    diagonal = bev_semantic_map(patch, annotations([]), CFG, ego_heading=np.pi / 4)
    assert diagonal[pixel_of(30.0, 30.0, CFG)] == 0
    assert diagonal[pixel_of(2.5, 0.0, CFG)] == BEV_WALKWAYS


def test_agent_targets_filter_sort_and_pad() -> None:
    ann = annotations(
        [
            ("vehicle", (10.0, 0.0, 0.0, 4.5, 2.0, 1.5, 0.5)),
            ("pedestrian", (1.0, 0.0, 0.0, 0.5, 0.5, 1.8, 0.0)),
            ("vehicle", (33.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0)),  # outside the grid
            ("vehicle", (32.0, -32.0, 0.0, 5.0, 2.5, 1.5, -1.0)),  # on the edge: inside (inclusive)
            ("vehicle", (-3.0, 4.0, 0.0, 4.0, 1.8, 1.5, 3.0)),  # distance 5
        ]
    )
    states, labels = agent_box_targets(ann, CFG)
    assert states.shape == (30, 5) and states.dtype == np.float32
    assert labels.shape == (30,) and labels.dtype == bool
    np.testing.assert_array_equal(labels, np.arange(30) < 3)
    np.testing.assert_allclose(
        states[:3],
        [[-3.0, 4.0, 3.0, 4.0, 1.8], [10.0, 0.0, 0.5, 4.5, 2.0], [32.0, -32.0, -1.0, 5.0, 2.5]],
        rtol=1e-6,
    )
    assert not states[3:].any()


def test_agent_targets_keep_the_nearest_thirty() -> None:
    ann = annotations([("vehicle", (float(d), 0.0, 0.0, 4.0, 2.0, 1.5, 0.0)) for d in range(35, 0, -1)])
    states, labels = agent_box_targets(ann, CFG)
    assert labels.all()
    np.testing.assert_array_equal(states[:, 0], np.arange(1, 31, dtype=np.float32))
    empty_states, empty_labels = agent_box_targets(annotations([]), CFG)
    assert not empty_states.any() and not empty_labels.any()


def test_build_targets_uses_the_current_frame_only() -> None:
    vehicle = ("vehicle", (15.0, -3.0, 0.0, 4.0, 2.0, 1.5, 0.0))
    scene = straight_scene(current_pose=(50.0, -20.0, 0.0), step_m=1.5, current_annotations=annotations([vehicle]))
    lane = _lane("1", box(0.0, -6.0, 32.0, 6.0), LineString([(0.0, 0.0), (32.0, 0.0)]))
    targets = build_targets(scene, CFG, _patch(lanes=(lane,)))
    assert targets.has_map
    assert targets.trajectory.shape == (11, 3)
    np.testing.assert_allclose(targets.goal, [12.0, 0.0, 0.0], atol=1e-4)  # pose 7 = 4 s = 8 steps of 1.5 m
    np.testing.assert_array_equal(targets.agent_labels, np.arange(30) < 1)
    np.testing.assert_allclose(targets.agent_states[0], [15.0, -3.0, 0.0, 4.0, 2.0])
    assert targets.bev_semantic_map[pixel_of(15.0, -3.0, CFG)] == BEV_VEHICLES
    # The decoy vehicle of the other frames (at x = 3 m) is not painted: there the lane's centerline shows.
    assert targets.bev_semantic_map[pixel_of(3.0, 0.0, CFG)] == BEV_CENTERLINE
    short = build_targets(straight_scene(num_future=4), CFG, None)
    assert short.trajectory is None and short.goal is None and not short.has_map
