"""VoVNet-99 eSE ("V-99-eSE", a.k.a. V2-99) with a BN-normed FPN and a LastLevelP6 top block.

A dependency-free port of the detectron2-style VoVNet used by GoalFlow's `V299Backbone`
(`vovnet.vovnet.build_fcos_vovnet_fpn_backbone_p6` with NORM='BN', IN_FEATURES stage2..5, FPN 256 channels,
FUSE_TYPE 'sum'). Module names reproduce the official state-dict keys exactly, including the '/' inside names
such as `bottom_up.stem.stem_1/conv.weight` (registered with `add_module`, as detectron2's VoVNet does).

Dimension letters: B batch, C channels, H/W feature height/width.

Normalisation layers are plain `torch.nn.BatchNorm2d` (detectron2's get_norm('BN')): eps 1e-5, momentum 0.1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

# V-99-eSE stage specification (vovnet.py `VoVNet99_eSE`).
STEM_CHANNELS = (64, 64, 128)
STAGE_CONV_CHANNELS = (128, 160, 192, 224)
STAGE_OUT_CHANNELS = (256, 512, 768, 1024)
LAYERS_PER_BLOCK = 5
BLOCKS_PER_STAGE = (1, 3, 9, 3)
FPN_OUT_CHANNELS = 256


@dataclass(frozen=True)
class VoVNetSpec:
    """Widths of one VoVNet variant; defaults are V-99-eSE."""

    stem_channels: tuple[int, int, int] = STEM_CHANNELS
    stage_conv_channels: tuple[int, int, int, int] = STAGE_CONV_CHANNELS
    stage_out_channels: tuple[int, int, int, int] = STAGE_OUT_CHANNELS
    layers_per_block: int = LAYERS_PER_BLOCK
    blocks_per_stage: tuple[int, int, int, int] = BLOCKS_PER_STAGE


def _conv_norm_relu(
    in_channels: int, out_channels: int, module_name: str, postfix: str, *, stride: int, kernel_size: int
) -> nn.Sequential:
    """conv (no bias) -> BN -> ReLU named `{module_name}_{postfix}/{conv,norm,relu}` (vovnet conv3x3/conv1x1)."""
    seq = nn.Sequential()
    prefix = f"{module_name}_{postfix}"
    conv = nn.Conv2d(in_channels, out_channels, kernel_size, stride=stride, padding=kernel_size // 2, bias=False)
    seq.add_module(f"{prefix}/conv", conv)
    seq.add_module(f"{prefix}/norm", nn.BatchNorm2d(out_channels))
    seq.add_module(f"{prefix}/relu", nn.ReLU(inplace=True))
    return seq


def _append(seq: nn.Sequential, other: nn.Sequential) -> None:
    for name, module in other.named_children():
        seq.add_module(name, module)


class HardSigmoid(nn.Module):
    """relu6(x + 3) / 6, the eSE gate (vovnet `Hsigmoid`)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu6(x + 3.0) / 6.0


