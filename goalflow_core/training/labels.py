"""Goal-module training labels: distance-score targets and DAC labels, cached per token on disk.

- Distance ("imitation") target, as the release computes it (MN:168-169): y_i = softmax_i(-d_i) with
  d_i = sum over (x, y, heading) of (g_gt - g_i)^2, the *squared* 3-D distance, heading in radians unscaled.
  The paper's eq. 3 writes exp(-||.||_2); the code wins.
- DAC label (run_dac_score.py): 1 when the Pacifica footprint placed with its rear axle at the vocabulary pose has
  all four corners inside PDM's drivable area (roadblocks, intersections, carparks) of the scene's map, else 0
  (`goalflow_core.metrics.goal_dac.goal_dac_labels`, the shadow-vehicle check on the last state only).

Cache: `{root}/{token}.gz.npz` with key `array1` = (N,) float64, exactly the release's file format
(`np.savez_compressed(f"{dac_label_path}/{token}.gz.npz", array1=...)`), written to a temp file and renamed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from goalflow_core.data.fileio import atomic_write
from goalflow_core.data.map_types import MapPatch
from goalflow_core.errors import CorruptLogError, InvalidParameter
from goalflow_core.metrics.goal_dac import goal_dac_labels

DAC_LABEL_KEY = "array1"
DAC_LABEL_SUFFIX = ".gz.npz"


def squared_goal_distances(gt_goal: np.ndarray, vocabulary: np.ndarray) -> np.ndarray:
    """(3,) GT pose at 4 s and (N, 3) vocabulary -> (N,) float64 sum of squared (x, y, heading) differences."""
    goal = np.asarray(gt_goal, dtype=np.float64).reshape(3)
    return ((np.asarray(vocabulary, dtype=np.float64) - goal[None]) ** 2).sum(-1)


def distance_score_targets(gt_goal: np.ndarray, vocabulary: np.ndarray) -> np.ndarray:
    """(N,) float64 softmax(-squared 3-D distance) over the vocabulary (sums to 1)."""
    logits = -squared_goal_distances(gt_goal, vocabulary)
    logits -= logits.max()
    weights = np.exp(logits)
    return weights / weights.sum()


def dac_labels_for_patch(vocabulary: np.ndarray, map_patch: MapPatch) -> np.ndarray:
    """(N,) float64 shadow-vehicle DAC labels of the vocabulary against a map patch in the scene's ego frame."""
    if map_patch is None:
        raise InvalidParameter("DAC labels need the scene's map patch; load the split with its maps")
    return goal_dac_labels(np.asarray(vocabulary, dtype=np.float64), map_patch)


def dac_label_path(root: str | Path, token: str) -> Path:
    """`{root}/{token}.gz.npz` (the release's naming)."""
    return Path(root) / f"{token}{DAC_LABEL_SUFFIX}"


def save_dac_labels(root: str | Path, token: str, labels: np.ndarray) -> Path:
    """Write the release's `.gz.npz` (key array1, float64) atomically."""
    path = dac_label_path(root, token)
    arrays = {DAC_LABEL_KEY: np.asarray(labels, dtype=np.float64)}
    return atomic_write(path, lambda handle: np.savez_compressed(handle, **arrays))


def load_dac_labels(root: str | Path, token: str, size: int | None = None) -> np.ndarray | None:
    """The cached (N,) labels of `token`, or None when not cached; raises CorruptLogError on a bad file."""
    path = dac_label_path(root, token)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as blob:
            labels = np.asarray(blob[DAC_LABEL_KEY], dtype=np.float64)
    except (OSError, ValueError, KeyError) as exc:
        raise CorruptLogError(f"DAC label file {path} is unreadable ({exc}); delete it to rebuild") from None
    if size is not None and labels.shape != (size,):
        raise CorruptLogError(f"DAC label file {path} has shape {labels.shape}, expected ({size},); delete it")
    return labels


def cached_dac_labels(root: str | Path, token: str, vocabulary: np.ndarray, map_patch: MapPatch) -> np.ndarray:
    """Load the token's labels from the cache, computing and saving them on a miss."""
    labels = load_dac_labels(root, token, len(vocabulary))
    if labels is None:
        labels = dac_labels_for_patch(vocabulary, map_patch)
        save_dac_labels(root, token, labels)
    return labels
