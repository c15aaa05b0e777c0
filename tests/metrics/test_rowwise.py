"""metrics.rowwise: a row's product never depends on its batch, and the banded shortcut keeps every bit of the full
column-by-column accumulation."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_core.metrics.comfort import savgol_matrix
from goalflow_core.metrics.rowwise import rowwise_matvec


def _every_column(matrix: np.ndarray, rows: np.ndarray) -> np.ndarray:
    out = np.zeros(rows.shape[:-1] + (matrix.shape[0],))
    for j in range(matrix.shape[1]):
        out += rows[..., j, None] * matrix[:, j]
    return out


@pytest.mark.parametrize(("n", "window", "poly", "deriv"), [(41, 8, 2, 0), (55, 15, 2, 1), (36, 5, 3, 2)])
def test_the_banded_product_has_the_bits_of_the_full_one_and_of_each_row_alone(n, window, poly, deriv):
    rng = np.random.default_rng(n)
    matrix = savgol_matrix(n, window, poly, deriv, 0.1)
    assert (matrix == 0).mean() > 0.5  # a band: most columns touch few outputs
    rows = rng.normal(size=(129, n)) * rng.uniform(0.01, 50, size=(129, 1))
    banded = rowwise_matvec(matrix, rows)
    assert np.array_equal(banded.view(np.int64), _every_column(matrix, rows).view(np.int64))
    alone = np.concatenate([rowwise_matvec(matrix, rows[i:i + 1]) for i in range(len(rows))])
    assert np.array_equal(banded.view(np.int64), alone.view(np.int64))


def test_a_row_with_inf_spreads_nan_as_a_dense_product_does():
    matrix = savgol_matrix(41, 8, 2, 0, 0.1)
    rows = np.ones((2, 41))
    rows[1, 3] = np.inf
    with np.errstate(invalid="ignore"):
        out = rowwise_matvec(matrix, rows)
        expected = _every_column(matrix, rows)
    assert np.array_equal(out, expected, equal_nan=True) and np.isnan(out[1]).any()
