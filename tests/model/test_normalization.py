"""The trajectory representation H and its inverse."""

from __future__ import annotations

import math

import torch

from goalflow_core.model.flow.normalization import TOKEN_DIM, denormalize_trajectory, normalize_trajectory


def test_known_pose_maps_to_scaled_rotated_copies() -> None:
    tokens = normalize_trajectory(torch.tensor([[30.0, 7.5, math.pi / 2]], dtype=torch.float64))[0]
    assert tokens.shape == (TOKEN_DIM,)
    h = math.atanh(0.5)
    for i in range(10):
        a = 2 * math.pi * i / 10
        expected = [0.5 * math.cos(a) - 0.5 * math.sin(a), 0.5 * math.sin(a) + 0.5 * math.cos(a), h]
        torch.testing.assert_close(tokens[3 * i : 3 * i + 3], torch.tensor(expected, dtype=torch.float64))


def test_zero_pose_is_zero_token() -> None:
    assert torch.count_nonzero(normalize_trajectory(torch.zeros(12, 3))) == 0


def test_round_trip_float64() -> None:
    gen = torch.Generator().manual_seed(1)
    poses = torch.stack(
        (torch.rand(4, 12, generator=gen) * 80 - 10, torch.rand(4, 12, generator=gen) * 40 - 20,
         (torch.rand(4, 12, generator=gen) * 2 - 1) * 3.1),
        dim=-1,
    ).double()
    back = denormalize_trajectory(normalize_trajectory(poses))
    torch.testing.assert_close(back, poses, atol=1e-9, rtol=0)


def test_inverse_reads_copy_zero_only() -> None:
    tokens = normalize_trajectory(torch.tensor([[12.0, -3.0, 0.4]]))
    garbage = tokens.clone()
    garbage[..., 3:] = 123.0
    torch.testing.assert_close(denormalize_trajectory(garbage), denormalize_trajectory(tokens))
    torch.testing.assert_close(denormalize_trajectory(tokens), torch.tensor([[12.0, -3.0, 0.4]]), atol=1e-5, rtol=0)
