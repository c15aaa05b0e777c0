"""Behaviour of the perception trunk: shapes, the reversed-normalisation quirk, fusion layout, heads, config."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
import torch.nn.functional as F

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.backbones.small_cnn import SmallLidarEncoder
from goalflow_core.model.fusion import GPTFusion, SelfAttention
from goalflow_core.model.perception import (
    AgentHead,
    PerceptionConfig,
    TransfuserBackbone,
    make_bev_downscale,
    make_bev_semantic_head,
    normalize_image,
)


@pytest.fixture(scope="module")
def demo_backbone() -> TransfuserBackbone:
    torch.manual_seed(0)
    return TransfuserBackbone(PerceptionConfig.demo()).eval()


def _demo_inputs(batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(1)
    config = PerceptionConfig.demo()
    image = torch.rand(batch, 3, *config.camera_size, generator=gen)
    lidar = (torch.rand(batch, 1, 256, 256, generator=gen) > 0.9).float()
    return image, lidar


def test_normalize_image_uses_reversed_imagenet_constants() -> None:
    image = torch.full((1, 3, 2, 3), 0.5)
    out = normalize_image(image)
    expected = [(0.5 - 0.406) / 0.225, (0.5 - 0.456) / 0.224, (0.5 - 0.485) / 0.229]
    for channel, value in enumerate(expected):
        torch.testing.assert_close(out[0, channel], torch.full((2, 3), value))


def test_backbone_feeds_reversed_normalised_image_to_encoder(demo_backbone: TransfuserBackbone) -> None:
    captured: list[torch.Tensor] = []
    hook = demo_backbone.image_encoder.blocks.register_forward_pre_hook(lambda _m, args: captured.append(args[0]))
    try:
        image = torch.empty(1, 3, 128, 512)
        image[:, 0], image[:, 1], image[:, 2] = 0.406, 1.0, 0.0  # R = the reversed mean's first entry
        _, lidar = _demo_inputs(1)
        with torch.no_grad():
            demo_backbone(image, lidar)
    finally:
        hook.remove()
    seen = captured[0]
    torch.testing.assert_close(seen[0, 0], torch.zeros(128, 512))
    torch.testing.assert_close(seen[0, 1], torch.full((128, 512), (1.0 - 0.456) / 0.224))
    torch.testing.assert_close(seen[0, 2], torch.full((128, 512), -0.485 / 0.229))


def test_gpt_fusion_token_layout_round_trips() -> None:
    """With no blocks and zero pos_emb the GPT is ln_f per token, so any mix-up of the reshapes shows."""
    gpt = GPTFusion(n_embd=8, n_head=2, n_layer=0, img_anchors=(2, 4), lidar_anchors=(3, 2)).eval()
    image = torch.randn(2, 8, 2, 4)
    lidar = torch.randn(2, 8, 3, 2)
    img_out, lidar_out = gpt(image, lidar)
    expected_img = F.layer_norm(image.permute(0, 2, 3, 1), (8,)).permute(0, 3, 1, 2)
    expected_lidar = F.layer_norm(lidar.permute(0, 2, 3, 1), (8,)).permute(0, 3, 1, 2)
    torch.testing.assert_close(img_out, expected_img)
    torch.testing.assert_close(lidar_out, expected_lidar)


def test_gpt_fusion_official_shapes_and_cross_modal_attention() -> None:
    torch.manual_seed(0)
    gpt = GPTFusion().eval()
    assert tuple(gpt.pos_emb.shape) == (1, 320, 256)
    image = torch.randn(2, 256, 8, 32)
    lidar = torch.randn(2, 256, 8, 8)
    with torch.no_grad():
        img_out, lidar_out = gpt(image, lidar)
        lidar_changed = lidar.clone()
        lidar_changed[0, :, 3, 5] += 5.0 * torch.randn(256)  # not constant: LN would cancel it
        img_out2, _ = gpt(image, lidar_changed)
    assert tuple(img_out.shape) == (2, 256, 8, 32) and tuple(lidar_out.shape) == (2, 256, 8, 8)
    assert (img_out2[0] - img_out[0]).abs().max() > 1e-4  # one LiDAR token reaches the image tokens
    torch.testing.assert_close(img_out2[1], img_out[1], rtol=0, atol=0)  # and never another sample


def test_gpt_fusion_rejects_a_grid_that_is_not_the_anchor_grid() -> None:
    gpt = GPTFusion(n_embd=16, n_head=4)
    with pytest.raises(ValueError, match="expects image"):
        gpt(torch.zeros(1, 16, 8, 16), torch.zeros(1, 16, 8, 8))


def test_self_attention_equals_explicit_softmax_formula() -> None:
    torch.manual_seed(0)
    attn = SelfAttention(n_embd=12, n_head=3, attn_pdrop=0.1, resid_pdrop=0.1).eval()
    x = torch.randn(2, 5, 12)
    with torch.no_grad():
        q = attn.query(x).view(2, 5, 3, 4).transpose(1, 2)
        k = attn.key(x).view(2, 5, 3, 4).transpose(1, 2)
        v = attn.value(x).view(2, 5, 3, 4).transpose(1, 2)
        weights = torch.softmax(q @ k.transpose(-2, -1) / math.sqrt(4), dim=-1)
        expected = attn.proj((weights @ v).transpose(1, 2).reshape(2, 5, 12))
        torch.testing.assert_close(attn(x), expected)


def test_fuse_features_adds_upsampled_gpt_output_residually(demo_backbone: TransfuserBackbone) -> None:
    stage = 1
    n_embd = demo_backbone.config.gpt_n_embd
    channels = demo_backbone.config.lidar_stage_channels[stage]
    image = torch.randn(1, n_embd, 16, 64)  # larger than the 8 x 32 anchors: pooled, then upsampled back
    lidar = torch.randn(1, channels, 32, 32)
    conv = demo_backbone.img_channel_to_lidar[stage]
    saved = (conv.weight.detach().clone(), conv.bias.detach().clone())
    try:
        with torch.no_grad():
            conv.weight.zero_()
            conv.bias.copy_(torch.arange(channels, dtype=torch.float32))
            img_out, lidar_out = demo_backbone.fuse_features(image, lidar, stage)
    finally:
        with torch.no_grad():
            conv.weight.copy_(saved[0])
            conv.bias.copy_(saved[1])
    assert img_out.shape == image.shape and lidar_out.shape == lidar.shape
    torch.testing.assert_close(
        lidar_out - lidar, torch.arange(channels, dtype=torch.float32).view(1, -1, 1, 1).expand_as(lidar)
    )
    assert (img_out - image).abs().max() > 1e-3


def test_demo_forward_shapes_deterministic_and_batch_independent(demo_backbone: TransfuserBackbone) -> None:
    image, lidar = _demo_inputs(2)
    with torch.no_grad():
        fused, topdown = demo_backbone(image, lidar)
        fused_again, topdown_again = demo_backbone(image, lidar)
        fused_single, _ = demo_backbone(image[1:], lidar[1:])
    config = PerceptionConfig.demo()
    assert tuple(fused.shape) == (2, config.c5_channels, 8, 8)
    assert tuple(topdown.shape) == (2, config.bev_features_channels, 64, 64)
    assert torch.equal(fused, fused_again) and torch.equal(topdown, topdown_again)
    torch.testing.assert_close(fused_single[0], fused[1], rtol=1e-4, atol=1e-5)
    assert not torch.allclose(fused[0], fused[1])


def test_demo_train_mode_applies_dropout_eval_mode_does_not() -> None:
    torch.manual_seed(0)
    backbone = TransfuserBackbone(PerceptionConfig.demo())
    # Small inputs keep this cheap: the encoders are fully convolutional and the fusion pools to the anchors.
    image = torch.rand(1, 3, 32, 128, generator=torch.Generator().manual_seed(3))
    lidar = torch.rand(1, 1, 64, 64, generator=torch.Generator().manual_seed(4))
    backbone.train()
    with torch.no_grad():
        a, _ = backbone(image, lidar)
        b, _ = backbone(image, lidar)
    assert not torch.equal(a, b)
    backbone.eval()
    with torch.no_grad():
        assert torch.equal(backbone(image, lidar).fused, backbone(image, lidar).fused)


def test_small_lidar_encoder_matches_resnet_stage_strides() -> None:
    enc = SmallLidarEncoder((8, 16, 24, 32)).eval()
    x = enc.forward_stem(torch.rand(1, 1, 256, 256))
    shapes = []
    for i in range(4):
        x = enc.forward_stage(i, x)
        shapes.append(tuple(x.shape))
    assert shapes == [(1, 8, 64, 64), (1, 16, 32, 32), (1, 24, 16, 16), (1, 32, 8, 8)]


def test_bev_semantic_head_upsamples_to_the_target_frame() -> None:
    head = make_bev_semantic_head(in_ch=64, num_classes=7, out_size=(128, 256))
    assert list(head.state_dict()) == ["0.weight", "0.bias", "2.weight", "2.bias"]
    with torch.no_grad():
        head[2].weight.zero_()
        head[2].bias.copy_(torch.arange(7, dtype=torch.float32))
        logits = head(torch.randn(2, 64, 64, 64))
    assert tuple(logits.shape) == (2, 7, 128, 256)
    torch.testing.assert_close(logits, torch.arange(7, dtype=torch.float32).view(1, 7, 1, 1).expand(2, 7, 128, 256))


def test_bev_downscale_is_a_biased_1x1_conv() -> None:
    conv = make_bev_downscale(512, 1024)
    assert tuple(conv.weight.shape) == (1024, 512, 1, 1) and tuple(conv.bias.shape) == (1024,)
    with torch.no_grad():
        tokens = conv(torch.randn(2, 512, 8, 8)).flatten(2).transpose(1, 2)
    assert tuple(tokens.shape) == (2, 64, 1024)


def test_agent_head_scales_xy_by_32_and_heading_by_pi() -> None:
    head = AgentHead(d_model=8, d_ffn=16)
    with torch.no_grad():
        head._mlp_states[2].weight.zero_()
        head._mlp_states[2].bias.copy_(torch.tensor([100.0, -100.0, 0.5, 4.2, 1.9]))
        head._mlp_label[0].weight.zero_()
        head._mlp_label[0].bias.fill_(-1.5)
        out = head(torch.randn(3, 30, 8))
    assert tuple(out["agent_states"].shape) == (3, 30, 5) and tuple(out["agent_labels"].shape) == (3, 30)
    expected = torch.tensor([32.0, -32.0, math.tanh(0.5) * math.pi, 4.2, 1.9])
    torch.testing.assert_close(out["agent_states"], expected.expand(3, 30, 5))
    torch.testing.assert_close(out["agent_labels"], torch.full((3, 30), -1.5))
    with torch.no_grad():
        random_out = AgentHead(d_model=8, d_ffn=16)(torch.randn(4, 30, 8) * 50)["agent_states"]
    assert float(random_out[..., :2].abs().max()) <= 32.0
    assert float(random_out[..., 2].abs().max()) <= math.pi + 1e-6  # float32 pi rounds up


def test_perception_config_presets_round_trip_and_validation() -> None:
    official = PerceptionConfig.official()
    assert (official.image_encoder, official.lidar_encoder) == ("vovnet99", "resnet34")
    assert (official.gpt_n_embd, official.gpt_n_layer, official.gpt_n_head, official.gpt_block_exp) == (256, 2, 4, 4)
    assert (official.img_anchors, official.lidar_anchors, official.c5_channels) == ((8, 32), (8, 8), 512)
    assert official.camera_size == (512, 2048)
    demo = PerceptionConfig.demo()
    assert (demo.image_encoder, demo.lidar_encoder, demo.camera_size) == ("small_cnn", "small_cnn", (128, 512))
    for config in (official, demo):
        assert PerceptionConfig.from_dict(config.to_dict()) == config
    with pytest.raises(dataclasses.FrozenInstanceError):
        official.gpt_n_embd = 128  # type: ignore[misc]
    with pytest.raises(InvalidParameter, match="image_encoder"):
        PerceptionConfig(image_encoder="resnet50")
    with pytest.raises(InvalidParameter, match="gpt_n_embd=256"):
        PerceptionConfig(gpt_n_embd=128)
    with pytest.raises(InvalidParameter, match="unknown PerceptionConfig keys"):
        PerceptionConfig.from_dict({"gpt_width": 3})
