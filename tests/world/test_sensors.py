"""Cameras and LiDAR agree with the geometry: a car lands on pixels of its colour, LiDAR points lie on its
surfaces and on the curb, and the road edge shows above GoalFlow's 0.2 m split."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.world import polyline as pl
from goalflow_core.world.layouts import CURB_HEIGHT, LANE_WIDTH, SHOULDER_WIDTH, Layout, build_layout
from goalflow_core.world.lidar import cast_lidar, clip_rays_2d
from goalflow_core.world.render import camera_from_ego, clip_near, project_points, render_camera
from goalflow_core.world.rig import LidarConfig, camera_rig, image_size_for_width
from goalflow_core.world.scene import StaticScenery, agent_prisms, frame_geometry
from goalflow_core.world.traffic import Agent, make_static

RED = (196, 30, 36)


@pytest.fixture(scope="module")
def straight() -> Layout:
    return build_layout("straight", "straight-test", np.array([664_200.0, 3_996_400.0]), 0.4, 1000, 5)


def _ego_and_car(layout: Layout, lane_index: int = 1, ahead: float = 14.0) -> tuple[np.ndarray, Agent]:
    lane = next(lane for lane in layout.lanes.values() if lane.roadblock_id == min(
        rb.id for rb in layout.roadblocks.values()) and lane.lane_index == lane_index)
    ego = pl.interpolate_pose(lane.centerline, lane.cum, 60.0)
    car_pose = pl.interpolate_pose(lane.centerline, lane.cum, 60.0 + ahead)
    car = make_static("c" * 16, "parked", car_pose, np.random.default_rng(0))
    car.color = RED
    car.size = np.array([4.6, 1.9, 1.5])
    return ego, car


def test_projected_box_centre_has_the_agents_colour(straight: Layout) -> None:
    ego, car = _ego_and_car(straight)
    geometry = frame_geometry(StaticScenery.of(straight), [car], ego)
    rig = camera_rig(320)
    w, h = image_size_for_width(320)
    image = render_camera(geometry, rig["CAM_F0"], w, h)
    centre_ego = np.array([14.0, 0.0, car.size[2] / 2])
    uv = project_points(camera_from_ego(centre_ego, rig["CAM_F0"]), rig["CAM_F0"].intrinsics)
    u, v = int(uv[0]), int(uv[1])
    assert 0 <= u < w and 0 <= v < h
    pixel = image[v, u].astype(float)
    colour = np.array(RED, dtype=float)
    cosine = pixel @ colour / (np.linalg.norm(pixel) * np.linalg.norm(colour))
    assert cosine > 0.99, (pixel, colour)
    # The same pixel without the car is asphalt-grey, not red.
    empty = render_camera(frame_geometry(StaticScenery.of(straight), [], ego), rig["CAM_F0"], w, h)[v, u]
    assert abs(int(empty[0]) - int(empty[2])) < 20
    # The rear camera does not see the car.
    back = render_camera(geometry, rig["CAM_B0"], w, h)
    assert not np.any((back[..., 0] > 150) & (back[..., 1] < 60) & (back[..., 2] < 60))


def _distance_to_box_surface(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    inside = np.all((points >= lo) & (points <= hi), axis=1)
    outside = np.linalg.norm(np.maximum(np.maximum(lo - points, points - hi), 0.0), axis=1)
    depth = np.minimum(points - lo, hi - points).min(axis=1)
    return np.where(inside, depth, outside)


def test_lidar_points_lie_on_the_car_surfaces_and_on_the_curb(straight: Layout) -> None:
    ego, car = _ego_and_car(straight, lane_index=2, ahead=12.0)
    geometry = frame_geometry(StaticScenery.of(straight), [car], ego)
    points = cast_lidar(geometry, LidarConfig(), np.random.default_rng(0))
    xyz = points[:, :3].astype(np.float64)
    # The car's box in the ego frame (road straight, yaw 0): x 12 +- 2.3, y +- 0.95, z 0..1.5.
    box_lo, box_hi = np.array([12.0 - 2.3, -0.95, 0.0]), np.array([12.0 + 2.3, 0.95, 1.5])
    in_box = np.all((xyz >= box_lo - 0.15) & (xyz <= box_hi + 0.15), axis=1) & (xyz[:, 2] > 0.1)
    assert in_box.sum() > 30
    # Every such point is on the surface of one of the car's prisms (body, cabin, undercarriage), within noise.
    dists = []
    for prism in agent_prisms(car):
        local = _local(prism.footprint, ego)
        lo = np.array([local[:, 0].min(), local[:, 1].min(), prism.z_min])
        hi = np.array([local[:, 0].max(), local[:, 1].max(), prism.z_max])
        dists.append(_distance_to_box_surface(xyz[in_box], lo, hi))
    assert np.min(dists, axis=0).max() < 0.12
    # Nothing is seen through the car: its ground shadow (beyond its front face, below its roof line) is empty.
    shadow = (xyz[:, 0] > 12.0 + 2.3 + 0.2) & (np.abs(xyz[:, 1]) < 0.5) & (xyz[:, 0] < 30) & (xyz[:, 2] < 0.5)
    assert shadow.sum() == 0
    # The right curb: ego in the rightmost of 3 lanes -> curb half a lane and the shoulder to the right.
    curb_y = -0.5 * LANE_WIDTH - SHOULDER_WIDTH
    near = np.abs(xyz[:, 0] - 10.0) < 25.0
    face = near & (np.abs(xyz[:, 1] - curb_y) < 0.12) & (xyz[:, 2] > 0.03) & (xyz[:, 2] < CURB_HEIGHT + 0.05)
    assert face.sum() >= 5
    top = near & (xyz[:, 1] < curb_y - 0.3) & (xyz[:, 1] > curb_y - 3.0) & (np.abs(xyz[:, 2] - CURB_HEIGHT) < 0.06)
    assert top.sum() >= 20
    # The road edge stands out above 0.2 m (railing or bollards 0.35-0.4 m behind the curb), on both sides.
    right_edge = near & (np.abs(xyz[:, 1] - (curb_y - 0.4)) < 0.3) & (xyz[:, 2] > 0.2)
    left_curb_y = 2.5 * LANE_WIDTH + 2 * LANE_WIDTH + SHOULDER_WIDTH  # 2 oncoming lanes left of the 3 forward ones
    left_edge = near & (np.abs(xyz[:, 1] - (left_curb_y + 0.4)) < 0.3) & (xyz[:, 2] > 0.2)
    assert right_edge.sum() >= 10 and left_edge.sum() >= 10
    assert not np.any((xyz[:, 2] > 0.2) & (np.abs(xyz[:, 1]) < 1.4) & (xyz[:, 0] > 0) & (xyz[:, 0] < 9.5))  # free lane


def _local(ring: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = ring - pose[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def test_cyrus_beck_and_near_clipping_are_exact() -> None:
    square = np.array([[[1.0, -1.0], [3.0, -1.0], [3.0, 1.0], [1.0, 1.0]]])
    t_in, t_out = clip_rays_2d(square, np.zeros(2), np.array([[1.0, 0.0]]))
    assert t_in[0] == pytest.approx(1.0) and t_out[0] == pytest.approx(3.0)
    t_in, t_out = clip_rays_2d(square, np.zeros(2), np.array([[0.0, 1.0]]))
    assert t_in[0] > t_out[0]  # miss
    tri = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 1.0], [-1.0, 0.0, 1.0]])
    clipped = clip_near(tri, 0.5)
    assert clipped[:, 2].min() == pytest.approx(0.5) and len(clipped) == 4


def test_written_boxes_project_onto_their_colour_in_the_written_jpeg(world_split) -> None:  # noqa: ANN001
    """Read back through the reader: the nearest vehicles' box centres land on pixels of their body colour."""
    from goalflow_core.data.openscene import NavsimDataset
    from goalflow_core.data.scene_filter import SceneFilter
    from goalflow_core.world.generate import setup_scenario

    spec = world_split.logs[0]
    colours = {a.token: np.array(a.color, float) for a in setup_scenario(spec.layout.build(), spec).agents}
    dataset = NavsimDataset(world_split.root, "demo", scene_filter=SceneFilter(1, 0, frame_interval=1),
                            use_index_cache=False)
    checked = 0
    for token in dataset.tokens():
        frame = dataset.load_scene(token, with_map=False).current_frame
        cam = frame.cameras["CAM_F0"]
        image = cam.load_image().astype(float)
        h, w = image.shape[:2]
        ann = frame.annotations
        centres = ann.boxes_ego[:, :3]
        p_cam = (centres - cam.ego_from_camera_translation) @ cam.ego_from_camera_rotation
        uv = (p_cam @ cam.intrinsics.T)[:, :2] / np.maximum(p_cam[:, 2:3], 1e-3)
        visible = (p_cam[:, 2] > 3.0) & (uv[:, 0] > 2) & (uv[:, 0] < w - 3) & (uv[:, 1] > 2) & (uv[:, 1] < h - 3)
        order = [i for i in np.argsort(p_cam[:, 2]) if visible[i]]
        if not order or ann.names[order[0]] != "vehicle" or p_cam[order[0], 2] > 40.0:
            continue
        i = order[0]  # the nearest object in view cannot be hidden by another agent
        u, v = int(round(uv[i, 0])), int(round(uv[i, 1]))
        patch = np.median(image[v - 1 : v + 2, u - 1 : u + 2].reshape(-1, 3), axis=0)
        colour = colours[ann.track_tokens[i]]
        cosine = patch @ colour / (np.linalg.norm(patch) * np.linalg.norm(colour) + 1e-9)
        brightness = np.linalg.norm(patch) / np.linalg.norm(colour)  # shading keeps 0.55-1.0 of the paint
        assert cosine > 0.97 and 0.45 < brightness < 1.15, (token, patch, colour)
        checked += 1
    assert checked >= 2
