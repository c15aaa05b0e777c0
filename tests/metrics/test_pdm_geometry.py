"""The fast paths of the PDM scorer against their plain definitions (equal results, not timings)."""

from __future__ import annotations

import numpy as np

from goalflow_core.metrics.comfort import savgol_filter, savgol_matrix


def test_savgol_filter_of_a_row_does_not_depend_on_its_batch() -> None:
    rng = np.random.default_rng(11)
    x = rng.normal(0.0, 3.0, (549, 41))
    matrix = savgol_matrix(41, 8, 2)
    got = savgol_filter(x, 8, 2)
    assert got.shape == x.shape
    for start, stop in ((0, 1), (5, 9), (100, 357), (500, 549)):  # bit-identical in any batch
        np.testing.assert_array_equal(got[start:stop], savgol_filter(x[start:stop], 8, 2))
    np.testing.assert_allclose(got, x @ matrix.T, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(savgol_filter(x[0], 8, 2), got[0])  # 1-D input still works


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
