"""Euler solver and path against closed forms; the solver's import boundary."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from goalflow_core.model.flow.path import interpolate, sample_path, source_noise, target_velocity
from goalflow_core.model.flow.schedule import shifted_time_grid
from goalflow_core.model.flow.solver import euler_solve


@pytest.mark.parametrize("steps", [1, 2, 4, 8])
def test_constant_velocity_reaches_known_endpoint(steps: int) -> None:
    x_0 = torch.tensor([[1.0, -2.0]])
    c = torch.tensor([[0.5, 3.0]])
    out = euler_solve(lambda x, t: c.expand_as(x), x_0, shifted_time_grid(steps, 3.0), keep_path=True)
    torch.testing.assert_close(out.x_1, torch.tensor([[1.5, 1.0]]))
    assert len(out.path) == steps + 1
    torch.testing.assert_close(out.path[0], x_0)


@pytest.mark.parametrize("steps", [1, 2, 4, 8])
def test_time_dependent_field_euler_error_is_exact(steps: int) -> None:
    # dx/dt = 2t from 0: exact x(1) = 1; Euler on the uniform grid gives sum 2 (k/n)(1/n) = (n - 1) / n
    out = euler_solve(lambda x, t: 2 * t * torch.ones_like(x), torch.zeros(1), shifted_time_grid(steps, 1.0))
    assert float(out.x_1) == pytest.approx((steps - 1) / steps, abs=1e-6)
    assert out.path == ()


def test_oracle_velocity_of_straight_path_lands_on_x1_in_one_step() -> None:
    gen = torch.Generator().manual_seed(0)
    x_1 = torch.randn(3, 12, 30, generator=gen)
    x_0 = source_noise((3, 12, 30), 0.1, gen)
    out = euler_solve(lambda x, t: target_velocity(x_0, x_1), x_0, shifted_time_grid(1, 3.0))
    torch.testing.assert_close(out.x_1, x_1)


def test_path_interpolation_and_noise() -> None:
    x_0, x_1 = torch.zeros(2, 12, 30), torch.ones(2, 12, 30)
    x_t = interpolate(x_0, x_1, torch.tensor([0.25, 1.0]))
    assert float(x_t[0].mean()) == pytest.approx(0.25) and float(x_t[1].mean()) == pytest.approx(1.0)
    noise = source_noise((64, 12, 30), 0.1, torch.Generator().manual_seed(3))
    assert torch.count_nonzero(noise[:, 0]) == 0
    assert float(noise[:, 1:].std()) == pytest.approx(0.1, rel=0.05)
    sample = sample_path(x_1, 0.1, torch.Generator().manual_seed(3))
    torch.testing.assert_close(sample.v_t, x_1 - sample.x_0)
    torch.testing.assert_close(sample.x_t, interpolate(sample.x_0, x_1, sample.t))


def test_flow_solver_imports_neither_perception_nor_goal() -> None:
    code = (
        "import sys, goalflow_core.model.flow.solver, goalflow_core.model.flow.path, "
        "goalflow_core.model.flow.schedule, goalflow_core.model.flow.denoiser;"
        "print([m for m in sys.modules if m.endswith(('model.perception', 'model.goal', 'model.features'))])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
