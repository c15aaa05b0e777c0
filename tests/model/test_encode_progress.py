"""encode's progress reports, the per-token goal-score files, and the autocast choice (CPU-side cover of CUDA)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from goalflow_core.errors import InvalidParameter, MissingFileError
from goalflow_core.model.goal_score_files import (
    goal_score_paths,
    has_goal_score_files,
    read_goal_score_files,
    write_encoding_goal_scores,
    write_goal_score_files,
)
from goalflow_core.model.planner import autocast_dtype
from goalflow_core.model.types import EncodeProgress, EncodeStage
from goalflow_core.model.vocabulary_cache import VocabularyDecoderCache
from tests.model.planner_fixtures import random_inputs, small_planner

NAVI_STAGES = [EncodeStage.PERCEPTION, EncodeStage.NAVI_PERCEPTION, EncodeStage.VOCABULARY_DECODER,
               EncodeStage.SCENE_DECODER, EncodeStage.DONE]


@pytest.fixture(scope="module")
def planner():
    return small_planner()


def test_progress_reports_every_stage_in_order_with_the_cache_state(planner) -> None:
    planner.navi_model.head.vocabulary_cache = VocabularyDecoderCache()
    inputs = random_inputs(planner.config, 1)
    reports: list[EncodeProgress] = []
    quiet = planner.encode(inputs)  # no callback: the same result
    first = planner.encode(inputs, progress=reports.append)
    assert [r.stage for r in reports] == NAVI_STAGES
    assert [r.index for r in reports] == [0, 1, 2, 3, 4] and {r.total for r in reports} == {4}
    assert [r.fraction for r in reports] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert all(a.elapsed_ms <= b.elapsed_ms for a, b in zip(reports, reports[1:], strict=False))
    assert reports[2].detail == "cached in memory"
    np.testing.assert_array_equal(first.goal_scores.final_score, quiet.goal_scores.final_score)
    assert {"perception", "navi_perception", "vocabulary_decoder", "scene_decoder", "total"} <= set(first.timings_ms)

    planner.navi_model.head.vocabulary_cache = VocabularyDecoderCache()
    reports.clear()
    planner.encode(inputs, progress=reports.append)
    assert reports[2].detail == "computing"


def test_progress_for_a_scene_and_for_goal_score_files(planner, tmp_path) -> None:
    from goalflow_core.data.pcd import write_binary_pcd
    from goalflow_core.data.types import Lidar
    from tests.model.feature_scenes import cameras, straight_scene

    colours = {"CAM_L0": (200, 30, 90), "CAM_F0": (10, 120, 250), "CAM_R0": (51, 102, 153)}
    points = np.zeros((2, 6), np.float32)
    points[:, :3] = [(10.0, -5.0, 0.5), (4.0, 0.0, 0.1)]
    lidar = Lidar(path=write_binary_pcd(tmp_path / "s.pcd", points), ego_from_lidar=np.eye(4))
    scene = straight_scene(step_m=2.0, current_cameras=cameras(tmp_path, colours, 320, 180), current_lidar=lidar)
    stages: list[EncodeStage] = []
    encoding = planner.encode(scene, progress=lambda r: stages.append(r.stage))
    assert stages == [EncodeStage.FEATURES, *NAVI_STAGES]

    write_encoding_goal_scores(tmp_path / "scores", encoding)
    stages.clear()
    from_files = planner.encode(scene, goal_scores_dir=tmp_path / "scores", progress=lambda r: stages.append(r.stage))
    assert stages == [EncodeStage.FEATURES, EncodeStage.PERCEPTION, EncodeStage.GOAL_SCORE_FILES, EncodeStage.DONE]
    for name in ("distance_logits", "dac_logits", "final_score"):
        assert np.array_equal(getattr(from_files.goal_scores, name), getattr(encoding.goal_scores, name)), name


def test_goal_score_files_round_trip_exactly_in_the_release_layout(tmp_path) -> None:
    gen = np.random.default_rng(0)
    im, dac = gen.normal(size=8192).astype(np.float32), gen.normal(size=8192).astype(np.float32) * 30
    im_path, dac_path = write_goal_score_files(tmp_path, "a1b2c3d4e5f60718", im, dac)
    assert (im_path, dac_path) == (tmp_path / "im" / "a1b2c3d4e5f60718.npy", tmp_path / "dac" / "a1b2c3d4e5f60718.npy")
    raw = np.load(im_path, allow_pickle=False)
    assert raw.dtype == np.float32 and raw.shape == (8192,)  # what the release's reader squeezes it to
    got_im, got_dac = read_goal_score_files(tmp_path, "a1b2c3d4e5f60718", 8192)
    assert np.array_equal(got_im, im) and np.array_equal(got_dac, dac)
    assert has_goal_score_files(tmp_path, "a1b2c3d4e5f60718") and not has_goal_score_files(tmp_path, "other")
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]
    with pytest.raises(InvalidParameter, match="expected 1024 logits"):
        read_goal_score_files(tmp_path, "a1b2c3d4e5f60718", 1024)
    with pytest.raises(MissingFileError, match="does not exist"):
        read_goal_score_files(tmp_path, "other", 8192)
    for bad in ("../escape", "", "a/b"):
        with pytest.raises(InvalidParameter, match="plain names"):
            goal_score_paths(tmp_path, bad)
    with pytest.raises(InvalidParameter, match="must be equal"):
        write_goal_score_files(tmp_path, "x", im, dac[:10])
    (tmp_path / "dac" / "junk.npy").write_bytes(b"not an array")
    (tmp_path / "im" / "junk.npy").write_bytes(b"not an array")
    with pytest.raises(InvalidParameter, match="not a readable .npy"):
        read_goal_score_files(tmp_path, "junk", 8192)


def test_autocast_choice_is_the_release_fp16_on_cuda_only() -> None:
    assert autocast_dtype("cuda", fp16=True) is torch.float16
    assert autocast_dtype("cpu", fp16=True) is None  # the CPU runs float32 (the release only ran fp16 on GPUs)
    assert autocast_dtype("cpu", bf16=True) is torch.bfloat16
    assert autocast_dtype("cuda", bf16=True) is torch.bfloat16
    assert autocast_dtype("cuda") is None and autocast_dtype("cpu") is None
    with pytest.raises(InvalidParameter, match="not both"):
        autocast_dtype("cuda", fp16=True, bf16=True)
    cpu = small_planner(fp16=True)
    assert cpu.fp16 is False and cpu.autocast_dtype is None and cpu.device.type == "cpu"


def test_bf16_autocast_is_opt_in_close_and_keeps_the_float32_cache_exact(planner) -> None:
    planner.navi_model.head.vocabulary_cache = VocabularyDecoderCache()
    inputs = random_inputs(planner.config, 5)
    exact = planner.encode(inputs)
    planner.autocast_dtype = torch.bfloat16
    try:
        low = planner.encode(inputs)
        assert planner.navi_model.head.vocabulary_cache.last_source == "computed"  # its own entry, not float32's
        result = planner.plan(low, planner.with_defaults(samples=8))
    finally:
        planner.autocast_dtype = None
    assert result.samples.dtype == np.float32 and np.isfinite(result.samples).all()
    diff = np.abs(low.goal_scores.distance_logits - exact.goal_scores.distance_logits).max()
    assert 0 < diff < 0.1 * np.abs(exact.goal_scores.distance_logits).max() + 0.1
    again = planner.encode(inputs)
    assert np.array_equal(again.goal_scores.distance_logits, exact.goal_scores.distance_logits)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_fp16_encode_and_plan_follow_float32_cpu(tmp_path) -> None:
    cpu = small_planner()
    gpu = small_planner(device="cuda", fp16=True)
    inputs = random_inputs(cpu.config, 2)
    ref, got = cpu.encode(inputs), gpu.encode(inputs)
    assert gpu.autocast_dtype is torch.float16 and got.env_token.device.type == "cuda"
    np.testing.assert_allclose(got.goal_scores.distance_logits, ref.goal_scores.distance_logits, atol=5e-2, rtol=5e-2)
    params = cpu.with_defaults(samples=16)
    np.testing.assert_allclose(gpu.plan(got, params).samples, cpu.plan(ref, params).samples, atol=5e-2, rtol=0)
