"""NAVSIM v2.2's TTC horizon: only start steps 0 .. num_poses - max(future steps) = 31 are checked. Pure numpy.

v2.2's `PDMScorer._calculate_ttc` loops `for time_idx in range(n_proposal_steps_to_evaluate + 1)` with
`n_proposal_steps_to_evaluate = num_poses - max(future_time_idcs)` = 40 - 9 (its observation ends at 4 s, so a
projection 0.9 s ahead of a later step would read past it); v1.1 loops over all 41 steps. Everything else in the
loop is unchanged, and v1.1's loop visits the same (step, projection) pairs first, in the same order, with the same
skip lists. Hence, over the same observation and ego areas:

    v2.2 TTC = 0  iff  v1.1's first failing start step (`ttc_time_idcs`, metrics.pdm's `ttc_step`) is <= 31.

So v2.2's TTC follows from the v1.1 implementation's (ttc, ttc_step) without touching metrics.pdm: a sample whose
first failure is at step 32 .. 40 passes in v2.2. (The v1.1 code reads observation frames up to 49 for those late
steps, padded past the 41 v2.2 frames; the filter discards exactly those.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

TTC_FUTURE_STEPS: tuple[int, ...] = (0, 3, 6, 9)  # np.arange(0, int(1.0 * 10), 3): 0, 0.3, 0.6, 0.9 s ahead
NUM_POSES = 40


def ttc_last_start_step(num_poses: int = NUM_POSES, future_steps: Sequence[int] = TTC_FUTURE_STEPS) -> int:
    """The last start step v2.2 checks: num_poses - max(future_steps) (31)."""
    return int(num_poses) - int(max(future_steps))


def ttc_within_horizon(ttc: np.ndarray, ttc_step: np.ndarray, last_start_step: int | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """v2.2 TTC (M,) float64 and first failing step (M,) int64 (-1 if none) from the all-steps TTC (M,) and its
    first failing start step (M,) (-1 if none): failures first met after `last_start_step` (default 31) vanish."""
    last = ttc_last_start_step() if last_start_step is None else int(last_start_step)
    ttc = np.asarray(ttc, dtype=np.float64)
    step = np.asarray(ttc_step, dtype=np.int64)
    late = (ttc < 1.0) & (step > last)
    return np.where(late, 1.0, ttc), np.where(late, -1, step)
