"""k-means vocabulary: known clusters are recovered, scaling is undone, files match the official layout."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.vocabulary import load_vocabulary
from goalflow_core.training.vocabulary import build_vocabulary, kmeans, save_vocabulary, with_mirrored

TRUE_CENTRES = np.array([[10.0, 0.0, 0.0], [30.0, 5.0, 0.3], [20.0, -12.0, -0.8], [5.0, 8.0, 1.2]])


def _blobs(n_per: int = 200, spread: float = 0.3, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([c + rng.normal(0.0, spread, (n_per, 3)) * [1, 1, 0.05] for c in TRUE_CENTRES])


def _match_error(found: np.ndarray, truth: np.ndarray) -> float:
    d = np.linalg.norm(found[:, None] - truth[None], axis=-1)
    assert sorted(d.argmin(1).tolist()) == list(range(len(truth)))  # one centre per true cluster
    return float(d.min(1).max())


def test_kmeans_recovers_known_clusters() -> None:
    points = _blobs()
    centres, labels = kmeans(points, 4, seed=0)
    assert _match_error(centres, TRUE_CENTRES) < 0.1
    assert np.bincount(labels, minlength=4).tolist() == [200, 200, 200, 200]


def test_kmeans_is_deterministic_and_uses_every_centre() -> None:
    points = _blobs(n_per=5)
    a, la = kmeans(points, 12, seed=3)
    b, _ = kmeans(points, 12, seed=3)
    np.testing.assert_array_equal(a, b)
    assert len(np.unique(la)) == 12  # no empty cluster survives


def test_build_vocabulary_unscales_heading_and_saves_official_layout(tmp_path) -> None:
    points = _blobs()
    vocab = build_vocabulary(points, 4, heading_scale=10.0, seed=0)
    assert vocab.shape == (4, 3) and vocab.dtype == np.float32
    assert _match_error(vocab, TRUE_CENTRES) < 0.1  # headings back in radians
    path = save_vocabulary(tmp_path / "cluster_points_4_.npy", vocab)
    raw = np.load(path)
    assert raw.shape == (4, 3) and raw.dtype == np.float32
    np.testing.assert_array_equal(load_vocabulary(path, 4), vocab)


def test_with_mirrored_doubles_and_reflects() -> None:
    out = with_mirrored(np.array([[10.0, 2.0, 0.5]]))
    np.testing.assert_array_equal(out, [[10.0, 2.0, 0.5], [10.0, -2.0, -0.5]])


def test_too_few_endpoints_is_a_clear_error() -> None:
    with pytest.raises(InvalidParameter, match="use more training scenes"):
        build_vocabulary(np.zeros((3, 3)), 8)