class EffectiveSE(nn.Module):
    """Effective squeeze-excitation: x * hsigmoid(fc(avgpool(x))), fc is a biased 1x1 conv C -> C."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.avg_pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Conv2d(channels, channels, kernel_size=1, padding=0)
        self.hsigmoid = HardSigmoid()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = self.hsigmoid(self.fc(self.avg_pool(x)))  # (B, C, 1, 1)
        return x * gate


class OSAModule(nn.Module):
    """One-shot aggregation block: L chained 3x3 convs, concat of input + all outputs, 1x1 conv, eSE, identity.

    eSE is always built and applied (the official `SE` flag is ignored by `_OSA_module`).
    """

    def __init__(
        self, in_ch: int, stage_ch: int, concat_ch: int, layers_per_block: int, module_name: str, identity: bool
    ) -> None:
        super().__init__()
        self.identity = identity
        self.layers = nn.ModuleList()
        channels = in_ch
        for i in range(layers_per_block):
            self.layers.append(_conv_norm_relu(channels, stage_ch, module_name, str(i), stride=1, kernel_size=3))
            channels = stage_ch
        aggregated = in_ch + layers_per_block * stage_ch
        self.concat = _conv_norm_relu(aggregated, concat_ch, module_name, "concat", stride=1, kernel_size=1)
        self.ese = EffectiveSE(concat_ch)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outputs = [x]
        h = x
        for layer in self.layers:
            h = layer(h)
            outputs.append(h)
        out = self.ese(self.concat(torch.cat(outputs, dim=1)))  # cat: (B, in_ch + L*stage_ch, H, W)
        return out + x if self.identity else out


def _osa_stage(in_ch: int, stage_ch: int, concat_ch: int, blocks: int, layers: int, stage_num: int) -> nn.Sequential:
    """Stage s: max-pool (except stage 2), then blocks OSA{s}_1..OSA{s}_n; blocks after the first are residual."""
    stage = nn.Sequential()
    if stage_num != 2:
        stage.add_module("Pooling", nn.MaxPool2d(kernel_size=3, stride=2, ceil_mode=True))
    for b in range(blocks):
        name = f"OSA{stage_num}_{b + 1}"
        block_in = in_ch if b == 0 else concat_ch
        stage.add_module(name, OSAModule(block_in, stage_ch, concat_ch, layers, name, identity=b > 0))
    return stage


class VoVNet(nn.Module):
    """VoVNet bottom-up network; `forward` returns {'stage2': stride 4, ..., 'stage5': stride 32} features."""

    def __init__(self, in_channels: int = 3, spec: VoVNetSpec | None = None) -> None:
        super().__init__()
        spec = spec if spec is not None else VoVNetSpec()
        s0, s1, s2 = spec.stem_channels
        stem = _conv_norm_relu(in_channels, s0, "stem", "1", stride=2, kernel_size=3)
        _append(stem, _conv_norm_relu(s0, s1, "stem", "2", stride=1, kernel_size=3))
        _append(stem, _conv_norm_relu(s1, s2, "stem", "3", stride=2, kernel_size=3))
        self.stem = stem
        in_chs = (s2, *spec.stage_out_channels[:-1])
        self.stage_names = tuple(f"stage{i + 2}" for i in range(4))
        for i, name in enumerate(self.stage_names):
            stage = _osa_stage(
                in_chs[i],
                spec.stage_conv_channels[i],
                spec.stage_out_channels[i],
                spec.blocks_per_stage[i],
                spec.layers_per_block,
                i + 2,
            )
            self.add_module(name, stage)
        self.out_channels = dict(zip(self.stage_names, spec.stage_out_channels, strict=True))
        self.strides = {"stage2": 4, "stage3": 8, "stage4": 16, "stage5": 32}
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight)  # VoVNet._initialize_weights (also hits eSE fc weights)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        x = self.stem(x)  # (B, 128, H/4, W/4)
        outputs = {}
        for name in self.stage_names:
            x = getattr(self, name)(x)
            outputs[name] = x
        return outputs


class ConvNorm(nn.Conv2d):
    """detectron2 `layers.Conv2d` with a `norm` submodule (keys `<name>.weight`, `<name>.norm.*`), no activation."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int) -> None:
        super().__init__(in_channels, out_channels, kernel_size, stride=1, padding=kernel_size // 2, bias=False)
        self.norm = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(super().forward(x))


def _c2_xavier_fill(module: nn.Conv2d) -> None:
    """fvcore `c2_xavier_fill`: kaiming-uniform with a=1, zero bias."""
    nn.init.kaiming_uniform_(module.weight, a=1)
    if module.bias is not None:
        nn.init.constant_(module.bias, 0)


class LastLevelP6(nn.Module):
    """p6 = conv3x3 stride 2 (with bias) on FPN p5."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.p6 = nn.Conv2d(in_channels, out_channels, 3, 2, 1)
        _c2_xavier_fill(self.p6)

    def forward(self, p5: torch.Tensor) -> torch.Tensor:
        return self.p6(p5)


class VoVNetFPN(nn.Module):
    """VoVNet-99 + FPN (p2..p5, BN norms, sum fusion, nearest x2 top-down) + LastLevelP6 on p5.

    `forward` returns the full pyramid {'p2'..'p6'} like the official module. GoalFlow only consumes 'p6'
    (stride 64, 256 channels); `top_feature` returns just that map.
    """

    def __init__(self, in_channels: int = 3, out_channels: int = FPN_OUT_CHANNELS) -> None:
        super().__init__()
        # Registered after the FPN convs and top block, as upstream does, so state_dict() lists keys in its order.
        bottom_up = VoVNet(in_channels)
        self.in_features = bottom_up.stage_names
        self.out_channels = out_channels
        lateral, output = [], []
        for name in self.in_features:
            level = int(math.log2(bottom_up.strides[name]))
            lateral_conv = ConvNorm(bottom_up.out_channels[name], out_channels, 1)
            output_conv = ConvNorm(out_channels, out_channels, 3)
            _c2_xavier_fill(lateral_conv)
            _c2_xavier_fill(output_conv)
            self.add_module(f"fpn_lateral{level}", lateral_conv)
            self.add_module(f"fpn_output{level}", output_conv)
            lateral.append(lateral_conv)
            output.append(output_conv)
        # Plain lists (not registered twice): top-down order, low to high resolution.
        self._lateral_top_down = lateral[::-1]
        self._output_top_down = output[::-1]
        self.top_block = LastLevelP6(out_channels, out_channels)
        self.bottom_up = bottom_up

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        feats = self.bottom_up(x)
        prev = self._lateral_top_down[0](feats[self.in_features[-1]])  # (B, 256, H/32, W/32)
        results = [self._output_top_down[0](prev)]
        for idx in range(1, len(self.in_features)):
            lateral = self._lateral_top_down[idx](feats[self.in_features[-idx - 1]])
            prev = lateral + F.interpolate(prev, scale_factor=2.0, mode="nearest")
            results.insert(0, self._output_top_down[idx](prev))
        out = {f"p{i + 2}": r for i, r in enumerate(results)}
        out["p6"] = self.top_block(out["p5"])  # (B, 256, H/64, W/64)
        return out

    def top_feature(self, x: torch.Tensor) -> torch.Tensor:
        """p6 (B, 256, ceil(H/64), ceil(W/64)).

        In training mode the whole pyramid runs so that the BN running statistics of fpn_*2..4 update exactly as
        in the official code; in eval mode only p5 -> p6 is computed (p6 depends on nothing else, same values).
        """
        if self.training:
            return self.forward(x)["p6"]
        c5 = self.bottom_up(x)["stage5"]
        p5 = self.fpn_output5(self.fpn_lateral5(c5))
        return self.top_block(p5)


def vovnet_state_from_pretrained(pretrained: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Keys of a DD3D/V2-99 checkpoint's `['model']` that start with 'backbone', with 'backbone.' removed.

    Mirrors V99:33-36 (`k.replace("backbone.", "")`); load the result into `VoVNetFPN` with strict=True.
    """
    return {k.replace("backbone.", ""): v for k, v in pretrained.items() if k.startswith("backbone")}
