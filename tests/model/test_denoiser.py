"""The flow denoiser: quirks, condition dropout and the release's key names."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from goalflow_core.model.encodings import RotaryPositionEncoding, apply_rotary
from goalflow_core.model.flow.denoiser import (
    AttentionMaskMode,
    ConditionDropout,
    CustomSelfAttention,
    DenoiserConfig,
    FlowDenoiser,
    ParallelAttentionLayer,
    TimeConditioning,
    attention_bias,
    rotate_qk_into_heads,
)
from tests.model.literal_denoiser import literal_release_forward

D = 16
CFG = DenoiserConfig(num_layers=2, num_heads=2, ffn_dim=32, dropout=0.0)


def _denoiser(cfg: DenoiserConfig = CFG) -> FlowDenoiser:
    torch.manual_seed(0)
    return FlowDenoiser(D, cfg).eval()


def _inputs(seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(3, 12, 30, generator=gen), torch.randn(3, 2, D, generator=gen)


def test_release_bool_mask_is_added_as_plus_one() -> None:
    bias = attention_bias(4, AttentionMaskMode.ADD_ONE_FAR, torch.device("cpu"))
    expected = torch.tensor([[0, 0, 1, 1], [0, 0, 0, 1], [1, 0, 0, 0], [1, 1, 0, 0]], dtype=torch.float32)
    torch.testing.assert_close(bias, expected)
    band = attention_bias(4, AttentionMaskMode.BAND_ONLY, torch.device("cpu"))
    assert float(band[0, 1]) == 0.0 and float(band[0, 2]) == float("-inf")
    assert attention_bias(4, AttentionMaskMode.NONE, torch.device("cpu")) is None


def test_attention_applies_rotary_on_full_width_before_head_split() -> None:
    torch.manual_seed(1)
    attn = CustomSelfAttention(D, 2, 0.0, rotary_full_width=True).eval()
    x = torch.randn(1, 5, D)
    rotary = RotaryPositionEncoding(D)(torch.arange(5))
    bias = attention_bias(5, AttentionMaskMode.ADD_ONE_FAR, torch.device("cpu"))
    w_q, w_k, w_v = attn.in_proj_weight.chunk(3)
    b_q, b_k, b_v = attn.in_proj_bias.chunk(3)
    # hand version: q scaled by 1/sqrt(Dh), rotated over all D, then split into 2 heads of 8
    q = apply_rotary((x @ w_q.T + b_q) / math.sqrt(8), *rotary)[0]
    k = apply_rotary(x @ w_k.T + b_k, *rotary)[0]
    v = (x @ w_v.T + b_v)[0]
    heads = []
    for h in range(2):
        s = slice(8 * h, 8 * h + 8)
        heads.append(torch.softmax(q[:, s] @ k[:, s].T + bias, dim=-1) @ v[:, s])
    expected = attn.out_proj(torch.cat(heads, dim=-1))
    phases = RotaryPositionEncoding(D).phases(torch.arange(5))
    with torch.no_grad():
        torch.testing.assert_close(attn(x, phases, bias)[0], expected, atol=1e-5, rtol=1e-5)


def test_type_embedding_reaches_value_only_when_asked() -> None:
    torch.manual_seed(2)
    layer = ParallelAttentionLayer(D, CFG).eval()
    with torch.no_grad():  # zero q/k projections: attention depends on the mask only, so only v can see types
        layer.sa1.in_proj_weight[: 2 * D] = 0
        layer.sa1.in_proj_bias[: 2 * D] = 0
    seq = torch.randn(1, 6, D)
    rotary = RotaryPositionEncoding(D).phases(torch.arange(6))
    types_a, types_b = torch.randn(1, 6, D), torch.randn(1, 6, D)
    with torch.no_grad():
        torch.testing.assert_close(layer(seq, types_a, rotary, None), layer(seq, types_b, rotary, None))
        layer.type_embedding_on_value = True
        assert not torch.allclose(layer(seq, types_a, rotary, None), layer(seq, types_b, rotary, None))


def test_force_dropout_zeroes_everything_including_x_t() -> None:
    net = _denoiser()
    (x_a, c_a), (x_b, c_b) = _inputs(1), _inputs(2)
    t = torch.tensor(0.4)
    with torch.no_grad():
        v_a = net(x_a, t, c_a, ConditionDropout.FORCE)
        v_b = net(x_b, t, c_b, ConditionDropout.FORCE)
        torch.testing.assert_close(v_a, v_b)  # neither x_t nor the conditions reach the output
        assert not torch.allclose(v_a, net(x_a, torch.tensor(0.9), c_a, ConditionDropout.FORCE))  # time still does
        keep_traj = _denoiser(replace(CFG, force_dropout_zeroes_trajectory=False))
        force = ConditionDropout.FORCE
        assert not torch.allclose(keep_traj(x_a, t, c_a, force), keep_traj(x_b, t, c_a, force))


def test_goal_dropout_zeroes_only_the_goal_token() -> None:
    net = _denoiser()
    x, c = _inputs(3)
    other_goal = c.clone()
    other_goal[:, 1] = torch.randn(3, D)
    zero_goal = c.clone()
    zero_goal[:, 1] = 0
    other_env = c.clone()
    other_env[:, 0] = torch.randn(3, D)
    t = torch.tensor(0.2)
    with torch.no_grad():
        v = net(x, t, c, ConditionDropout.GOAL)
        torch.testing.assert_close(v, net(x, t, other_goal, ConditionDropout.GOAL))
        torch.testing.assert_close(v, net(x, t, zero_goal, ConditionDropout.NONE))
        assert not torch.allclose(v, net(x, t, c, ConditionDropout.NONE))
        assert not torch.allclose(v, net(x, t, other_env, ConditionDropout.GOAL))


def test_release_key_names_and_shapes() -> None:
    keys = {k: tuple(v.shape) for k, v in _denoiser().state_dict().items()}
    assert keys["sigma_encoder.1.weight"] == (D, D) and keys["sigma_encoder.3.weight"] == (D, D)
    assert keys["sigma_proj_layer.weight"] == (D, 2 * D)  # time embedding concatenated, then projected
    assert keys["trajectory_encoder.weight"] == (D, 30)
    assert keys["type_embedding.weight"] == (30, D)
    assert keys["global_attention_layers.1.sa1.in_proj_weight"] == (3 * D, D)
    assert keys["global_attention_layers.0.ffn_12.0.weight"] == (32, D)
    assert keys["global_attention_layers.0.ffn_12.3.weight"] == (D, 32)
    assert "global_attention_layers.0.norm_122.weight" in keys and "global_attention_layers.0.norm_1.bias" in keys
    assert keys["decoder_mlp.2.weight"] == (30, D)
    assert len(keys) == 4 + 2 + 2 + 1 + 2 * 12 + 4


def test_bad_shapes_raise() -> None:
    with pytest.raises(ValueError, match="denoiser got"):
        _denoiser()(torch.zeros(2, 11, 30), torch.tensor(0.0), torch.zeros(2, 2, D))


def test_alternative_time_conditioning_and_goal_type_dropout_flags() -> None:
    x, c = _inputs(4)
    t = torch.tensor(0.5)
    added = _denoiser(replace(CFG, time_conditioning=TimeConditioning.ADD))
    with torch.no_grad():
        v = added(x, t, c)
        added.sigma_proj_layer.weight.mul_(3.0)  # unused in ADD mode
        torch.testing.assert_close(added(x, t, c), v)
        release = _denoiser()
        release.sigma_proj_layer.weight.mul_(3.0)
        assert not torch.allclose(release(x, t, c), _denoiser()(x, t, c))
        hide_type = _denoiser(replace(CFG, goal_dropout_zeroes_type_embedding=True))
        keep_type = _denoiser()
        assert not torch.allclose(hide_type(x, t, c, ConditionDropout.GOAL), keep_type(x, t, c, ConditionDropout.GOAL))
        torch.testing.assert_close(hide_type(x, t, c), keep_type(x, t, c))  # same weights, no dropout: identical


@pytest.mark.parametrize("changes", [
    {},
    {"time_conditioning": TimeConditioning.ADD},
    {"rotary_full_width": False, "attention_mask": AttentionMaskMode.BAND_ONLY},
    {"type_embedding_on_value": True, "attention_mask": AttentionMaskMode.NONE},
    {"force_dropout_zeroes_trajectory": False, "goal_dropout_zeroes_type_embedding": True},
])
def test_forward_equals_theliteral_release_forward(changes: dict) -> None:
    # the fast forward folds the input projections into the first layer and skips the last layer's condition
    # outputs; it must give the release's numbers for every flag, dropout mode, shared or per-row condition and time
    net = _denoiser(replace(CFG, **changes))
    x, c = _inputs(5)
    with torch.no_grad():
        for dropout in ConditionDropout:
            for t in (torch.tensor(0.3), torch.tensor([0.1, 0.5, 0.9])):
                expected = literal_release_forward(net, x, t, c, dropout)
                torch.testing.assert_close(net(x, t, c, dropout), expected, atol=2e-5, rtol=1e-4)
            shared = c[:1]
            expected = literal_release_forward(net, x, torch.tensor(0.7), shared, dropout)
            torch.testing.assert_close(net(x, torch.tensor(0.7), shared, dropout), expected, atol=2e-5, rtol=1e-4)


def test_training_gradients_reach_every_parameter_through_the_folded_first_layer() -> None:
    net = _denoiser().train()
    x, c = _inputs(6)
    net(x, torch.rand(3), c).square().mean().backward()
    missing = [name for name, p in net.named_parameters() if p.grad is None]
    assert missing == []
    assert float(net.trajectory_encoder.weight.grad.abs().sum()) > 0
    assert float(net.global_attention_layers[0].sa1.in_proj_weight.grad.abs().sum()) > 0


@pytest.mark.parametrize("full_width", [True, False])
def test_rotation_into_heads_equals_the_release_rotation_then_head_split(full_width: bool) -> None:
    gen = torch.Generator().manual_seed(7)
    B, L, H = 3, 6, 2
    qk = torch.randn(B, L, 3 * D, generator=gen)[..., : 2 * D]  # a slice, as the attention passes it
    encoding = RotaryPositionEncoding(D)
    cos, sin = encoding(torch.arange(L))
    q, k = qk[..., :D], qk[..., D:]
    if full_width:
        q, k = apply_rotary(q, cos, sin), apply_rotary(k, cos, sin)
    heads = []
    for x in (q, k):
        x = x.reshape(B, L, H, D // H).transpose(1, 2)  # (B, H, L, Dh)
        if not full_width:
            x = apply_rotary(x, cos[:, : D // H], sin[:, : D // H])
        heads.append(x.reshape(B * H, L, D // H))
    expected = torch.stack(heads)  # (2, BH, L, Dh)
    got = rotate_qk_into_heads(qk, encoding.phases(torch.arange(L)), H, full_width)
    torch.testing.assert_close(got, expected)
    trainable = qk.clone().requires_grad_(True)  # the autograd path gives the same values
    torch.testing.assert_close(rotate_qk_into_heads(trainable, encoding.phases(torch.arange(L)), H, full_width), got)
