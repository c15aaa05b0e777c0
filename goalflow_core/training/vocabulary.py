"""Build the goal-point vocabulary: k-means of the training split's 4-s endpoints (x, y, heading).

The release ships `cluster_points_8192_.npy` ((8192, 3) = x, y, heading at t = 4 s, ego rear-axle frame) and no
clustering code (reference notes §3.1). We rebuild it with Lloyd's k-means (k-means++ seeding, seeded generator).

Feature scaling (our choice, the repo is silent): we cluster in (x [m], y [m], heading_scale * heading [rad]) with
`heading_scale = 1.0` by default, i.e. in exactly the space whose squared distance defines the imitation target
softmax(-||g_gt - g_i||^2) (heading included, unscaled, MN:168-169). Positions therefore dominate (a 0.5 rad heading
difference weighs like 0.5 m), which is what the goal token uses (xy only). Centres are un-scaled before saving.
Empty clusters are re-seeded on the point farthest from its centre, so every centre is used.

Optional left/right mirroring (`with_mirrored`, on in the demo run): each endpoint (x, y, heading) is joined by
(x, -y, -heading). A small procedural training split has about as many endpoints as vocabulary points; mirroring
doubles them and makes left and right manoeuvres equally covered (our choice; the release clusters navtrain as is).

The output file is an `.npy` of shape (N, 3) float32, loadable by `np.load` exactly like the official one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from goalflow_core.data.fileio import atomic_write
from goalflow_core.errors import InvalidParameter
from goalflow_core.model.vocabulary import validate_vocabulary

DEFAULT_HEADING_SCALE = 1.0  # metres per radian in the clustering space


def kmeans(
    points: np.ndarray, k: int, seed: int = 0, iterations: int = 50, tolerance: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """Lloyd's k-means with k-means++ seeding on (K, F) float points -> (centres (k, F) float64, labels (K,)).

    Deterministic for a given seed. Stops when no centre moves more than `tolerance` (or after `iterations`).
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or not np.isfinite(pts).all():
        raise InvalidParameter(f"kmeans needs finite (K, F) points, got shape {pts.shape}")
    if not 1 <= k <= pts.shape[0]:
        raise InvalidParameter(f"kmeans needs 1 <= k <= {pts.shape[0]} points, got k={k}; use more training scenes")
    rng = np.random.default_rng(seed)
    centres = np.empty((k, pts.shape[1]))
    centres[0] = pts[rng.integers(pts.shape[0])]
    closest = ((pts - centres[0]) ** 2).sum(-1)
    for i in range(1, k):
        total = closest.sum()
        idx = rng.choice(pts.shape[0], p=closest / total) if total > 0 else rng.integers(pts.shape[0])
        centres[i] = pts[idx]
        closest = np.minimum(closest, ((pts - centres[i]) ** 2).sum(-1))
    sq_norms = (pts**2).sum(-1)
    labels = np.zeros(pts.shape[0], dtype=np.int64)
    for _ in range(iterations):
        d2 = sq_norms[:, None] - 2.0 * pts @ centres.T + (centres**2).sum(-1)[None]  # (K, k)
        labels = d2.argmin(-1)
        counts = np.bincount(labels, minlength=k)
        sums = np.zeros_like(centres)
        np.add.at(sums, labels, pts)
        new = centres.copy()
        filled = counts > 0
        new[filled] = sums[filled] / counts[filled, None]
        point_d2 = d2[np.arange(pts.shape[0]), labels]
        for empty in np.flatnonzero(~filled):
            far = int(point_d2.argmax())
            new[empty] = pts[far]
            point_d2[far] = -1.0
        shift = np.abs(new - centres).max()
        centres = new
        if shift <= tolerance:
            break
    d2 = sq_norms[:, None] - 2.0 * pts @ centres.T + (centres**2).sum(-1)[None]
    return centres, d2.argmin(-1)


def with_mirrored(endpoints: np.ndarray) -> np.ndarray:
    """(K, 3) -> (2K, 3): the endpoints followed by their mirror images (x, -y, -heading)."""
    pts = np.asarray(endpoints, dtype=np.float64)
    return np.concatenate([pts, pts * np.array([1.0, -1.0, -1.0])], axis=0)


def build_vocabulary(
    endpoints: np.ndarray, size: int, heading_scale: float = DEFAULT_HEADING_SCALE, seed: int = 0,
    iterations: int = 50,
) -> np.ndarray:
    """(K, 3) ground-truth 4-s poses (x, y, heading) -> (size, 3) float32 vocabulary (see the module docstring)."""
    pts = validate_vocabulary(endpoints, "vocabulary endpoints").astype(np.float64)
    if heading_scale <= 0:
        raise InvalidParameter(f"heading_scale must be > 0, got {heading_scale}")
    scaled = pts * np.array([1.0, 1.0, heading_scale])
    centres, _ = kmeans(scaled, size, seed=seed, iterations=iterations)
    return (centres / np.array([1.0, 1.0, heading_scale])).astype(np.float32)


def save_vocabulary(path: str | Path, vocabulary: np.ndarray) -> Path:
    """Write (N, 3) float32 with `np.save` atomically (temp file + rename)."""
    path = Path(path)
    points = validate_vocabulary(vocabulary, str(path))
    return atomic_write(path, lambda handle: np.save(handle, points, allow_pickle=False))
