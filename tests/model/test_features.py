"""Model inputs: camera crop/stitch, LiDAR histogram, status vector, and the Scene wrapper."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from goalflow_core.data.types import Lidar
from goalflow_core.errors import MissingFileError
from goalflow_core.model.features import (
    FeatureConfig,
    build_model_inputs,
    crop_camera,
    crop_margins,
    ego_status_vector,
    lidar_histogram,
    stitch_camera_strip,
)
from tests.model.feature_scenes import cameras, ego_state, straight_scene

RED, GREEN, BLUE, WHITE = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 255)


def _constant(rgb: tuple[int, int, int], width: int, height: int) -> np.ndarray:
    image = np.empty((height, width, 3), dtype=np.uint8)
    image[:] = rgb
    return image


def test_official_and_demo_configs() -> None:
    official = FeatureConfig.official()
    assert official.camera_size == (512, 2048)
    assert official.lidar_bins == 256
    edges = official.lidar_bin_edges()
    np.testing.assert_array_equal(edges, np.linspace(-32, 32, 257))
    assert (official.bev_frame, official.bev_pixel_size, official.bev_num_classes) == ((128, 256), 0.25, 7)
    assert (official.num_bounding_boxes, official.num_poses, official.goal_pose_index) == (30, 11, 7)
    assert (official.lidar_split_height, official.max_height_lidar, official.hist_max_per_pixel) == (0.2, 100.0, 5.0)
    demo = FeatureConfig.demo()
    assert demo.camera_size == (128, 512)
    assert demo.lidar_bins == 256 and demo.bev_frame == (128, 256)


def test_crop_at_1920x1080_is_exactly_the_official_crop() -> None:
    cfg = FeatureConfig.official()
    assert crop_margins(1080, 1920, cfg) == (28, 416)
    image = np.arange(1080 * 1920 * 3, dtype=np.uint32).reshape(1080, 1920, 3)
    np.testing.assert_array_equal(crop_camera(image, cfg, crop_sides=False), image[28:-28])
    np.testing.assert_array_equal(crop_camera(image, cfg, crop_sides=True), image[28:-28, 416:-416])
    assert crop_camera(image, cfg, crop_sides=True).shape == (1024, 1088, 3)


def test_crop_at_960x540_is_halved() -> None:
    cfg = FeatureConfig.official()
    assert crop_margins(540, 960, cfg) == (14, 208)
    image = np.arange(540 * 960 * 3, dtype=np.uint32).reshape(540, 960, 3)
    np.testing.assert_array_equal(crop_camera(image, cfg, crop_sides=False), image[14:-14])
    np.testing.assert_array_equal(crop_camera(image, cfg, crop_sides=True), image[14:-14, 208:-208])
    # 320x180: 28 * 180 / 1080 = 4.67 -> 5 rows, 416 * 320 / 1920 = 69.3 -> 69 columns.
    assert crop_margins(180, 320, cfg) == (5, 69)


def test_official_strip_has_colour_bands_at_official_widths() -> None:
    cfg = FeatureConfig.official()
    f0 = _constant(GREEN, 1920, 1080)
    f0[:28] = WHITE  # cropped rows must not reach the strip
    f0[-28:] = WHITE
    l0, r0 = _constant(RED, 1920, 1080), _constant(BLUE, 1920, 1080)
    l0[:, :416] = WHITE  # cropped columns must not reach the strip
    r0[:, -416:] = WHITE
    strip = stitch_camera_strip(l0, f0, r0, cfg)
    assert strip.shape == (3, 512, 2048) and strip.dtype == np.float32
    # 1088 | 1920 | 1088 source columns halve to 544 | 960 | 544; INTER_LINEAR at scale 2 reads source columns
    # 2x and 2x+1, so the bands are exact up to the boundary column.
    np.testing.assert_array_equal(strip[:, :, :544], np.broadcast_to(np.array([1, 0, 0], np.float32)[:, None, None],
                                                                     (3, 512, 544)))
    np.testing.assert_array_equal(strip[:, :, 544:1504], np.broadcast_to(np.array([0, 1, 0], np.float32)[:, None, None],
                                                                         (3, 512, 960)))
    np.testing.assert_array_equal(strip[:, :, 1504:], np.broadcast_to(np.array([0, 0, 1], np.float32)[:, None, None],
                                                                      (3, 512, 544)))


def test_demo_strip_from_half_resolution_cameras_scales_values_like_to_tensor() -> None:
    cfg = FeatureConfig.demo()
    colour_l, colour_f, colour_r = (200, 30, 90), (10, 120, 250), (51, 102, 153)
    strip = stitch_camera_strip(
        _constant(colour_l, 960, 540), _constant(colour_f, 960, 540), _constant(colour_r, 960, 540), cfg
    )
    assert strip.shape == (3, 128, 512)
    # 544 | 960 | 544 source columns, scale 4 -> 136 | 240 | 136.
    for (start, stop), colour in zip([(0, 136), (136, 376), (376, 512)], [colour_l, colour_f, colour_r], strict=True):
        expected = np.array(colour, dtype=np.float32) / np.float32(255.0)
        np.testing.assert_array_equal(strip[:, :, start:stop], np.broadcast_to(expected[:, None, None],
                                                                               (3, 128, stop - start)))


def test_strip_rejects_cameras_of_different_heights() -> None:
    cfg = FeatureConfig.demo()
    with pytest.raises(ValueError, match="different heights"):
        stitch_camera_strip(_constant(RED, 960, 540), _constant(GREEN, 1920, 1080), _constant(BLUE, 960, 540), cfg)


def _points(rows: list[tuple[float, float, float]]) -> np.ndarray:
    out = np.zeros((len(rows), 6), dtype=np.float32)
    out[:, :3] = rows
    return out


def test_lidar_histogram_axes_threshold_and_clip() -> None:
    cfg = FeatureConfig.official()
    points = _points(
        [
            (10.0, -5.0, 0.3),  # x bin (10+32)/0.25 = 168, y bin (-5+32)/0.25 = 108: included (z > 0.2)
            (20.0, 20.0, 0.1),  # ground: excluded
            (20.1, 20.1, 0.2),  # exactly the split height: excluded (strictly above is kept)
            (0.1, 0.1, 99.9),  # just below max height: bin (128, 128)
            (0.1, 0.1, 100.0),  # at max height: dropped
            (40.0, 0.0, 1.0),  # outside the grid
            (32.0, 32.0, 1.0),  # the last edge is inclusive: bin (255, 255)
        ]
        + [(-31.9, 31.9, 2.0)] * 7  # 7 points in bin (0, 255): clipped at 5 -> 1.0
    )
    hist = lidar_histogram(points, cfg)
    assert hist.shape == (1, 256, 256) and hist.dtype == np.float32
    assert hist[0, 168, 108] == pytest.approx(0.2)
    assert hist[0, 108, 168] == 0.0  # axis 1 is x, axis 2 is y (not transposed)
    assert hist[0, 208, 208] == 0.0
    assert hist[0, 128, 128] == pytest.approx(0.2)
    assert hist[0, 255, 255] == pytest.approx(0.2)
    assert hist[0, 0, 255] == 1.0
    assert np.count_nonzero(hist) == 4
    assert hist.sum() == pytest.approx(0.2 * 3 + 1.0)


def test_lidar_histogram_counts_below_the_clip() -> None:
    cfg = FeatureConfig.official()
    hist = lidar_histogram(_points([(-1.0, 2.0, 1.5)] * 3), cfg)
    assert hist[0, int((-1 + 32) / 0.25), int((2 + 32) / 0.25)] == pytest.approx(3 / 5)
    empty = lidar_histogram(np.zeros((0, 6), dtype=np.float32), cfg)
    assert empty.shape == (1, 256, 256) and not empty.any()


def test_ego_status_vector_layout() -> None:
    ego = ego_state(np.array([1.0, 2.0, 0.5]), command=2, velocity=(3.5, -0.25), acceleration=(0.5, 0.125))
    status = ego_status_vector(ego)
    assert status.dtype == np.float32 and status.shape == (8,)
    np.testing.assert_array_equal(status, np.array([0, 0, 1, 0, 3.5, -0.25, 0.5, 0.125], dtype=np.float32))


_HAS_SENSORS = importlib.util.find_spec("goalflow_core.data.sensors") is not None
_HAS_PCD = importlib.util.find_spec("goalflow_core.data.pcd") is not None


@pytest.mark.skipif(not (_HAS_SENSORS and _HAS_PCD), reason="goalflow_core.data.sensors / pcd not in the tree yet")
def test_build_model_inputs_from_a_scene_on_disk(tmp_path) -> None:
    from goalflow_core.data.pcd import write_binary_pcd

    colours = {"CAM_L0": (200, 30, 90), "CAM_F0": (10, 120, 250), "CAM_R0": (51, 102, 153), "CAM_B0": (0, 0, 0)}
    cams = cameras(tmp_path, colours, width=320, height=180)
    pcd = write_binary_pcd(tmp_path / "sweep.pcd", _points([(10.0, -5.0, 0.3)] * 2 + [(5.0, 5.0, 0.1)]))
    scene = straight_scene(
        current_cameras=cams, current_lidar=Lidar(path=pcd, ego_from_lidar=np.eye(4)),
        command=0, velocity=(4.0, 0.5), acceleration=(-1.0, 0.25),
    )
    inputs = build_model_inputs(scene, FeatureConfig.demo())
    assert inputs.camera.shape == (1, 3, 128, 512) and inputs.camera.dtype == torch.float32
    assert inputs.lidar.shape == (1, 1, 256, 256) and inputs.lidar.dtype == torch.float32
    assert inputs.status.shape == (1, 8) and inputs.status.dtype == torch.float32
    torch.testing.assert_close(inputs.status[0], torch.tensor([1, 0, 0, 0, 4.0, 0.5, -1.0, 0.25]))
    assert inputs.lidar[0, 0, 168, 108].item() == pytest.approx(0.4)
    assert inputs.lidar.sum().item() == pytest.approx(0.4)
    # Crop 5 rows / 69 columns at 320x180: 182 | 320 | 182 -> 684 columns resized to 512; band centres keep
    # their colour (JPEG of a flat colour is within a couple of levels).
    for column, colour in [(60, colours["CAM_L0"]), (256, colours["CAM_F0"]), (450, colours["CAM_R0"])]:
        expected = torch.tensor(colour, dtype=torch.float32) / 255
        torch.testing.assert_close(inputs.camera[0, :, 64, column], expected, atol=3 / 255, rtol=0)


def test_build_model_inputs_names_the_missing_camera() -> None:
    scene = straight_scene(current_cameras=cameras(None, {}, 320, 180))
    with pytest.raises(MissingFileError, match="CAM_L0"):
        build_model_inputs(scene, FeatureConfig.demo())
