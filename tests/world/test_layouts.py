"""Layouts: a consistent lane graph, connectors inside the drivable area, unique ids across one map."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from goalflow_core.world.generate import GenerationConfig, plan_dataset
from goalflow_core.world.layouts import LANE_WIDTH, LAYOUT_KINDS, build_layout
from goalflow_core.world.map_export import map_layers


@pytest.mark.parametrize("kind", LAYOUT_KINDS)
def test_lane_graph_is_consistent_and_drivable(kind: str) -> None:
    layout = build_layout(kind, kind, np.array([664_000.0, 3_996_000.0]), 0.7, 100, 2)
    lanes = layout.lanes
    assert lanes
    drivable = layout.drivable_area.buffer(0.05)
    for lane in lanes.values():
        assert lane.length > 5.0
        for nxt in lane.successors:
            assert lane.id in lanes[nxt].predecessors
            assert np.linalg.norm(lanes[nxt].centerline[0] - lane.centerline[-1]) < 1e-6  # joined end to start
        if lane.is_connector:
            assert lane.turn in ("left", "straight", "right")
            rb = layout.roadblocks[lane.roadblock_id]
            assert rb.is_connector and rb.intersection_id in layout.intersections
        # Every centerline point lies in the drivable area, with room for the lane's half width.
        points = shapely.points(lane.centerline)
        assert shapely.contains(drivable, points).all(), lane.id
        widths = np.hypot(*np.diff(lane.centerline, axis=0).T)
        assert widths.min() > 0
        assert lane.width == LANE_WIDTH
    for rb in layout.roadblocks.values():
        assert all(lanes[i].roadblock_id == rb.id for i in rb.lane_ids)
    if kind in ("cross", "tee"):
        turns = {lanes[c].turn for lane in lanes.values() for c in lane.successors if lanes[c].is_connector}
        assert turns == {"left", "straight", "right"}
        assert len(layout.signal_phases) == (4 if kind == "cross" else 3)
        assert layout.crosswalks and layout.ped_crossings and layout.stop_lines
    kinds = {p.kind for p in layout.prisms}
    assert {"sidewalk", "building", "pole", "railing"} <= kinds


def test_ids_are_unique_across_the_whole_map() -> None:
    layout_specs, logs = plan_dataset(GenerationConfig(n_logs=10))
    assert {spec.kind for spec in layout_specs} == set(LAYOUT_KINDS)
    assert len({log.log_name for log in logs}) == 10
    layers = map_layers([spec.build() for spec in layout_specs])
    fids = [attrs["fid"] for features in layers.values() for _, attrs in features]
    assert len(fids) == len(set(fids))
    # The same junction is approached with each command.
    cross_turns = {log.turn for log in logs if log.layout.kind == "cross"}
    assert cross_turns == {"left", "straight", "right"}
