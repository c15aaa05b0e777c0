"""The vocabulary-decoder cache: bit-identical logits, never stale, damaged files rebuilt, training untouched."""

from __future__ import annotations

import warnings

import pytest
import torch

from goalflow_core.model.goal import GoalModuleConfig, GoalScorerHead
from goalflow_core.model.types import SceneEncoding
from goalflow_core.model.vocabulary_cache import CACHE_SUBDIR, VocabularyDecoderCache, default_cache_dir
from tests.model.planner_fixtures import random_inputs, small_planner


def _logits(encoding: SceneEncoding) -> tuple[torch.Tensor, torch.Tensor]:
    scores = encoding.goal_scores
    return torch.from_numpy(scores.distance_logits), torch.from_numpy(scores.dac_logits)


def _assert_equal(a: SceneEncoding, b: SceneEncoding) -> None:
    for x, y in zip(_logits(a), _logits(b), strict=True):
        assert torch.equal(x, y)


def _uncached(planner, inputs) -> SceneEncoding:
    """encode with an empty memory-only cache: the vocabulary decoder is computed."""
    head = planner.navi_model.head
    kept = head.vocabulary_cache
    head.vocabulary_cache = VocabularyDecoderCache()
    try:
        return planner.encode(inputs)
    finally:
        head.vocabulary_cache = kept


@pytest.fixture(scope="module")
def planner():
    return small_planner()


def test_memory_cache_gives_bit_identical_logits_on_every_scene(planner) -> None:
    head = planner.navi_model.head
    head.vocabulary_cache = VocabularyDecoderCache()
    a, b = random_inputs(planner.config, 1), random_inputs(planner.config, 2)
    first = planner.encode(a)
    assert head.vocabulary_cache.last_source == "computed"
    second = planner.encode(b)
    assert head.vocabulary_cache.last_source == "memory"
    _assert_equal(second, _uncached(planner, b))
    _assert_equal(planner.encode(a), first)
    assert not torch.equal(_logits(first)[0], _logits(second)[0])  # the scene part still depends on the scene


def test_weight_changes_in_process_are_never_served_stale(planner) -> None:
    inputs = random_inputs(planner.config, 3)
    before = planner.encode(inputs)
    decoder = planner.navi_model.head._voc_decoder
    with torch.no_grad():  # what an optimiser step does: an in-place update of a parameter
        decoder.layers[0].linear1.weight.add_(0.05)
    after = planner.encode(inputs)
    assert planner.navi_model.head.vocabulary_cache.last_source == "computed"
    assert not torch.equal(_logits(after)[0], _logits(before)[0])
    _assert_equal(after, _uncached(planner, inputs))
    other = small_planner(seed=7).navi_model.state_dict()  # another checkpoint loaded into the same model
    planner.navi_model.load_state_dict(other)
    reloaded = planner.encode(inputs)
    assert planner.navi_model.head.vocabulary_cache.last_source == "computed"
    _assert_equal(reloaded, _uncached(planner, inputs))


def test_a_different_vocabulary_misses(planner) -> None:
    inputs = random_inputs(planner.config, 4)
    planner.encode(inputs)
    original = planner.navi_model.vocabulary.clone()
    try:
        planner.navi_model.set_vocabulary(original.numpy() * 1.5)
        scaled = planner.encode(inputs)
        assert planner.navi_model.head.vocabulary_cache.last_source == "computed"
        _assert_equal(scaled, _uncached(planner, inputs))
        with torch.no_grad():  # an in-place edit of the vocabulary buffer misses too
            planner.navi_model.vocabulary[0, 0] += 3.0
        planner.encode(inputs)
        assert planner.navi_model.head.vocabulary_cache.last_source == "computed"
    finally:
        planner.navi_model.set_vocabulary(original.numpy())


