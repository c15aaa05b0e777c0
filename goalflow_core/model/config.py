"""Model configuration: one frozen dataclass per concern, aggregated by `GoalFlowConfig`.

`GoalFlowConfig.official()` is the released setting; `GoalFlowConfig.demo()` uses the same classes at a size that
trains on 2 CPU cores in well under an hour and re-plans 128 samples x 5 steps in tens of milliseconds.
Every checkpoint stores `config.to_dict()`; `GoalFlowConfig.from_dict` rebuilds it. Change a config with
`dataclasses.replace`, never by mutation.

Demo choices (and why):
- D = 128 (official 1024): the denoiser cost grows with D^2 per token; 128 keeps 128 x 14 tokens cheap.
- perception: `PerceptionConfig.demo()` (small CNNs instead of VoVNet-99 / ResNet-34) on a 128 x 512 strip, which
  pools onto the same 8 x 32 image / 8 x 8 LiDAR token grids, so every downstream shape except D is official.
- perception decoder 1 layer x 4 heads, FFN 256 (official 3 x 8, 1024).
- goal module: 1024-point vocabulary (official 8192; self-attention over N is O(N^2)), 1 + 1 decoder layers,
  4 heads, FFN 256.
- denoiser: 2 layers x 4 heads, FFN 128 = D as in the release (official 8 x 8, FFN 1024 = D); all quirks kept.
  One denoiser call on 128 samples x 14 tokens is ~0.8 GFLOP, so T = 5 is ~4 GFLOP (x 2 with the shadow pass).
- plan defaults: identical to the official ones (sigma 0.1, 5 steps, alpha 3, 128 samples, top-15, theta 4.5, ...).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from enum import Enum
from typing import Any

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.features import FeatureConfig
from goalflow_core.model.flow.denoiser import DenoiserConfig
from goalflow_core.model.goal import GoalModuleConfig
from goalflow_core.model.perception import PerceptionConfig
from goalflow_core.model.types import PlanParams


@dataclass(frozen=True)
class DecoderConfig:
    """The traj model's perception decoder (`_tf_decoder`: 1 trajectory + A agent queries over 64 BEV + 1 status)."""

    num_heads: int = 8
    ffn_dim: int = 1024  # also the AgentHead hidden width (official tf_d_ffn)
    num_layers: int = 3
    dropout: float = 0.0
    num_agent_queries: int = 30  # num_bounding_boxes


@dataclass(frozen=True)
class GoalFlowConfig:
    """Everything that shapes the two GoalFlow models and the planner's defaults.

    Attributes:
        name: "official", "demo" or a user label.
        d_model: width D shared by the decoders, the goal module and the denoiser (official tf_d_model = 1024).
        perception: the `_backbone` and BEV heads.
        features: how a Scene becomes ModelInputs (camera strip size must match `perception.camera_size`).
        decoder: the traj model's perception decoder.
        goal: the navi model's scorer decoder and vocabulary size.
        denoiser: the flow velocity network.
        train_sigma: training noise scale (official train_scale 0.1).
        plan: default PlanParams (official release inference, 128 samples).
    """

    name: str
    d_model: int
    perception: PerceptionConfig
    features: FeatureConfig
    decoder: DecoderConfig
    goal: GoalModuleConfig
    denoiser: DenoiserConfig
    train_sigma: float
    plan: PlanParams

    def __post_init__(self) -> None:
        if self.d_model % 2 or self.d_model % self.denoiser.num_heads or self.d_model % self.decoder.num_heads:
            raise InvalidParameter(f"d_model {self.d_model} must be even and divisible by every head count")
        if tuple(self.features.camera_size) != tuple(self.perception.camera_size):
            raise InvalidParameter(
                f"features.camera_size {self.features.camera_size} != perception.camera_size "
                f"{self.perception.camera_size}; use matching feature and perception configs"
            )

    @classmethod
    def official(cls) -> GoalFlowConfig:
        """The release: D 1024, VoVNet-99 / ResNet-34, vocabulary 8192, 5 shifted Euler steps, sigma 0.1, alpha 3,
        top-15 goal mean, theta 4.5, progress weights 0.5 / 0.2, shadow threshold 1.0 (128 samples; the script
        used 384)."""
        return cls(
            name="official",
            d_model=1024,
            perception=PerceptionConfig.official(),
            features=FeatureConfig.official(),
            decoder=DecoderConfig(),
            goal=GoalModuleConfig(),
            denoiser=DenoiserConfig(),
            train_sigma=0.1,
            plan=PlanParams(),
        )

    @classmethod
    def demo(cls) -> GoalFlowConfig:
        """The small CPU configuration (see the module docstring for each choice)."""
        return cls(
            name="demo",
            d_model=128,
            perception=PerceptionConfig.demo(),
            features=FeatureConfig.demo(),
            decoder=DecoderConfig(num_heads=4, ffn_dim=256, num_layers=1),
            goal=GoalModuleConfig(num_heads=4, ffn_dim=256, num_layers=1, vocabulary_size=1024),
            denoiser=DenoiserConfig(num_layers=2, num_heads=4, ffn_dim=128),
            train_sigma=0.1,
            plan=PlanParams(),
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (enums as their values, tuples as lists) safe for `torch.load(weights_only=True)`."""
        return _to_plain(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> GoalFlowConfig:
        """Inverse of `to_dict`. Unknown or missing keys raise InvalidParameter naming them."""
        return _from_plain(cls, values, "config")


def _to_plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, tuple | list):
        return [_to_plain(v) for v in value]
    return value


def _from_plain(cls: type, values: Any, where: str) -> Any:
    if not isinstance(values, dict):
        raise InvalidParameter(f"{where}: expected a mapping for {cls.__name__}, got {type(values).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise InvalidParameter(f"{where}: unknown {cls.__name__} keys {unknown}")
    kwargs = {name: _coerce(hints[name], values[name], f"{where}.{name}") for name in names if name in values}
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise InvalidParameter(f"{where}: cannot build {cls.__name__} ({exc})") from None


def _coerce(hint: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None:
            return None
        hint = next(a for a in typing.get_args(hint) if a is not type(None))
        origin = typing.get_origin(hint)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _from_plain(hint, value, where)
    if isinstance(hint, type) and issubclass(hint, Enum):
        return hint(value)
    if origin is tuple and isinstance(value, list | tuple):
        return tuple(value)
    return value
