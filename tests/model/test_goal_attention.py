"""The goal decoders' self-attention path: SDPA (default) against torch's fused fast path; keys unchanged."""

from __future__ import annotations

import torch
from torch import nn

from goalflow_core.model.goal import GoalModuleConfig, GoalScorerHead, SdpaDecoderLayer

PORT_TOLERANCE = 3e-5  # the port's golden tolerance on logits


def _pair(d_model: int = 64, heads: int = 4) -> tuple[SdpaDecoderLayer, nn.TransformerDecoderLayer]:
    torch.manual_seed(0)
    ours = SdpaDecoderLayer(d_model, heads, dim_feedforward=96, dropout=0.0, batch_first=True).eval()
    plain = nn.TransformerDecoderLayer(d_model, heads, dim_feedforward=96, dropout=0.0, batch_first=True).eval()
    plain.load_state_dict(ours.state_dict())
    return ours, plain


def test_sdpa_layer_is_exactly_torchs_gradient_path_and_close_to_its_fast_path() -> None:
    ours, plain = _pair()
    gen = torch.Generator().manual_seed(1)
    tgt, memory = torch.randn(2, 300, 64, generator=gen), torch.randn(2, 300, 64, generator=gen)
    assert list(ours.state_dict()) == list(plain.state_dict())
    with torch.inference_mode():
        sdpa = ours(tgt, memory)
        fused = plain(tgt, memory)  # no gradient: torch takes `_native_multi_head_attention` for self-attention
        ours.native_self_attention = True
        ours_fused = ours(tgt, memory)
    slow = plain(tgt, memory)  # with a gradient torch takes the SDPA path of F.multi_head_attention_forward
    assert torch.equal(sdpa, slow.detach())
    assert torch.equal(ours_fused, fused)
    assert (sdpa - fused).abs().max() < PORT_TOLERANCE


def test_head_switches_both_decoders_and_logits_stay_within_tolerance() -> None:
    torch.manual_seed(0)
    head = GoalScorerHead(32, GoalModuleConfig(num_heads=4, ffn_dim=48, num_layers=2, vocabulary_size=128)).eval()
    layers = [*head._voc_decoder.layers, *head._tf_decoder2.layers]
    assert all(isinstance(layer, SdpaDecoderLayer) and not layer.native_self_attention for layer in layers)
    gen = torch.Generator().manual_seed(2)
    bev, status = torch.randn(1, 64, 32, generator=gen), torch.randn(1, 32, generator=gen)
    vocabulary = torch.randn(128, 3, generator=gen) * 20
    with torch.inference_mode():
        sdpa = head(bev, status, vocabulary)
        head.set_native_self_attention(True)
        assert all(layer.native_self_attention for layer in layers)
        fused = head(bev, status, vocabulary)  # a separate cache entry: the attention path is part of its key
        assert head.vocabulary_cache.last_source == "computed"
    for x, y in zip(sdpa, fused, strict=True):
        assert (x - y).abs().max() < PORT_TOLERANCE
