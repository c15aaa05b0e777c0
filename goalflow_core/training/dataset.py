"""Token -> cached training tensors (features, targets, goal labels), built once and kept on disk.

Layout under a cache root (every file written to a temp name, then renamed, so an interrupted build resumes):
    features-{hash(FeatureConfig)}/{token}.npz   camera uint8 (3, H, W) = round(255 * strip), lidar uint8
                                                 (1, 256, 256) = round(5 * histogram) (the histogram is a multiple
                                                 of 1/5, so this is lossless), status float32 (8,), trajectory
                                                 float32 (P, 3), bev uint8 (128, 256), agent_states float32
                                                 (A, 5), agent_labels bool (A,)
    dac-{hash(vocabulary)}/{token}.gz.npz        the release's DAC label file (key array1, float64 (N,))
The hashes make a changed recipe or vocabulary rebuild instead of silently reusing stale files.

`TrainingSet` stacks the cache of a token list in memory (uint8 where possible) and hands out float batches.
Dimension letters: K samples, B batch, P future poses, A agent slots, N vocabulary, H/W strip size.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from goalflow_core.data.fileio import atomic_write
from goalflow_core.data.map_types import MapPatch
from goalflow_core.data.types import Scene
from goalflow_core.errors import CorruptLogError, InvalidParameter, MapError
from goalflow_core.model.features import FeatureConfig, build_model_inputs
from goalflow_core.model.targets import build_targets
from goalflow_core.training.labels import cached_dac_labels, load_dac_labels

FEATURE_KEYS = ("camera", "lidar", "status", "trajectory", "bev", "agent_states", "agent_labels")
MAP_MARGIN_M = 12.0  # map query radius beyond the farthest vocabulary point (the footprint must fit)


def feature_config_hash(cfg: FeatureConfig) -> str:
    """8 hex digits identifying a feature recipe."""
    return hashlib.sha1(json.dumps(asdict(cfg), sort_keys=True, default=list).encode()).hexdigest()[:8]


def vocabulary_hash(vocabulary: np.ndarray) -> str:
    """8 hex digits identifying a vocabulary."""
    return hashlib.sha1(np.ascontiguousarray(vocabulary, dtype=np.float32).tobytes()).hexdigest()[:8]


def scene_map_patch(scene: Scene, radius: float) -> MapPatch:
    """The map around the scene's current pose in its ego frame, with the current frame's route roadblocks."""
    if scene.map is None:
        raise MapError(f"scene {scene.token} has no map ({scene.map_missing_reason}); training needs the GPKG maps")
    frame = scene.current_frame
    return scene.map.query(frame.ego.pose_global, radius=radius, route_roadblock_ids=frame.roadblock_ids)


def ground_truth_goal(trajectory: np.ndarray, goal_pose_index: int = 7) -> np.ndarray:
    """(3,) the human pose at 4 s from a (P, 3) future trajectory."""
    return np.asarray(trajectory[goal_pose_index], dtype=np.float32)


def sample_arrays(scene: Scene, cfg: FeatureConfig, map_patch: MapPatch) -> dict[str, np.ndarray]:
    """The compact cached arrays of one scene (see the module docstring)."""
    inputs = build_model_inputs(scene, cfg)
    targets = build_targets(scene, cfg, map_patch)
    if targets.trajectory is None:
        raise InvalidParameter(
            f"scene {scene.token} has fewer than {cfg.num_poses} future frames; train on a split cut with "
            f">= {cfg.num_poses} future frames"
        )
    return {
        "camera": np.rint(inputs.camera[0].numpy() * 255.0).astype(np.uint8),
        "lidar": np.rint(inputs.lidar[0].numpy() * cfg.hist_max_per_pixel).astype(np.uint8),
        "status": inputs.status[0].numpy().astype(np.float32),
        "trajectory": np.asarray(targets.trajectory, dtype=np.float32),
        "bev": np.asarray(targets.bev_semantic_map, dtype=np.uint8),
        "agent_states": np.asarray(targets.agent_states, dtype=np.float32),
        "agent_labels": np.asarray(targets.agent_labels, dtype=bool),
    }


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    atomic_write(path, lambda handle: np.savez(handle, **arrays))


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as blob:
            return {k: blob[k] for k in FEATURE_KEYS}
    except (OSError, ValueError, KeyError) as exc:
        raise CorruptLogError(f"feature cache file {path} is unreadable ({exc}); delete it to rebuild") from None


@dataclass(frozen=True)
class FeatureCache:
    """Where one recipe's (and one vocabulary's) cached files live.

    Attributes:
        root: the cache root folder.
        features: the FeatureConfig that produced the feature files.
        vocabulary: (N, 3) float32 goal vocabulary the DAC labels refer to.
    """

    root: Path
    features: FeatureConfig
    vocabulary: np.ndarray

    @property
    def feature_dir(self) -> Path:
        return Path(self.root) / f"features-{feature_config_hash(self.features)}"

    @property
    def dac_dir(self) -> Path:
        return Path(self.root) / f"dac-{vocabulary_hash(self.vocabulary)}"

    def feature_path(self, token: str) -> Path:
        return self.feature_dir / f"{token}.npz"

    def has(self, token: str) -> bool:
        return self.feature_path(token).is_file() and load_dac_labels(self.dac_dir, token) is not None

    def map_radius(self) -> float:
        reach = float(np.linalg.norm(self.vocabulary[:, :2], axis=-1).max())
        return max(self.features.bev_radius, reach + MAP_MARGIN_M)

    def build(self, scene: Scene) -> None:
        """Compute and store the features and DAC labels of one scene (each part only when missing)."""
        patch = scene_map_patch(scene, self.map_radius())
        if not self.feature_path(scene.token).is_file():
            _atomic_savez(self.feature_path(scene.token), sample_arrays(scene, self.features, patch))
        cached_dac_labels(self.dac_dir, scene.token, self.vocabulary, patch)

    def load(self, token: str) -> dict[str, np.ndarray]:
        arrays = _load_npz(self.feature_path(token))
        dac = load_dac_labels(self.dac_dir, token, len(self.vocabulary))
        if dac is None:
            raise CorruptLogError(f"no DAC labels for token {token} in {self.dac_dir}; rebuild the cache")
        arrays["dac"] = dac.astype(np.float32)
        return arrays


def build_cache(
    cache: FeatureCache, tokens: Sequence[str], load_scene: Callable[[str], Scene],
    progress: Callable[[int, int], None] | None = None,
) -> list[str]:
    """Fill the cache for `tokens` (skipping cached ones); returns the tokens in order. `progress(done, total)`."""
    for i, token in enumerate(tokens):
        if not cache.has(token):
            cache.build(load_scene(token))
        if progress is not None:
            progress(i + 1, len(tokens))
    return list(tokens)


@dataclass
class TrainingSet:
    """The cached samples of a token list, stacked in memory.

    Attributes:
        tokens: K tokens.
        camera: (K, 3, H, W) uint8.   lidar: (K, 1, 256, 256) uint8 (x 1/5 -> histogram).
        status: (K, 8) float32.       trajectory: (K, P, 3) float32 future poses, ego frame.
        bev: (K, 128, 256) uint8 class ids.  agent_states: (K, A, 5) float32.  agent_labels: (K, A) bool.
        dac: (K, N) float32 DAC labels.  lidar_scale: the histogram clip (5).
    """

    tokens: list[str]
    camera: torch.Tensor
    lidar: torch.Tensor
    status: torch.Tensor
    trajectory: torch.Tensor
    bev: torch.Tensor
    agent_states: torch.Tensor
    agent_labels: torch.Tensor
    dac: torch.Tensor
    lidar_scale: float = 5.0

    def __len__(self) -> int:
        return len(self.tokens)

    @classmethod
    def load(cls, cache: FeatureCache, tokens: Sequence[str]) -> TrainingSet:
        if not tokens:
            raise InvalidParameter("no training tokens: the split is empty under this scene filter")
        parts = [cache.load(t) for t in tokens]
        stacked = {k: torch.from_numpy(np.stack([p[k] for p in parts])) for k in (*FEATURE_KEYS, "dac")}
        return cls(tokens=list(tokens), lidar_scale=cache.features.hist_max_per_pixel, **stacked)

    def inputs(self, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Float model inputs of rows `index`: camera (B, 3, H, W) in [0, 1], lidar (B, 1, 256, 256), status (B, 8)."""
        camera = self.camera[index].float() / 255.0
        lidar = self.lidar[index].float() / self.lidar_scale
        return camera, lidar, self.status[index]

    def goals(self, index: torch.Tensor, goal_pose_index: int = 7) -> torch.Tensor:
        """(B, 3) the human pose at 4 s."""
        return self.trajectory[index, goal_pose_index]
