"""Encodings against hand-written formulas."""

from __future__ import annotations

import math

import pytest
import torch

from goalflow_core.model.encodings import (
    RotaryPositionEncoding,
    SinusoidalPosEmb,
    apply_rotary,
    pos2posemb2d,
    rotate_every_two,
)


def test_pos2posemb2d_matches_hand_formula_in_y_x_order_interleaved() -> None:
    x, y = 1.5, -0.25
    emb = pos2posemb2d(torch.tensor([[x, y, 0.7]]), num_pos_feats=4)[0]
    # F = 4: dim_t = [1, 1, 10000^(2/4), 10000^(2/4)] = [1, 1, 100, 100]; raw metres x 2 pi
    def axis(v: float) -> list[float]:
        a = 2 * math.pi * v
        return [math.sin(a / 1), math.cos(a / 1), math.sin(a / 100), math.cos(a / 100)]

    expected = torch.tensor(axis(y) + axis(x))
    torch.testing.assert_close(emb, expected, atol=1e-6, rtol=0)


def test_pos2posemb2d_ignores_heading_and_keeps_leading_dims() -> None:
    pts = torch.tensor([[[3.0, 4.0, 0.0], [3.0, 4.0, 2.0]]])
    emb = pos2posemb2d(pts, 8)
    assert emb.shape == (1, 2, 16)
    torch.testing.assert_close(emb[0, 0], emb[0, 1])


def test_sinusoidal_pos_emb_is_sin_block_then_cos_block() -> None:
    t = torch.tensor([0.3])
    emb = SinusoidalPosEmb(8)(t)[0]
    freqs = [math.exp(-k * math.log(10000) / 3) for k in range(4)]  # half - 1 = 3
    expected = [math.sin(0.3 * f) for f in freqs] + [math.cos(0.3 * f) for f in freqs]
    torch.testing.assert_close(emb, torch.tensor(expected), atol=1e-6, rtol=0)
    assert SinusoidalPosEmb(8)(torch.tensor([[0.3]])).shape == (1, 1, 8)


def test_rotary_pairs_frequencies_and_rotates_pairs() -> None:
    cos, sin = RotaryPositionEncoding(4)(torch.arange(3))
    assert cos.shape == sin.shape == (3, 4)
    p = 2.0  # position 2; frequencies [1, 10000^(-2/4) = 0.01], each used twice
    torch.testing.assert_close(cos[2], torch.tensor([math.cos(p), math.cos(p), math.cos(0.01 * p), math.cos(0.01 * p)]))
    x = torch.tensor([1.0, 2.0, 3.0, 4.0])
    torch.testing.assert_close(rotate_every_two(x), torch.tensor([-2.0, 1.0, -4.0, 3.0]))
    rotated = apply_rotary(x, cos[2], sin[2])
    c0, s0, c1, s1 = math.cos(p), math.sin(p), math.cos(0.01 * p), math.sin(0.01 * p)
    expected = torch.tensor([1 * c0 - 2 * s0, 2 * c0 + 1 * s0, 3 * c1 - 4 * s1, 4 * c1 + 3 * s1])
    torch.testing.assert_close(rotated, expected)


def test_rotary_dot_product_depends_only_on_relative_position() -> None:
    gen = torch.Generator().manual_seed(0)
    q, k = torch.randn(8, generator=gen), torch.randn(8, generator=gen)
    cos, sin = RotaryPositionEncoding(8)(torch.arange(10))
    dots = [float(apply_rotary(q, cos[i + 3], sin[i + 3]) @ apply_rotary(k, cos[i], sin[i])) for i in range(5)]
    assert max(dots) - min(dots) == pytest.approx(0.0, abs=1e-5)
