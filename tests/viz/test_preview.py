"""Preview elements on a real Viser server: create, update from a plan, remove; pure geometry/colour helpers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import viser
from shapely.geometry import box

from goalflow_core.model.types import PlanParams, PlanResult
from goalflow_viz import colourmaps, palette
from goalflow_viz.geometry import drivable_triangles, outline_segments, trajectory_segments
from goalflow_viz.interactive.preview import (
    AgentsElement,
    DrivableAreaElement,
    PreviewContext,
    PreviewElement,
    PreviewManager,
    TrajectoriesElement,
    VocabularyElement,
    score_colours,
)
from tests.viz.scene_fixture import make_encoding, make_plan_result


@pytest.fixture
def context() -> PreviewContext:
    encoding = make_encoding("tok", vocabulary_size=64)
    boxes = np.array([[10.0, 3.5, 0.8, 4.5, 2.0, 1.6, 0.0], [20.0, -3.5, 0.8, 4.5, 2.0, 1.6, np.pi / 2]])
    return PreviewContext("tok", drivable_triangles(box(-20, -7, 60, 7)), boxes, ("vehicle", "pedestrian"),
                          encoding.goal_scores)


def _exists(server: viser.ViserServer, name: str) -> bool:
    return server.scene.get_handle_by_name(name) is not None


def test_drivable_area_mesh_covers_the_polygon(server: viser.ViserServer, context: PreviewContext) -> None:
    tris = context.drivable_triangles
    a, b = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    area = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum()
    assert area == pytest.approx(80 * 14)
    element = DrivableAreaElement()
    assert element.applies(context) and not element.applies(PreviewContext("empty"))
    element.create(server, context)
    assert element.handle is not None and element.handle.vertices.shape == (3 * len(tris), 3)
    element.update(make_plan_result(), PlanParams())
    element.remove()
    assert not _exists(server, "/preview/drivable_area")


def test_agents_outline_every_box_and_the_ego(server: viser.ViserServer, context: PreviewContext) -> None:
    element = AgentsElement()
    element.create(server, context)
    ego, agents = element.ego, element.agents
    assert agents.points.shape == (2 * 4, 2, 3)  # 2 boxes x 4 edges
    assert ego.points.shape == (4, 2, 3)
    # the second box is rotated 90 degrees: its 4.5 m side runs along y
    ys = agents.points[4:, :, 1]
    # each outline in its class colour, as Rerun's annotation context colours the boxes
    assert np.array_equal(agents.colors[0, 0], palette.agent_colour("vehicle"))
    assert np.array_equal(agents.colors[4, 0], palette.agent_colour("pedestrian"))
    assert ys.max() - ys.min() == pytest.approx(4.5, abs=1e-4)
    element.remove()
    assert not _exists(server, "/preview/agents") and not _exists(server, "/preview/ego")


def test_vocabulary_draws_the_final_score_the_plan_ranked(server: viser.ViserServer,
                                                          context: PreviewContext) -> None:
    element = VocabularyElement()
    element.create(server, context)
    assert element.handle is not None and element.handle.points.shape == (64, 3)
    assert element.handle.points.dtype == np.float32  # float16 would quantise goals by centimetres
    assert np.array_equal(element.handle.colors, score_colours(context.goal_scores.final_score))
    ranked = np.linspace(-3.0, 1.0, 64).astype(np.float32)  # what a plan under other weights ranked
    result = dataclasses.replace(make_plan_result(), goal_final_score=ranked)
    element.update(result, PlanParams(distance_weight=5.0, dac_weight=0.0, progress_weight=0.0))
    assert np.array_equal(element.handle.colors, score_colours(ranked))
    element.update(dataclasses.replace(result, goal_final_score=ranked[::-1].copy()),
                   PlanParams(distance_weight=5.0, dac_weight=0.0, progress_weight=0.0, sigma=0.3))
    assert np.array_equal(element.handle.colors, score_colours(ranked))  # same weights: the colours stay
    element.remove()
    assert not _exists(server, "/preview/vocabulary")


def test_trajectories_follow_the_plan_and_hide_the_shadow(server: viser.ViserServer,
                                                         context: PreviewContext) -> None:
    element = TrajectoriesElement()
    element.create(server, context)
    result = make_plan_result(num_samples=6)
    element.update(result, result.params)
    lines = element.lines
    assert lines["samples"].points.shape == (6 * 8, 2, 3)
    assert np.allclose(lines["chosen"].points[-1, 1, :2], result.chosen[-1, :2])
    assert np.allclose(lines["output"].points[-1, 1, :2], result.output[-1, :2])
    assert lines["shadow"].visible
    assert element.goal is not None and tuple(element.goal.position[:2]) == pytest.approx((31.0, 0.5))
    no_shadow = make_plan_result(num_samples=10, shadow=False)
    no_shadow = dataclasses.replace(no_shadow, goal_xy=None)
    element.update(no_shadow, no_shadow.params)
    assert element.lines["samples"].points.shape == (10 * 8, 2, 3)  # a new sample count rebuilds the node
    assert not element.lines["shadow"].visible and not element.goal.visible
    element.remove()
    assert not _exists(server, "/preview/trajectories/samples")


class _Broken(PreviewElement):
    name = "broken"

    def create(self, server: viser.ViserServer, context: PreviewContext) -> None:
        pass

    def update(self, result: PlanResult, params: PlanParams) -> None:
        raise RuntimeError("no data")

    def remove(self) -> None:
        pass


def test_manager_registers_what_exists_and_isolates_failures(server: viser.ViserServer) -> None:
    trajectories = TrajectoriesElement()
    manager = PreviewManager(server, [DrivableAreaElement(), VocabularyElement(), _Broken(), trajectories])
    manager.set_scene(PreviewContext("no_map_no_goals"))
    assert [e.name for e in manager.active] == ["broken", "trajectories"]
    manager.update(make_plan_result())
    assert manager.errors == ["preview broken update: RuntimeError: no data"]
    assert "samples" in trajectories.lines  # the element after the broken one still drew
    manager.clear()
    assert manager.active == [] and not _exists(server, "/preview/trajectories/samples")


def test_pure_helpers() -> None:
    colours = score_colours(np.array([0.0, 0.5, 1.0, np.nan]))
    assert colours.dtype == np.uint8 and colours.shape == (4, 3)
    low, high = colourmaps.colourmap_unit(np.array([0.0, 1.0]), palette.SCORE_COLOURMAP)[:, :3]
    assert tuple(colours[0]) == tuple(low) and tuple(colours[2]) == tuple(high)  # the score maps' own ends
    segs = trajectory_segments(np.array([[1.0, 0.0, 0.0], [2.0, 1.0, 0.0]]), z=0.5)
    assert np.allclose(segs, [[[0, 0, 0.5], [1, 0, 0.5]], [[1, 0, 0.5], [2, 1, 0.5]]])
    square = outline_segments(np.array([[[0, 0], [1, 0], [1, 1], [0, 1]]]), z=0.0)
    assert square.shape == (4, 2, 3) and np.allclose(square[-1, 1], [0, 0, 0])
