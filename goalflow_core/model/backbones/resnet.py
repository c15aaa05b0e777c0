"""ResNet-34 with timm-compatible module names, used as GoalFlow's LiDAR encoder.

Equivalent to `timm.create_model("resnet34", pretrained=False, in_chans=C, features_only=True)` (timm 0.6.13):
keys `conv1`, `bn1`, `layer{1..4}.{j}.{conv1,bn1,conv2,bn2,downsample.0,downsample.1}`, no `fc`. Written without
timm or torchvision. BatchNorm is `torch.nn.BatchNorm2d` with the timm/torch defaults eps 1e-5, momentum 0.1.

The network is consumed block by block (TransFuser's `forward_layer_block`): `forward_stem` runs
conv1/bn1/act1 (timm return layer `act1`), then `forward_stage(i)` runs maxpool + layer1 for i = 0 and
layer{i+1} otherwise, so each of the 4 fusion stages advances one return layer.

Dimension letters: B batch, C channels, H/W height/width.
"""

from __future__ import annotations

import torch
from torch import nn

RESNET34_LAYERS = (3, 4, 6, 3)
RESNET34_CHANNELS = (64, 128, 256, 512)


class BasicBlock(nn.Module):
    """timm BasicBlock: conv3x3(stride)-bn-relu-conv3x3-bn, + shortcut, relu."""

    def __init__(self, in_channels: int, channels: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.act1 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.act2 = nn.ReLU(inplace=True)
        self.downsample: nn.Sequential | None = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride=stride, bias=False), nn.BatchNorm2d(channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        h = self.act1(self.bn1(self.conv1(x)))
        h = self.bn2(self.conv2(h))
        return self.act2(h + shortcut)


class ResNetFeatures(nn.Module):
    """ResNet (BasicBlock) feature extractor; stage i output has `stage_channels[i]` channels at stride 4 * 2**i."""

    def __init__(
        self,
        in_chans: int = 1,
        layers: tuple[int, int, int, int] = RESNET34_LAYERS,
        channels: tuple[int, int, int, int] = RESNET34_CHANNELS,
    ) -> None:
        super().__init__()
        stem = 64
        self.conv1 = nn.Conv2d(in_chans, stem, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(stem)
        self.act1 = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        in_ch = stem
        for i, (n_blocks, ch) in enumerate(zip(layers, channels, strict=True)):
            stride = 1 if i == 0 else 2
            blocks = [BasicBlock(in_ch if j == 0 else ch, ch, stride if j == 0 else 1) for j in range(n_blocks)]
            self.add_module(f"layer{i + 1}", nn.Sequential(*blocks))
            in_ch = ch
        self.stage_channels = tuple(channels)
        self._init_weights()

    def _init_weights(self) -> None:
        """timm ResNet.init_weights with zero_init_last=True."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward_stem(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, 64, H/2, W/2)."""
        return self.act1(self.bn1(self.conv1(x)))

    def forward_stage(self, index: int, x: torch.Tensor) -> torch.Tensor:
        """Stage `index` in 0..3: (B, C, h, w) -> (B, stage_channels[index], H / 2**(index+2), ...)."""
        if index == 0:
            x = self.maxpool(x)
        return getattr(self, f"layer{index + 1}")(x)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """All 4 stage outputs (strides 4, 8, 16, 32)."""
        x = self.forward_stem(x)
        outs = []
        for i in range(4):
            x = self.forward_stage(i, x)
            outs.append(x)
        return outs


def resnet34_features(in_chans: int = 1) -> ResNetFeatures:
    """ResNet-34 (3, 4, 6, 3 BasicBlocks; 64/128/256/512 channels) with `in_chans` input channels."""
    return ResNetFeatures(in_chans=in_chans)
