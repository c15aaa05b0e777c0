"""The official perception trunk: state-dict names/shapes against the GoalFlow key dumps (../shared), sizes, forward.

Everything that needs the 100 M-parameter official backbone lives here so that it is built once per session.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from goalflow_core.model.backbones.resnet import resnet34_features
from goalflow_core.model.backbones.vovnet import vovnet_state_from_pretrained
from goalflow_core.model.perception import (
    AgentHead,
    PerceptionConfig,
    TransfuserBackbone,
    make_bev_downscale,
    make_bev_semantic_head,
)

REPO_ROOT = Path(__file__).resolve().parents[2]
REFERENCE_DIR = (REPO_ROOT / "../shared/reference").resolve()
TRAJ_KEYS = REFERENCE_DIR / "goalflow_statedict_traj_d1024.txt"
NAVI_KEYS = REFERENCE_DIR / "goalflow_statedict_navi_d1024.txt"
MODEL_PREFIX = "agent._goalflow_model."
OFFICIAL_D_MODEL = 1024
OFFICIAL_D_FFN = 1024


def _read_reference(path: Path, module_prefix: str) -> dict[str, tuple[int, ...]]:
    """`key (shape)` lines under `agent._goalflow_model.<module_prefix>`, prefix stripped."""
    if not path.is_file():
        pytest.skip(f"reference key dump {path} is absent (needs the shared reference notes next to the repo)")
    full_prefix = MODEL_PREFIX + module_prefix
    shapes = {}
    for line in path.read_text().splitlines():
        if not line.startswith(full_prefix):
            continue
        key, shape_text = line[len(full_prefix) :].split(" ", 1)
        dims = shape_text.strip().strip("()").replace(" ", "")
        shapes[key] = tuple(int(d) for d in dims.split(",") if d)
    assert shapes, f"no {full_prefix} keys in {path}"
    return shapes


def _shapes(module: torch.nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


@pytest.fixture(scope="module")
def official_backbone() -> TransfuserBackbone:
    torch.manual_seed(0)
    return TransfuserBackbone(PerceptionConfig.official()).eval()


def _assert_same_keys(mine: dict[str, tuple[int, ...]], ref: dict[str, tuple[int, ...]]) -> None:
    missing = sorted(set(ref) - set(mine))
    extra = sorted(set(mine) - set(ref))
    assert not missing, f"{len(missing)} official keys missing, e.g. {missing[:5]}"
    assert not extra, f"{len(extra)} keys not in the official dump, e.g. {extra[:5]}"
    wrong = [(k, mine[k], ref[k]) for k in ref if mine[k] != ref[k]]
    assert not wrong, f"shape mismatches (key, ours, official): {wrong[:5]}"
    assert list(mine) == list(ref), "same keys, but state_dict() lists them in another order than the dump"


def test_reference_backbone_keys_match_official(official_backbone: TransfuserBackbone) -> None:
    ref = _read_reference(TRAJ_KEYS, "_backbone.")
    assert len(ref) == 1054
    _assert_same_keys(_shapes(official_backbone), ref)


def test_reference_navi_backbone_keys_match_official(official_backbone: TransfuserBackbone) -> None:
    ref = _read_reference(NAVI_KEYS, "_backbone.")
    _assert_same_keys(_shapes(official_backbone), ref)


def test_reference_head_shapes_match_official() -> None:
    config = PerceptionConfig.official()
    heads = {
        "_bev_downscale.": make_bev_downscale(config.c5_channels, OFFICIAL_D_MODEL),
        "_bev_semantic_head.": make_bev_semantic_head(
            config.bev_features_channels, config.num_bev_classes, config.bev_semantic_size
        ),
        "_agent_head.": AgentHead(OFFICIAL_D_MODEL, OFFICIAL_D_FFN),
    }
    for prefix, module in heads.items():
        _assert_same_keys(_shapes(module), _read_reference(TRAJ_KEYS, prefix))
    # The navi model has the same downscale and semantic head (and no agent head).
    for prefix in ("_bev_downscale.", "_bev_semantic_head."):
        _assert_same_keys(_shapes(heads[prefix]), _read_reference(NAVI_KEYS, prefix))


def test_official_backbone_sizes_match_notes(official_backbone: TransfuserBackbone) -> None:
    """Reference notes §6.2: whole `_backbone` 101.7 M elements, image encoder 73.2 M (state-dict elements)."""
    state = official_backbone.state_dict()
    assert len(state) == 1054
    total = sum(v.numel() for v in state.values())
    image = sum(v.numel() for k, v in state.items() if k.startswith("image_encoder."))
    assert total == 101_734_159
    assert image == 73_190_699
    # '/' inside module names, as in detectron2's VoVNet.
    assert tuple(state["image_encoder.bottom_up.stem.stem_1/conv.weight"].shape) == (64, 3, 3, 3)
    assert tuple(state["image_encoder.bottom_up.stage4.OSA4_9.concat.OSA4_9_concat/conv.weight"].shape) == (
        768,
        768 + 5 * 192,
        1,
        1,
    )
    assert "image_encoder.fpn_lateral5.bias" not in state  # BN-normed FPN convs carry no bias
    assert tuple(state["transformers.3.pos_emb"].shape) == (1, 8 * 32 + 8 * 8, 256)


def test_vovnet_pretrained_remap_loads_strictly(official_backbone: TransfuserBackbone) -> None:
    encoder = official_backbone.image_encoder
    own = encoder.state_dict()
    before = own["fpn_output5.weight"].clone()
    pretrained = {f"backbone.{k}": v for k, v in own.items()}
    pretrained["backbone.fpn_output5.weight"] = torch.full_like(before, 0.5)
    pretrained["roi_heads.box_predictor.weight"] = torch.zeros(3)  # non-backbone keys are dropped
    remapped = vovnet_state_from_pretrained(pretrained)
    assert set(remapped) == set(own)
    try:
        encoder.load_state_dict(remapped, strict=True)
        assert torch.all(encoder.fpn_output5.weight == 0.5)
    finally:
        with torch.no_grad():
            encoder.fpn_output5.weight.copy_(before)


def test_official_backbone_forward_shapes(official_backbone: TransfuserBackbone) -> None:
    gen = torch.Generator().manual_seed(0)
    image = torch.rand(1, 3, 512, 2048, generator=gen)
    lidar = torch.rand(1, 1, 256, 256, generator=gen)
    with torch.no_grad():
        fused, topdown = official_backbone(image, lidar)
    assert tuple(fused.shape) == (1, 512, 8, 8)
    assert tuple(topdown.shape) == (1, 64, 64, 64)
    assert torch.isfinite(fused).all() and torch.isfinite(topdown).all()
    assert float(topdown.min()) >= 0.0  # the top-down path ends in a ReLU


def test_vovnet_p6_fast_path_equals_full_pyramid(official_backbone: TransfuserBackbone) -> None:
    fpn = official_backbone.image_encoder
    x = torch.randn(1, 3, 32, 128, generator=torch.Generator().manual_seed(2))  # small: p6 is 1 x 2
    with torch.no_grad():
        pyramid = fpn(x)
        fast = fpn.top_feature(x)
    sizes = {name: tuple(t.shape[2:]) for name, t in pyramid.items()}
    assert sizes == {"p2": (8, 32), "p3": (4, 16), "p4": (2, 8), "p5": (1, 4), "p6": (1, 2)}
    assert all(t.shape[1] == 256 for t in pyramid.values())
    torch.testing.assert_close(fast, pyramid["p6"], rtol=0, atol=0)
    # Training mode: the full pyramid runs, so BN statistics of the unused p2 output conv update like upstream.
    norm = fpn.fpn_output2.norm
    saved = (norm.running_mean.clone(), norm.running_var.clone(), norm.num_batches_tracked.clone())
    fpn.train()
    try:
        with torch.no_grad():
            fpn.top_feature(x)
        assert not torch.equal(saved[0], norm.running_mean)
    finally:
        fpn.eval()
        norm.running_mean.copy_(saved[0])
        norm.running_var.copy_(saved[1])
        norm.num_batches_tracked.copy_(saved[2])


def test_resnet34_blocks_and_stage_shapes() -> None:
    net = resnet34_features(in_chans=2).eval()
    assert [len(getattr(net, f"layer{i}")) for i in range(1, 5)] == [3, 4, 6, 3]
    assert net.layer1[0].downsample is None
    assert all(getattr(net, f"layer{i}")[0].downsample is not None for i in (2, 3, 4))
    assert tuple(net.conv1.weight.shape) == (64, 2, 7, 7)
    # timm zero_init_last: the last BN of every residual branch starts at zero.
    assert all(not block.bn2.weight.detach().any() for i in range(1, 5) for block in getattr(net, f"layer{i}"))
    with torch.no_grad():
        outs = net(torch.rand(1, 2, 64, 96))
    assert [tuple(o.shape) for o in outs] == [(1, 64, 16, 24), (1, 128, 8, 12), (1, 256, 4, 6), (1, 512, 2, 3)]
