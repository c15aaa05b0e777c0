"""GoalFlow perception trunk: the TransFuser image + LiDAR backbone (`_backbone`) and its small heads.

Port of `V299Backbone` (navsim/agents/goalflow/v99_backbone.py) and of the heads built in GoalFlowTrajModel
(`_bev_downscale`, `_bev_semantic_head`, `AgentHead`). Module names reproduce the official state-dict keys under
`agent._goalflow_model.` exactly for the official configuration (`PerceptionConfig.official()`).

Data flow (reference notes §6.4), with the official sizes:
    image (B, 3, 512, 2048) RGB in [0, 1] -> (x - REVERSED_MEAN) / REVERSED_STD -> VoVNet-99-FPN p6 (B, 256, 8, 32)
    lidar (B, 1, 256, 256) -> ResNet-34 stem (B, 64, 128, 128)
    for i in 0..3: lidar <- lidar stage i ((B, 64..512, 64..8, 64..8)); the image map stays p6 at every stage;
        avg-pool image -> 8x32, lidar -> 8x8; lidar_channel_to_img[i]; GPT[i] over 320 tokens;
        img_channel_to_lidar[i]; bilinear upsample; residual add to both branches
    fused = lidar C5 (B, 512, 8, 8)
    topdown = relu(up_conv4(up64(relu(up_conv5(up2(relu(c5_conv(fused)))))))) (B, 64, 64, 64)

Dimension letters: B batch, C channels, C5 LiDAR stage-4 channels, D model width, A agent queries, K BEV classes.
BatchNorm everywhere is `torch.nn.BatchNorm2d` (eps 1e-5, momentum 0.1: the detectron2 and timm defaults).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.backbones.resnet import RESNET34_CHANNELS, resnet34_features
from goalflow_core.model.backbones.small_cnn import SmallImageEncoder, SmallLidarEncoder
from goalflow_core.model.backbones.vovnet import FPN_OUT_CHANNELS, VoVNetFPN
from goalflow_core.model.fusion import GPTFusion

# The official V99 constants: ImageNet mean/std in BGR order, applied to an RGB tensor (V99:29-30). Kept as is.
REVERSED_PIXEL_MEAN = (0.406, 0.456, 0.485)
REVERSED_PIXEL_STD = (0.225, 0.224, 0.229)

IMAGE_ENCODERS = ("vovnet99", "small_cnn")
LIDAR_ENCODERS = ("resnet34", "small_cnn")
NUM_FUSION_STAGES = 4


@dataclass(frozen=True)
class PerceptionConfig:
    """Everything that shapes the perception trunk. Save `to_dict()` in checkpoints; rebuild with `from_dict`.

    Attributes:
        image_encoder: "vovnet99" (official V-99-eSE + FPN, p6 at stride 64, 256 channels) or "small_cnn".
        lidar_encoder: "resnet34" (official, timm names) or "small_cnn".
        lidar_in_channels: LiDAR raster channels (1: points above the split height only).
        gpt_n_embd: fusion token width; also the image feature channels (official 256, fixed by the FPN).
        gpt_n_layer / gpt_n_head / gpt_block_exp: GPT depth, heads, MLP expansion (official 2 / 4 / 4).
        gpt_pdrop: embedding, attention and residual dropout of the GPT (official 0.1 each).
        img_anchors: (H, W) image token grid (official (8, 32)).
        lidar_anchors: (H, W) LiDAR token grid (official (8, 8)).
        lidar_stage_channels: channels of the 4 LiDAR stages; the last one is C5 (official ResNet-34 64/128/256/512).
        small_image_widths: stride-2 stage widths of the small image CNN (ignored for vovnet99).
        bev_features_channels: top-down BEV feature channels (official 64).
        bev_upsample_factor: first top-down upsampling factor (official 2: 8x8 -> 16x16).
        bev_topdown_size: (H, W) of the top-down feature map (official 256 // 4 = (64, 64)).
        camera_size: (H, W) of the camera strip the model is meant for (official (512, 2048)). Informational: the
            encoders are fully convolutional and the fusion pools to `img_anchors`.
        lidar_size: (H, W) of the LiDAR raster (official (256, 256)).
        num_bev_classes: BEV semantic classes (7).
        bev_semantic_size: (H, W) of the BEV semantic logits (official (128, 256)).
    """

    image_encoder: str = "vovnet99"
    lidar_encoder: str = "resnet34"
    lidar_in_channels: int = 1
    gpt_n_embd: int = 256
    gpt_n_layer: int = 2
    gpt_n_head: int = 4
    gpt_block_exp: int = 4
    gpt_pdrop: float = 0.1
    img_anchors: tuple[int, int] = (8, 32)
    lidar_anchors: tuple[int, int] = (8, 8)
    lidar_stage_channels: tuple[int, int, int, int] = RESNET34_CHANNELS
    small_image_widths: tuple[int, ...] = (16, 32, 64, 96)
    bev_features_channels: int = 64
    bev_upsample_factor: int = 2
    bev_topdown_size: tuple[int, int] = (64, 64)
    camera_size: tuple[int, int] = (512, 2048)
    lidar_size: tuple[int, int] = (256, 256)
    num_bev_classes: int = 7
    bev_semantic_size: tuple[int, int] = (128, 256)

    def __post_init__(self) -> None:
        if self.image_encoder not in IMAGE_ENCODERS:
            raise InvalidParameter(f"image_encoder {self.image_encoder!r} is unknown; use one of {IMAGE_ENCODERS}")
        if self.lidar_encoder not in LIDAR_ENCODERS:
            raise InvalidParameter(f"lidar_encoder {self.lidar_encoder!r} is unknown; use one of {LIDAR_ENCODERS}")
        if self.image_encoder == "vovnet99" and self.gpt_n_embd != FPN_OUT_CHANNELS:
            raise InvalidParameter(f"vovnet99 gives {FPN_OUT_CHANNELS}-channel p6; set gpt_n_embd={FPN_OUT_CHANNELS}")
        if self.lidar_encoder == "resnet34" and tuple(self.lidar_stage_channels) != RESNET34_CHANNELS:
            raise InvalidParameter(f"resnet34 stages have {RESNET34_CHANNELS} channels; set lidar_stage_channels")
        if len(self.lidar_stage_channels) != NUM_FUSION_STAGES:
            raise InvalidParameter(
                f"lidar_stage_channels needs {NUM_FUSION_STAGES} values, got {self.lidar_stage_channels}"
            )
        if self.gpt_n_embd % self.gpt_n_head != 0:
            raise InvalidParameter(f"gpt_n_embd {self.gpt_n_embd} must be divisible by gpt_n_head {self.gpt_n_head}")

    @property
    def c5_channels(self) -> int:
        """Channels of the fused LiDAR C5 map (official 512), the input of `_bev_downscale`."""
        return self.lidar_stage_channels[-1]

    @classmethod
    def official(cls) -> PerceptionConfig:
        """The GoalFlow release trunk: VoVNet-99 + ResNet-34, GPT 256 wide, C5 = 512, 512 x 2048 camera."""
        return cls()

    @classmethod
    def demo(cls) -> PerceptionConfig:
        """Small CNNs for the procedural demo on a 128 x 512 camera strip (the official strip scaled by 1/4).

        Same token grids (8 x 32 image, 8 x 8 LiDAR), 4 fusion stages of a 2-layer, 4-head GPT 64 wide, C5 = 128,
        32 top-down channels. The small image CNN has 4 stride-2 stages, so 128 x 512 maps exactly onto 8 x 32.
        """
        return cls(
            image_encoder="small_cnn",
            lidar_encoder="small_cnn",
            gpt_n_embd=64,
            lidar_stage_channels=(24, 48, 64, 128),
            small_image_widths=(8, 24, 48, 64),
            bev_features_channels=32,
            camera_size=(128, 512),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of builtins (`dataclasses.asdict`; tuples stay tuples, lists from YAML/JSON are accepted back)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> PerceptionConfig:
        """Inverse of `to_dict`; sequences become tuples. Unknown keys raise InvalidParameter."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InvalidParameter(f"unknown PerceptionConfig keys {unknown}; expected a subset of {sorted(known)}")
        kwargs = {k: tuple(v) if isinstance(v, list | tuple) else v for k, v in values.items()}
        return cls(**kwargs)


def normalize_image(image: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) RGB in [0, 1] -> (image - REVERSED_PIXEL_MEAN) / REVERSED_PIXEL_STD per channel (V99 quirk)."""
    mean = torch.tensor(REVERSED_PIXEL_MEAN, dtype=torch.float32).view(1, 3, 1, 1).to(image)  # (1, 3, 1, 1)
    std = torch.tensor(REVERSED_PIXEL_STD, dtype=torch.float32).view(1, 3, 1, 1).to(image)  # (1, 3, 1, 1)
    return (image - mean) / std


class BackboneOutput(NamedTuple):
    """What `TransfuserBackbone.forward` returns (unpacks as `fused, topdown`).

    Attributes:
        fused: (B, C5, 8, 8) LiDAR-branch C5 after the 4 fusion stages (official `bev_feature`, C5 = 512).
        topdown: (B, bev_features_channels, 64, 64) top-down BEV map for the semantic head (`bev_feature_upscale`).
    """

    fused: torch.Tensor
    topdown: torch.Tensor


def _build_image_encoder(config: PerceptionConfig) -> nn.Module:
    if config.image_encoder == "vovnet99":
        return VoVNetFPN(in_channels=3, out_channels=FPN_OUT_CHANNELS)
    return SmallImageEncoder(config.small_image_widths, out_channels=config.gpt_n_embd)


def _build_lidar_encoder(config: PerceptionConfig) -> nn.Module:
    if config.lidar_encoder == "resnet34":
        return resnet34_features(in_chans=config.lidar_in_channels)
    return SmallLidarEncoder(config.lidar_stage_channels, in_chans=config.lidar_in_channels)


class TransfuserBackbone(nn.Module):
    """The `_backbone` module: image + LiDAR encoders fused by 4 GPT stages, plus the top-down BEV path.

    Keys: `image_encoder.*`, `lidar_encoder.*`, `transformers.{0..3}.*`, `lidar_channel_to_img.{0..3}`,
    `img_channel_to_lidar.{0..3}`, `c5_conv`, `up_conv5`, `up_conv4` (identical to the official ones for
    `PerceptionConfig.official()`).
    """

    def __init__(self, config: PerceptionConfig) -> None:
        super().__init__()
        self.config = config
        n_embd = config.gpt_n_embd
        self.image_encoder = _build_image_encoder(config)
        self.lidar_encoder = _build_lidar_encoder(config)
        self.avgpool_img = nn.AdaptiveAvgPool2d(config.img_anchors)
        self.avgpool_lidar = nn.AdaptiveAvgPool2d(config.lidar_anchors)
        self.transformers = nn.ModuleList(
            [
                GPTFusion(
                    n_embd=n_embd,
                    n_head=config.gpt_n_head,
                    block_exp=config.gpt_block_exp,
                    n_layer=config.gpt_n_layer,
                    img_anchors=config.img_anchors,
                    lidar_anchors=config.lidar_anchors,
                    embd_pdrop=config.gpt_pdrop,
                    attn_pdrop=config.gpt_pdrop,
                    resid_pdrop=config.gpt_pdrop,
                )
                for _ in range(NUM_FUSION_STAGES)
            ]
        )
        stage_chs = config.lidar_stage_channels
        self.lidar_channel_to_img = nn.ModuleList([nn.Conv2d(ch, n_embd, kernel_size=1) for ch in stage_chs])
        self.img_channel_to_lidar = nn.ModuleList([nn.Conv2d(n_embd, ch, kernel_size=1) for ch in stage_chs])
        bev_ch = config.bev_features_channels
        self.up_conv5 = nn.Conv2d(bev_ch, bev_ch, (3, 3), padding=1)
        self.up_conv4 = nn.Conv2d(bev_ch, bev_ch, (3, 3), padding=1)
        self.c5_conv = nn.Conv2d(config.c5_channels, bev_ch, (1, 1))

    def encode_image(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) RGB in [0, 1] -> normalised (reversed mean/std) -> top image map (B, n_embd, h, w)."""
        return self.image_encoder.top_feature(normalize_image(image))

    def fuse_features(
        self, image_features: torch.Tensor, lidar_features: torch.Tensor, stage: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One TransFuser fusion stage (V99:238-272); both inputs keep their shapes.

        Args:
            image_features: (B, n_embd, h_i, w_i) image map.
            lidar_features: (B, C_s, h_l, w_l) LiDAR map of stage `stage`.
            stage: 0..3.

        Returns:
            image_features + up(GPT image tokens), lidar_features + up(img_channel_to_lidar(GPT lidar tokens)).
        """
        image_embd = self.avgpool_img(image_features)  # (B, n_embd, 8, 32)
        lidar_embd = self.lidar_channel_to_img[stage](self.avgpool_lidar(lidar_features))  # (B, n_embd, 8, 8)
        image_out, lidar_out = self.transformers[stage](image_embd, lidar_embd)
        lidar_out = self.img_channel_to_lidar[stage](lidar_out)  # (B, C_s, 8, 8)
        image_out = F.interpolate(image_out, size=image_features.shape[2:4], mode="bilinear", align_corners=False)
        lidar_out = F.interpolate(lidar_out, size=lidar_features.shape[2:4], mode="bilinear", align_corners=False)
        return image_features + image_out, lidar_features + lidar_out

    def top_down(self, c5: torch.Tensor) -> torch.Tensor:
        """(B, C5, 8, 8) -> (B, bev_features_channels, *bev_topdown_size) (V99:147-153)."""
        p5 = F.relu(self.c5_conv(c5))  # (B, 64, 8, 8)
        p5 = F.interpolate(p5, scale_factor=self.config.bev_upsample_factor, mode="bilinear", align_corners=False)
        p4 = F.relu(self.up_conv5(p5))  # (B, 64, 16, 16)
        p4 = F.interpolate(p4, size=self.config.bev_topdown_size, mode="bilinear", align_corners=False)
        return F.relu(self.up_conv4(p4))  # (B, 64, 64, 64)

    def forward(self, image: torch.Tensor, lidar: torch.Tensor) -> BackboneOutput:
        """Fuse a camera strip and a LiDAR raster.

        Args:
            image: (B, 3, H, W) float RGB in [0, 1] (official 512 x 2048); normalised here.
            lidar: (B, lidar_in_channels, 256, 256) float LiDAR histogram.

        Returns:
            BackboneOutput(fused (B, C5, 8, 8), topdown (B, bev_features_channels, 64, 64)).
        """
        image_features = self.encode_image(image)  # (B, n_embd, 8, 32) official p6
        lidar_features = self.lidar_encoder.forward_stem(lidar)  # (B, 64, 128, 128)
        for stage in range(NUM_FUSION_STAGES):
            lidar_features = self.lidar_encoder.forward_stage(stage, lidar_features)  # (B, C_s, 64 / 2**s, ...)
            image_features, lidar_features = self.fuse_features(image_features, lidar_features, stage)
        return BackboneOutput(fused=lidar_features, topdown=self.top_down(lidar_features))


def make_bev_downscale(c5_channels: int, d_model: int) -> nn.Conv2d:
    """`_bev_downscale`: biased 1x1 conv (B, C5, 8, 8) -> (B, D, 8, 8); callers flatten to (B, 64, D)."""
    return nn.Conv2d(c5_channels, d_model, kernel_size=1)


def make_bev_semantic_head(
    in_ch: int = 64, num_classes: int = 7, out_size: tuple[int, int] = (128, 256)
) -> nn.Sequential:
    """`_bev_semantic_head`: Conv3x3(+bias) - ReLU - Conv1x1(+bias) - bilinear Upsample to `out_size`.

    (B, in_ch, 64, 64) -> (B, num_classes, 128, 256) logits; keys `0.weight, 0.bias, 2.weight, 2.bias`.
    """
    return nn.Sequential(
        nn.Conv2d(in_ch, in_ch, kernel_size=(3, 3), stride=1, padding=(1, 1), bias=True),
        nn.ReLU(inplace=True),
        nn.Conv2d(in_ch, num_classes, kernel_size=(1, 1), stride=1, padding=0, bias=True),
        nn.Upsample(size=tuple(out_size), mode="bilinear", align_corners=False),
    )


# Agent state columns (official BoundingBox2DIndex): x, y, heading, length, width.
AGENT_STATE_DIM = 5
AGENT_XY = slice(0, 2)
AGENT_HEADING = slice(2, 3)
AGENT_SIZE = slice(3, 5)
AGENT_XY_RANGE_M = 32.0


class AgentHead(nn.Module):
    """Agent box head on the A agent queries: states (x, y, heading, length, width) and existence logits.

    xy = tanh * 32 m, heading = tanh * pi, length/width raw (MT:646-681). Keys `_mlp_states.{0,2}`, `_mlp_label.0`.
    """

    def __init__(self, d_model: int, d_ffn: int = 1024) -> None:
        super().__init__()
        self._mlp_states = nn.Sequential(nn.Linear(d_model, d_ffn), nn.ReLU(), nn.Linear(d_ffn, AGENT_STATE_DIM))
        self._mlp_label = nn.Sequential(nn.Linear(d_model, 1))

    def forward(self, agent_queries: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, A, D) -> {"agent_states": (B, A, 5) ego frame m/rad, "agent_labels": (B, A) logits}."""
        raw = self._mlp_states(agent_queries)  # (B, A, 5)
        states = torch.cat(
            [
                raw[..., AGENT_XY].tanh() * AGENT_XY_RANGE_M,
                raw[..., AGENT_HEADING].tanh() * math.pi,
                raw[..., AGENT_SIZE],
            ],
            dim=-1,
        )  # (B, A, 5)
        labels = self._mlp_label(agent_queries).squeeze(dim=-1)  # (B, A, 1) -> (B, A)
        return {"agent_states": states, "agent_labels": labels}
