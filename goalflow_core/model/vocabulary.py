"""The goal-point vocabulary: N clustered 4-s endpoints (x, y, heading), ego rear-axle frame.

The release ships `cluster_points_8192_.npy` (8192, 3) and no clustering code; `kmeans_vocabulary` rebuilds one
from ground-truth 4-s poses (plain k-means on (x, y, heading), an assumption: the repo does not say how).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from goalflow_core.errors import GoalflowError, MissingFileError

VOCABULARY_COLUMNS = 3  # x (m), y (m), heading (rad)


class VocabularyError(GoalflowError):
    """A vocabulary array is not (N, 3) finite numbers."""


def validate_vocabulary(points: np.ndarray, source: str, expected_size: int | None = None) -> np.ndarray:
    """Return `points` as (N, 3) float32 or raise VocabularyError naming `source`."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[1] != VOCABULARY_COLUMNS:
        raise VocabularyError(f"{source}: vocabulary must be (N, 3) = (x, y, heading), got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise VocabularyError(f"{source}: vocabulary must be numeric, got dtype {arr.dtype}")
    if arr.shape[0] == 0 or not np.isfinite(arr).all():
        raise VocabularyError(f"{source}: vocabulary is empty or has non-finite values; rebuild it")
    if expected_size is not None and arr.shape[0] != expected_size:
        raise VocabularyError(
            f"{source}: vocabulary has {arr.shape[0]} points but the model expects {expected_size}; "
            "use the vocabulary the checkpoint was trained with"
        )
    return arr.astype(np.float32)


def load_vocabulary(path: str | Path, expected_size: int | None = None) -> np.ndarray:
    """Load an official-style `.npy` vocabulary -> (N, 3) float32."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"vocabulary file {path} does not exist; pass the cluster_points_*.npy path")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise VocabularyError(f"{path}: not a readable .npy array ({exc})") from None
    return validate_vocabulary(arr, str(path), expected_size)


def kmeans_vocabulary(endpoints: np.ndarray, size: int, seed: int = 0, iterations: int = 25) -> np.ndarray:
    """Cluster (K, 3) ground-truth 4-s poses into `size` centres -> (size, 3) float32 (Lloyd's k-means).

    Uses k-means++ seeding from a seeded generator, so the result is reproducible.
    """
    pts = validate_vocabulary(endpoints, "kmeans endpoints").astype(np.float64)
    if pts.shape[0] < size:
        raise VocabularyError(f"kmeans needs at least {size} endpoints, got {pts.shape[0]}")
    rng = np.random.default_rng(seed)
    centres = np.empty((size, VOCABULARY_COLUMNS))
    centres[0] = pts[rng.integers(pts.shape[0])]
    closest = ((pts - centres[0]) ** 2).sum(-1)
    for i in range(1, size):
        probs = closest / closest.sum() if closest.sum() > 0 else None
        centres[i] = pts[rng.choice(pts.shape[0], p=probs)]
        closest = np.minimum(closest, ((pts - centres[i]) ** 2).sum(-1))
    for _ in range(iterations):
        d2 = (pts**2).sum(-1)[:, None] - 2 * pts @ centres.T + (centres**2).sum(-1)[None]  # (K, size)
        label = d2.argmin(-1)
        counts = np.bincount(label, minlength=size)
        sums = np.zeros_like(centres)
        np.add.at(sums, label, pts)
        filled = counts > 0
        centres[filled] = sums[filled] / counts[filled, None]
    return centres.astype(np.float32)


def synthetic_vocabulary(size: int, seed: int = 0) -> np.ndarray:
    """Plausible 4-s endpoints for an untrained demo: constant-speed, constant-curvature arcs -> (size, 3) float32.

    Speeds 0..20 m/s (weighted to urban speeds), yaw rates up to +-0.35 rad/s; pose after 4 s from the origin.
    """
    rng = np.random.default_rng(seed)
    speed = rng.gamma(2.0, 4.0, size).clip(0.0, 20.0)
    yaw_rate = rng.normal(0.0, 0.12, size).clip(-0.35, 0.35)
    horizon = 4.0
    heading = yaw_rate * horizon
    safe_rate = np.where(np.abs(yaw_rate) > 1e-6, yaw_rate, 1.0)
    x = np.where(np.abs(yaw_rate) > 1e-6, speed * np.sin(heading) / safe_rate, speed * horizon)
    y = np.where(np.abs(yaw_rate) > 1e-6, speed * (1 - np.cos(heading)) / safe_rate, 0.0)
    return np.stack((x, y, heading), axis=-1).astype(np.float32)
