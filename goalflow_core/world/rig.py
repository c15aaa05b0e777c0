"""The sensor rig of the demo ego: nuPlan's 8 cameras and a spinning LiDAR, all in the ego (rear-axle) frame.

Cameras use OpenCV axes (x right, y down, z forward); `ego_from_camera_rotation` maps camera to ego coordinates
(OpenScene's `sensor2lidar_rotation`, the merged LiDAR frame being the ego frame). Images are 16:9.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from goalflow_core.data.types import CAMERA_NAMES
from goalflow_core.data.writer import CameraCalibration

# nuPlan's cameras at 1920x1080 have a focal length of about 1545 px (~64 deg horizontal field of view).
REFERENCE_WIDTH = 1920
REFERENCE_FOCAL_PX = 1545.0
CAMERA_PITCH_DOWN = np.deg2rad(2.0)

# yaw (deg, CCW from ego +x), mounting position (ego frame, m): F0 front; L0/R0 front-left/right; L1/R1 sides;
# L2/R2 rear-left/right; B0 back (navsim_format.md §3.2).
CAMERA_MOUNTS: dict[str, tuple[float, tuple[float, float, float]]] = {
    "CAM_F0": (0.0, (1.85, 0.0, 1.65)),
    "CAM_L0": (55.0, (1.75, 0.55, 1.65)),
    "CAM_L1": (90.0, (1.15, 0.95, 1.65)),
    "CAM_L2": (145.0, (0.15, 0.9, 1.65)),
    "CAM_R0": (-55.0, (1.75, -0.55, 1.65)),
    "CAM_R1": (-90.0, (1.15, -0.95, 1.65)),
    "CAM_R2": (-145.0, (0.15, -0.9, 1.65)),
    "CAM_B0": (180.0, (-0.9, 0.0, 1.65)),
}


def camera_rotation(yaw: float, pitch_down: float = CAMERA_PITCH_DOWN) -> np.ndarray:
    """(3, 3) ego_from_camera rotation of an OpenCV camera looking along ego heading `yaw`, tilted down."""
    cp, sp = np.cos(pitch_down), np.sin(pitch_down)
    forward = np.array([np.cos(yaw) * cp, np.sin(yaw) * cp, -sp])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward], axis=1)


def image_size_for_width(width: int) -> tuple[int, int]:
    """(width, height) of a 16:9 image, height rounded to an even number of pixels."""
    height = int(round(width * 9 / 16 / 2)) * 2
    return int(width), height


def camera_rig(width: int = 1920) -> dict[str, CameraCalibration]:
    """Calibrations of the 8 cameras (CAMERA_NAMES) for 16:9 images `width` pixels wide."""
    w, h = image_size_for_width(width)
    focal = REFERENCE_FOCAL_PX * w / REFERENCE_WIDTH
    rig = {}
    for name in CAMERA_NAMES:
        yaw_deg, position = CAMERA_MOUNTS[name]
        K = np.array([[focal, 0.0, w / 2.0], [0.0, focal, h / 2.0], [0.0, 0.0, 1.0]])
        rig[name] = CameraCalibration(K, camera_rotation(np.deg2rad(yaw_deg)), np.asarray(position, dtype=np.float64),
                                      np.zeros(5))
    return rig


@dataclass(frozen=True)
class LidarConfig:
    """A spinning LiDAR: `beams` rings evenly spaced in elevation, `azimuth_steps` columns per turn.

    Attributes:
        origin: (3,) sensor position in the ego frame (m). max_range: metres. range_noise_std: metres (Gaussian).
        elevation_min_deg / elevation_max_deg: the lowest / highest ring. lidar_id: the `lidar_info` value
        (0 = top LiDAR in nuPlan's MergedPointCloud).
    """

    beams: int = 32
    azimuth_steps: int = 1024
    elevation_min_deg: float = -25.0
    elevation_max_deg: float = 15.0
    max_range: float = 80.0
    origin: tuple[float, float, float] = (1.3, 0.0, 1.95)
    range_noise_std: float = 0.02
    lidar_id: int = 0

    def elevations(self) -> np.ndarray:
        """(beams,) ring elevations in radians, ring 0 lowest."""
        return np.deg2rad(np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.beams))

    def azimuths(self) -> np.ndarray:
        """(azimuth_steps,) column azimuths in radians, CCW from ego +x, in [-pi, pi)."""
        return -np.pi + 2 * np.pi * np.arange(self.azimuth_steps) / self.azimuth_steps