def test_disk_cache_is_exact_keyed_by_weights_and_rebuilds_damaged_files(tmp_path) -> None:
    first = small_planner(cache_dir=tmp_path)
    a, b = random_inputs(first.config, 1), random_inputs(first.config, 2)
    reference = _uncached(first, b)
    first.encode(a)
    files = sorted((tmp_path / CACHE_SUBDIR).glob("*.pt"))
    assert len(files) == 1 and not list((tmp_path / CACHE_SUBDIR).glob(".*.tmp"))

    again = small_planner(cache_dir=tmp_path)  # a new process with the same checkpoint: the file is read
    _assert_equal(again.encode(b), reference)
    assert again.navi_model.head.vocabulary_cache.last_source == "disk"

    other = small_planner(seed=3, cache_dir=tmp_path)  # another checkpoint never reads the first one's file
    other_enc = other.encode(b)
    assert other.navi_model.head.vocabulary_cache.last_source == "computed"
    _assert_equal(other_enc, _uncached(other, b))
    assert len(list((tmp_path / CACHE_SUBDIR).glob("*.pt"))) == 2

    files[0].write_bytes(b"PK\x03\x04 not a real archive")
    damaged = small_planner(cache_dir=tmp_path)
    with pytest.warns(UserWarning, match="damaged.*rebuilding"):
        rebuilt = damaged.encode(b)
    assert damaged.navi_model.head.vocabulary_cache.last_source == "computed"
    _assert_equal(rebuilt, reference)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fresh = small_planner(cache_dir=tmp_path)
        _assert_equal(fresh.encode(b), reference)  # the rewritten file reads without a warning
    assert fresh.navi_model.head.vocabulary_cache.last_source == "disk"


def test_training_recomputes_with_gradients_and_never_touches_the_cache() -> None:
    torch.manual_seed(0)
    head = GoalScorerHead(16, GoalModuleConfig(num_heads=2, ffn_dim=32, num_layers=2, vocabulary_size=32))
    gen = torch.Generator().manual_seed(1)
    bev, status = torch.randn(2, 64, 16, generator=gen), torch.randn(2, 16, generator=gen)
    vocabulary = torch.randn(32, 3, generator=gen) * 10
    head.eval()
    with torch.no_grad():
        head(bev, status, vocabulary)
    assert head.vocabulary_cache.last_source == "computed"
    head.vocabulary_cache.last_source = None
    head.train()
    im, dac = head(bev, status, vocabulary)
    (im.sum() + dac.sum()).backward()
    assert head.vocabulary_cache.last_source is None  # neither looked up nor stored
    grads = [p.grad for p in head._voc_decoder.parameters()]
    assert all(g is not None for g in grads) and any(g.abs().sum() > 0 for g in grads)
    head.eval()  # eval with a gradient (e.g. a validation pass that backpropagates) does not use it either
    head(bev, status, vocabulary)
    assert head.vocabulary_cache.last_source is None


def test_cache_folder_follows_the_environment(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("GOALFLOW_VIZ_CACHE_DIR", str(tmp_path / "explicit"))
    assert default_cache_dir() == tmp_path / "explicit"
    monkeypatch.delenv("GOALFLOW_VIZ_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "goalflow-viz"
    assert small_planner().navi_model.head.vocabulary_cache.folder is None  # nothing on disk unless asked


def test_cached_tensor_equals_the_decoder_output_at_any_batch(planner) -> None:
    head = planner.navi_model.head
    vocabulary = planner.navi_model.vocabulary
    gen = torch.Generator().manual_seed(9)
    bev = torch.randn(3, 64, head.d_model, generator=gen)
    status = torch.randn(3, head.d_model, generator=gen)
    with torch.inference_mode():
        head.vocabulary_cache = VocabularyDecoderCache()
        uncached = head(bev, status, vocabulary)
        cached = head(bev, status, vocabulary)
    assert head.vocabulary_cache.last_source == "memory"
    for x, y in zip(cached, uncached, strict=True):
        assert torch.equal(x, y)
