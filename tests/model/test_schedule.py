"""The shifted time grid."""

from __future__ import annotations

import pytest
import torch

from goalflow_core.model.flow.schedule import shifted_time_grid


def test_release_grid_alpha3_five_steps() -> None:
    # tau_k = u / (3 - 2u), u = k/5  ->  k / (15 - 2k)
    expected = torch.tensor([0.0, 1 / 13, 2 / 11, 3 / 9, 4 / 7, 1.0])
    grid = shifted_time_grid(5, 3.0)
    torch.testing.assert_close(grid, expected)
    torch.testing.assert_close(grid, torch.tensor([0.0, 0.0769, 0.1818, 0.3333, 0.5714, 1.0]), atol=5e-5, rtol=0)


def test_alpha_one_is_uniform_and_shift_shortens_early_steps() -> None:
    torch.testing.assert_close(shifted_time_grid(4, 1.0), torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0]))
    steps = shifted_time_grid(10, 3.0).diff()
    assert bool((steps[1:] > steps[:-1]).all())


@pytest.mark.parametrize(("steps", "alpha"), [(0, 3.0), (5, 0.0)])
def test_bad_arguments_raise(steps: int, alpha: float) -> None:
    with pytest.raises(ValueError):
        shifted_time_grid(steps, alpha)
