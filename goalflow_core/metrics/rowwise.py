"""Products whose result for one row never depends on the other rows of the batch. No I/O.

A trajectory's scores must be the same whether it is scored alone, with the named trajectories or with every
sample. BLAS / LAPACK products and `np.einsum` may change their blocking, threading and summation order with the
batch size, which moves results at the 1e-16 level: enough to flip a comfort or TTC threshold in rare cases (even
`sum(axis=-1)` is not safe: numpy picks its loop order from the array's shape). These products accumulate column
by column with elementwise operations only, so every output element sees the same operations in the same order.
"""

from __future__ import annotations

import numpy as np


def rowwise_matvec(matrix: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """matrix (n, m) applied to each row of rows (..., m) -> (..., n), row by row (see the module docstring).

    Column j only updates the outputs from its first to its last non-zero entry (a Savitzky-Golay matrix is a
    band plus its edge rows): the terms left out are exact zeros, so every output has the same bits as the full
    accumulation (a sum that starts at +0 never becomes -0). Rows holding inf or NaN take the full loop, where
    0 * inf spreads NaN as a dense product does.
    """
    rows = np.asarray(rows, dtype=np.float64)
    matrix = np.asarray(matrix, dtype=np.float64)
    out = np.zeros(rows.shape[:-1] + (matrix.shape[0],))
    full = not np.isfinite(rows).all()
    nonzero = matrix != 0.0
    for j in range(matrix.shape[1]):
        where = np.flatnonzero(nonzero[:, j])
        if full:
            out += rows[..., j, None] * matrix[:, j]
        elif len(where):
            low, high = int(where[0]), int(where[-1]) + 1
            out[..., low:high] += rows[..., j, None] * matrix[low:high, j]
    return out
