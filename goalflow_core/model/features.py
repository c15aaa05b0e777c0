"""From a Scene to GoalFlow's model inputs (official `goalflow_features.py`, FEAT:49-131).

Pure functions do the maths (`crop_margins`, `stitch_camera_strip`, `lidar_histogram`, `ego_status_vector`);
`build_model_inputs` is the thin wrapper that loads the current frame's sensors from a Scene.

Official recipe (reference notes §2.1-2.3):
- camera: l0[28:-28, 416:-416] | f0[28:-28] | r0[28:-28, 416:-416] at 1920x1080, concatenated along width
  (1024 x 4096), `cv2.resize(strip, (2048, 512))` (INTER_LINEAR), `ToTensor` -> (3, 512, 2048) RGB in [0, 1].
  Mean/std normalisation happens inside the backbone, not here.
- LiDAR: drop z >= 100, keep z > 0.2, `np.histogramdd` over (x, y) with `linspace(-32, 32, 257)` on both axes,
  clip at 5, divide by 5 -> (1, 256, 256). Axis 1 of the output = x bins (forward, index 0 at x = -32 m),
  axis 2 = y bins (left, index 0 at y = -32 m).
- status: driving command one-hot (4) + ego-frame velocity (2) + ego-frame acceleration (2) -> (8,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from goalflow_core.data.types import EgoState, Scene
from goalflow_core.errors import CorruptLogError, MissingFileError
from goalflow_core.model.types import ModelInputs

# The official crop is written for NAVSIM's 1920x1080 images; keep it as fractions so it scales with image size.
_OFFICIAL_IMAGE_HEIGHT = 1080
_OFFICIAL_IMAGE_WIDTH = 1920
_OFFICIAL_CROP_ROWS = 28
_OFFICIAL_CROP_SIDE_COLS = 416

STRIP_CAMERAS: tuple[str, str, str] = ("CAM_L0", "CAM_F0", "CAM_R0")


@dataclass(frozen=True)
class FeatureConfig:
    """Feature and target recipe. Defaults are the official GoalFlow release values (`FeatureConfig.official()`).

    Attributes:
        camera_size: (H, W) of the stitched, resized camera strip (official (512, 2048); the config's 256 x 1024
            is not what the code uses).
        crop_rows_fraction: rows cut from the top and from the bottom of every strip camera, as a fraction of the
            image height (28 / 1080).
        crop_side_cols_fraction: columns cut from the left and from the right of l0 and r0, as a fraction of the
            image width (416 / 1920). f0 keeps its full width.
        lidar_range_m: the LiDAR grid covers [-r, r] m in x and in y (lidar_min/max_x/y = -32/32).
        lidar_pixels_per_meter: grid resolution (4 -> 256 bins, 0.25 m).
        lidar_split_height: only points with z > this (m) are splatted (use_ground_plane=False).
        max_height_lidar: points with z >= this (m) are dropped first.
        hist_max_per_pixel: counts are clipped at this value, then divided by it.
        bev_num_classes: semantic classes of the BEV target (7).
        bev_frame: (H, W) of the BEV semantic target (128, 256).
        bev_pixel_size: metres per BEV pixel (0.25).
        bev_radius: half side (m) of the map query box around the ego (`get_proximal_map_objects` radius).
        num_bounding_boxes: agent targets kept (30).
        num_poses: future poses of the trajectory target (11 at 0.5 s = 0.5..5.5 s).
        pose_interval_s: seconds between poses (0.5).
        goal_pose_index: index into the future poses of the goal point (7 = 4.0 s).
    """

    camera_size: tuple[int, int] = (512, 2048)
    crop_rows_fraction: float = _OFFICIAL_CROP_ROWS / _OFFICIAL_IMAGE_HEIGHT
    crop_side_cols_fraction: float = _OFFICIAL_CROP_SIDE_COLS / _OFFICIAL_IMAGE_WIDTH
    lidar_range_m: float = 32.0
    lidar_pixels_per_meter: int = 4
    lidar_split_height: float = 0.2
    max_height_lidar: float = 100.0
    hist_max_per_pixel: float = 5.0
    bev_num_classes: int = 7
    bev_frame: tuple[int, int] = (128, 256)
    bev_pixel_size: float = 0.25
    bev_radius: float = 32.0
    num_bounding_boxes: int = 30
    num_poses: int = 11
    pose_interval_s: float = 0.5
    goal_pose_index: int = 7

    @staticmethod
    def official() -> FeatureConfig:
        """The official GoalFlow release recipe (512 x 2048 camera strip)."""
        return FeatureConfig()

    @staticmethod
    def demo() -> FeatureConfig:
        """A light recipe for the demo world and CPU runs: a 128 x 512 camera strip, everything else official."""
        return FeatureConfig(camera_size=(128, 512))

    @property
    def lidar_bins(self) -> int:
        """Bins per axis of the LiDAR grid (256 official)."""
        return int(round(2 * self.lidar_range_m * self.lidar_pixels_per_meter))

    def lidar_bin_edges(self) -> np.ndarray:
        """(lidar_bins + 1,) float64 bin edges, exactly the official `np.linspace(min, max, (max-min)*ppm + 1)`."""
        return np.linspace(-self.lidar_range_m, self.lidar_range_m, self.lidar_bins + 1)


def _round_half_up(value: float) -> int:
    return int(math.floor(value + 0.5))


def crop_margins(image_height: int, image_width: int, cfg: FeatureConfig) -> tuple[int, int]:
    """(rows cut at top and bottom, columns cut at left and right of l0/r0) for an image of H x W.

    rows = round(28 * H / 1080), cols = round(416 * W / 1920), rounding halves up; at 1920x1080 this is exactly the
    official (28, 416), at 960x540 (14, 208).
    """
    rows = _round_half_up(cfg.crop_rows_fraction * image_height)
    cols = _round_half_up(cfg.crop_side_cols_fraction * image_width)
    return rows, cols


def crop_camera(image: np.ndarray, cfg: FeatureConfig, crop_sides: bool) -> np.ndarray:
    """The official crop of one (H, W, 3) image: rows always, side columns only for l0/r0 (`crop_sides`)."""
    height, width = image.shape[:2]
    rows, cols = crop_margins(height, width, cfg)
    if 2 * rows >= height or (crop_sides and 2 * cols >= width):
        raise ValueError(f"image of {width}x{height} is too small for the crop ({rows} rows, {cols} columns)")
    # Slicing as [r:H-r] rather than [r:-r], so that a margin of 0 keeps the whole axis.
    image = image[rows : height - rows]
    if crop_sides:
        image = image[:, cols : width - cols]
    return image


def stitch_camera_strip(l0: np.ndarray, f0: np.ndarray, r0: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    """The stitched camera input (3, H, W) float32 RGB in [0, 1], H x W = cfg.camera_size.

    Args:
        l0, f0, r0: (h, w, 3) uint8 RGB images of CAM_L0, CAM_F0, CAM_R0 (any size; the crop scales with it, and
            after cropping all three must have the same height).
    Crops as the official code, concatenates l0 | f0 | r0 along width, resizes with `cv2.resize` (INTER_LINEAR, on
    uint8 like the official code) and applies torchvision `ToTensor` semantics (HWC uint8 -> CHW float / 255).
    """
    crops = []
    for name, image in zip(STRIP_CAMERAS, (l0, f0, r0), strict=True):
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"{name} image must be (H, W, 3) RGB, got shape {image.shape}")
        crops.append(crop_camera(image, cfg, crop_sides=name != "CAM_F0"))
    heights = {crop.shape[0] for crop in crops}
    if len(heights) != 1:
        sizes = ", ".join(f"{n} {im.shape[1]}x{im.shape[0]}" for n, im in zip(STRIP_CAMERAS, (l0, f0, r0), strict=True))
        raise ValueError(f"camera images crop to different heights ({sizes}); the three cameras must share a height")
    strip = np.concatenate(crops, axis=1)
    height, width = cfg.camera_size
    resized = cv2.resize(strip, (width, height), interpolation=cv2.INTER_LINEAR)
    if resized.dtype == np.uint8:
        resized = resized.astype(np.float32) / np.float32(255.0)
    else:  # ToTensor leaves non-uint8 arrays unscaled
        resized = resized.astype(np.float32)
    return np.ascontiguousarray(resized.transpose(2, 0, 1))


def lidar_histogram(points: np.ndarray, cfg: FeatureConfig) -> np.ndarray:
    """The LiDAR BEV input (1, B, B) float32, B = cfg.lidar_bins (256).

    Args:
        points: (N, >=3) [x, y, z, ...] in the ego frame (rear axle, x forward, y left, z up), metres.
    Returns:
        out[0, i, j] = min(count of points with z in (split_height, max_height) in x-bin i and y-bin j, 5) / 5.
        Axis 1 = x: bin i covers [-32 + 0.25 i, -32 + 0.25 (i+1)) m, so i = 128 is just in front of the rear axle.
        Axis 2 = y: bin j covers [-32 + 0.25 j, ...), so larger j = further left. Points outside ±32 m are dropped;
        the last bin includes its right edge (numpy's histogram rule).
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, >=3) [x, y, z, ...], got shape {points.shape}")
    z = points[:, 2]
    # Official: drop z >= max_height, then keep z > split_height; one combined mask selects the same points.
    above_xy = points[(z < cfg.max_height_lidar) & (z > cfg.lidar_split_height), :2]
    edges = cfg.lidar_bin_edges()
    hist = np.histogramdd(above_xy, bins=(edges, edges))[0]
    hist[hist > cfg.hist_max_per_pixel] = cfg.hist_max_per_pixel
    return (hist / cfg.hist_max_per_pixel)[None].astype(np.float32)


