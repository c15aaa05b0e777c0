"""Image and LiDAR encoders of the perception trunk (official VoVNet-99 / ResNet-34, demo small CNNs)."""

from goalflow_core.model.backbones.resnet import ResNetFeatures, resnet34_features
from goalflow_core.model.backbones.small_cnn import SmallImageEncoder, SmallLidarEncoder
from goalflow_core.model.backbones.vovnet import VoVNet, VoVNetFPN, vovnet_state_from_pretrained

__all__ = [
    "ResNetFeatures",
    "SmallImageEncoder",
    "SmallLidarEncoder",
    "VoVNet",
    "VoVNetFPN",
    "resnet34_features",
    "vovnet_state_from_pretrained",
]
