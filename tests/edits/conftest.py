"""Fixtures of the what-if edit tests: one small demo-world split (1 log of 16 frames, the world's own renderer and
ray caster, written by `generate_dataset` in the real format), shared by the session and read-only."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import Scene
from goalflow_core.world.generate import GenerationConfig, generate_dataset
from goalflow_core.world.rig import LidarConfig


@dataclass(frozen=True)
class EditWorld:
    root: Path
    config: GenerationConfig
    dataset: NavsimDataset

    def scene(self, index: int = 0) -> Scene:
        return self.dataset.load_scene(self.dataset.tokens()[index])


@pytest.fixture(scope="session")
def edit_world(tmp_path_factory: pytest.TempPathFactory) -> EditWorld:
    root = tmp_path_factory.mktemp("edit_world")
    config = GenerationConfig(split="demo", n_logs=1, frames_per_log=16, image_width=320, seed=0, workers=1,
                              lidar=LidarConfig(beams=32, azimuth_steps=360))
    generate_dataset(root, config)
    return EditWorld(root, config, NavsimDataset(root, "demo"))
