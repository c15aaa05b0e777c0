"""The fast paths of the PDM scorer against their plain definitions (equal results, not timings)."""

from __future__ import annotations

import numpy as np

from goalflow_core.metrics.comfort import _BLAS_BLOCK_ROWS, savgol_filter, savgol_matrix


def test_savgol_filter_of_a_large_batch_is_the_filter_of_each_row_block() -> None:
    rng = np.random.default_rng(11)
    x = rng.normal(0.0, 3.0, (2 * _BLAS_BLOCK_ROWS + 37, 41))
    matrix = savgol_matrix(41, 8, 2)
    got = savgol_filter(x, 8, 2)
    assert got.shape == x.shape
    for start in range(0, len(x), _BLAS_BLOCK_ROWS):  # the blocks are exactly what a batch of that size gives
        np.testing.assert_array_equal(got[start:start + _BLAS_BLOCK_ROWS],
                                      savgol_filter(x[start:start + _BLAS_BLOCK_ROWS], 8, 2))
    np.testing.assert_allclose(got, np.einsum("ij,mj->mi", matrix, x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(savgol_filter(x[0], 8, 2), got[0], rtol=0, atol=1e-12)  # 1-D input still works


def test_first_event_of_each_pair_is_the_lexsort_first() -> None:
    from goalflow_core.metrics.pdm import _first_per_pair

    rng = np.random.default_rng(12)
    sample, track, order = rng.integers(0, 9, 3000), rng.integers(0, 7, 3000), rng.integers(0, 160, 3000)
    perm = np.lexsort((order, track, sample))  # the plain definition: sort by pair, then order (stable)
    keys = np.stack([sample[perm], track[perm]], axis=1)
    first = np.ones(len(perm), dtype=bool)
    first[1:] = (keys[1:] != keys[:-1]).any(axis=1)
    np.testing.assert_array_equal(_first_per_pair(sample, track, order), perm[first])  # ties keep input order
    assert len(_first_per_pair(sample[:0], track[:0], order[:0])) == 0
