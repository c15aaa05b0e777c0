"""Small image and LiDAR CNNs for the demo configuration (fast on 2 CPU cores, quick to train).

They expose the same interface as the official encoders, so `TransfuserBackbone` treats them alike:
- image: `top_feature(x) -> (B, out_channels, H / 2**S, W / 2**S)` with S = len(widths) stride-2 stages
  (the stand-in for VoVNet's p6; the fusion avg-pools it to the 8 x 32 image anchors), plus `out_channels`;
- LiDAR: `forward_stem(x)` (stride 2), `forward_stage(i, x)` for i in 0..3 (strides 4, 8, 16, 32, like ResNet's
  layer1..4) and `stage_channels`.

BatchNorm is `torch.nn.BatchNorm2d` with eps 1e-5, momentum 0.1. Dimension letters: B batch, C channels, H/W size.
"""

from __future__ import annotations

import torch
from torch import nn


def _conv_bn_relu(in_ch: int, out_ch: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(out_ch), nn.ReLU(inplace=True)
    )


class DownBlock(nn.Module):
    """conv3x3 stride 2 -> BN -> ReLU, then a residual conv3x3 -> BN (+ input) -> ReLU. Halves H and W."""

    def __init__(self, in_ch: int, out_ch: int) -> None:
        super().__init__()
        self.down = _conv_bn_relu(in_ch, out_ch, stride=2)
        self.conv = nn.Conv2d(out_ch, out_ch, 3, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(out_ch)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.down(x)  # (B, out_ch, H/2, W/2)
        return self.act(self.bn(self.conv(h)) + h)


class SmallImageEncoder(nn.Module):
    """len(widths) DownBlocks then a 1x1 projection to `out_channels` (= GPT width, like VoVNet-FPN's 256)."""

    def __init__(self, widths: tuple[int, ...], out_channels: int, in_channels: int = 3) -> None:
        super().__init__()
        if not widths:
            raise ValueError("SmallImageEncoder needs at least one width")
        chans = (in_channels, *widths)
        self.blocks = nn.Sequential(*[DownBlock(chans[i], chans[i + 1]) for i in range(len(widths))])
        self.proj = nn.Conv2d(widths[-1], out_channels, kernel_size=1)
        self.out_channels = out_channels
        self.stride = 2 ** len(widths)

    def top_feature(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) -> (B, out_channels, H / stride, W / stride)."""
        return self.proj(self.blocks(x))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.top_feature(x)


class SmallLidarEncoder(nn.Module):
    """Stem conv (stride 2) then 4 DownBlocks; stage i has `widths[i]` channels at stride 2**(i + 2)."""

    def __init__(self, widths: tuple[int, int, int, int], in_chans: int = 1, stem_width: int | None = None) -> None:
        super().__init__()
        if len(widths) != 4:
            raise ValueError(f"SmallLidarEncoder needs 4 stage widths (one per fusion stage), got {widths}")
        stem = stem_width if stem_width is not None else widths[0] // 2
        self.stem = _conv_bn_relu(in_chans, stem, stride=2)
        chans = (stem, *widths)
        self.stages = nn.ModuleList([DownBlock(chans[i], chans[i + 1]) for i in range(4)])
        self.stage_channels = tuple(widths)

    def forward_stem(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, stem, H/2, W/2)."""
        return self.stem(x)

    def forward_stage(self, index: int, x: torch.Tensor) -> torch.Tensor:
        """Stage `index` in 0..3: halves H and W, outputs `stage_channels[index]` channels."""
        return self.stages[index](x)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.forward_stem(x)
        outs = []
        for i in range(4):
            x = self.forward_stage(i, x)
            outs.append(x)
        return outs