def ego_status_vector(ego: EgoState) -> np.ndarray:
    """(8,) float32 = driving command one-hot (left, forward, right, unknown), velocity (vx, vy) m/s and
    acceleration (ax, ay) m/s^2, both in the ego frame."""
    return np.concatenate(
        [
            np.asarray(ego.driving_command, dtype=np.float32).reshape(4),
            np.asarray(ego.velocity_ego, dtype=np.float32).reshape(-1)[:2],
            np.asarray(ego.acceleration_ego, dtype=np.float32).reshape(-1)[:2],
        ]
    )


def load_strip_images(scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The current frame's (l0, f0, r0) uint8 RGB images. Raises MissingFileError naming the scene and camera."""
    frame = scene.current_frame
    images = []
    for name in STRIP_CAMERAS:
        camera = frame.cameras.get(name)
        if camera is None or not camera.has_image:
            raise MissingFileError(
                f"scene {scene.token}: current frame {frame.token} has no {name} image; GoalFlow needs "
                f"{', '.join(STRIP_CAMERAS)} (check the sensor_blobs folder of this split)"
            )
        images.append(camera.load_image())
    return images[0], images[1], images[2]


def build_model_inputs(scene: Scene, cfg: FeatureConfig | None = None) -> ModelInputs:
    """ModelInputs (batch of 1, torch float32) from the current frame's cameras, LiDAR and ego status only."""
    cfg = FeatureConfig.official() if cfg is None else cfg
    frame = scene.current_frame
    l0, f0, r0 = load_strip_images(scene)
    try:
        camera = stitch_camera_strip(l0, f0, r0, cfg)
    except ValueError as exc:
        raise CorruptLogError(f"scene {scene.token}: camera images of frame {frame.token} are unusable: {exc}") from exc
    if frame.lidar is None or not frame.lidar.has_points:
        raise MissingFileError(
            f"scene {scene.token}: current frame {frame.token} has no LiDAR sweep; GoalFlow needs MergedPointCloud "
            "(check the sensor_blobs folder of this split)"
        )
    lidar = lidar_histogram(frame.lidar.load(), cfg)
    status = ego_status_vector(frame.ego)
    return ModelInputs(
        camera=torch.from_numpy(camera)[None],
        lidar=torch.from_numpy(lidar)[None],
        status=torch.from_numpy(status)[None],
    )
