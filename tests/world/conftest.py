"""Fixtures of the procedural world tests: one small generated split, shared by the session (read-only).

`world_split`: 1 log (a 4-way junction approached with a left turn), 16 frames (one 4+12 and three 4+10 windows
with overlapping cuts), 8 cameras at 320x180, a 32x360 LiDAR, and the Las Vegas GPKG map, written by
goalflow_core.world.generate.generate_dataset into a temp folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from goalflow_core.world.generate import GenerationConfig, LogSpec, generate_dataset, plan_dataset
from goalflow_core.world.rig import LidarConfig

SMALL_LIDAR = LidarConfig(beams=32, azimuth_steps=360)


def small_config(**overrides: object) -> GenerationConfig:
    base = {"split": "demo", "n_logs": 1, "frames_per_log": 16, "image_width": 320, "seed": 0, "workers": 1,
            "lidar": SMALL_LIDAR}
    base.update(overrides)
    return GenerationConfig(**base)  # type: ignore[arg-type]


@dataclass(frozen=True)
class WorldSplit:
    root: Path
    config: GenerationConfig
    logs: list[LogSpec]


@pytest.fixture(scope="session")
def world_split(tmp_path_factory: pytest.TempPathFactory) -> WorldSplit:
    root = tmp_path_factory.mktemp("world_split")
    config = small_config()
    generate_dataset(root, config)
    return WorldSplit(root, config, plan_dataset(config)[1])
