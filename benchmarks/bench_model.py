"""Latency of GoalFlowPlanner.encode / plan on the CPU (randomly initialised weights: timing only).

Usage:
    .venv/bin/python benchmarks/bench_model.py                 # demo table + official (2 runs each)
    .venv/bin/python benchmarks/bench_model.py --official-runs 0   # demo only
    .venv/bin/python benchmarks/bench_model.py --runs 0 --official-runs 1    # official only
    .venv/bin/python benchmarks/bench_model.py --runs 0 --official-runs 1 --bf16    # ... and opt-in bf16

Demo: `plan` with 128 samples at T = 1, 5, 10, 20, shadow on and off, median of --runs; `encode` median of --runs.
Denoiser pass (demo, 128 samples x 14 tokens): our forward against the release's forward written out
(`tests/model/literal_denoiser.py`, the baseline), interleaved in one loop, with the ratio.
Official (D 1024, VoVNet-99 / ResNet-34, vocabulary 8192), --official-runs runs of each row, interleaved so that
load changes hit every row alike:
- encode as before (baseline: no vocabulary-decoder cache, torch's fused self-attention) against encode of a second
  scene once the vocabulary decoder is cached (in memory; and read from a fresh disk cache), with the per-stage
  breakdown and the ratio; the largest logit difference of the SDPA path (with --bf16 also of opt-in bf16
  autocast) against the baseline;
- plan T = 5, M = 128, shadow on, and a sigma re-plan through `plan_progressive`: time to the provisional result
  (first visible) and to the final one, against a plain `plan` (baseline).
Compute floor (both configs): the float32 FLOPs of the cached encode (official) and of a T = 5, M = 128, shadow-on
plan (demo), counted with torch.profiler (convolutions and matrix products; attention from its shapes), divided
by this machine's float32 matrix-product rate measured in the same run (a 2048^3 matmul at the same thread count):
no exact float32 implementation of the same maths runs faster than that here.
Prints one table; all numbers are milliseconds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.flow.denoiser import ConditionDropout
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import ModelInputs, SceneEncoding
from goalflow_core.model.vocabulary import synthetic_vocabulary
from goalflow_core.model.vocabulary_cache import VocabularyDecoderCache

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.model.literal_denoiser import literal_release_forward  # noqa: E402


def counted_flops(fn) -> float:
    """Float32 FLOPs of `fn()`: torch.profiler's count for convolutions and matrix products, plus attention from its
    shapes (4 B H L S E per `scaled_dot_product_attention`, which the profiler does not count)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], with_flops=True, record_shapes=True) as prof:
        fn()
    total = 0.0
    for event in prof.events():
        if event.name == "aten::scaled_dot_product_attention":
            (b, h, q_len, e), (_, _, kv_len, _) = event.input_shapes[:2]
            total += 4.0 * b * h * q_len * kv_len * e
        elif event.flops:
            total += float(event.flops)
    return total


def matmul_gflops(size: int = 2048, runs: int = 5) -> float:
    """This machine's float32 matrix-product rate at torch's current thread count (median of `runs`)."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2.0 * size**3 / statistics.median(times) / 1e9


def _floor_rows(config: str, what: str, fn, measured_ms: float) -> list[Row]:
    flops = counted_flops(fn)
    rate = matmul_gflops()
    floor_ms = flops / (rate * 1e6)
    return [
        _text(f"compute floor of {what}: {flops / 1e9:.0f} GFLOP at {rate:.0f} GFLOP/s "
              f"(2048^3 matmul, {torch.get_num_threads()} threads)", config),
        (config, f"  floor: {what}", floor_ms, floor_ms),
        _text(f"  measured / floor: {measured_ms / floor_ms:.2f}", config),
    ]


def _planner(config: GoalFlowConfig) -> GoalFlowPlanner:
    torch.manual_seed(0)
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size)
    return GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary, GoalFlowNaviModel(config, vocabulary))


def _inputs(config: GoalFlowConfig, seed: int = 0) -> ModelInputs:
    gen = torch.Generator().manual_seed(seed)
    h, w = config.perception.camera_size
    return ModelInputs(
        torch.rand(1, 3, h, w, generator=gen), (torch.rand(1, 1, 256, 256, generator=gen) > 0.97).float(),
        torch.tensor([[0.0, 1.0, 0.0, 0.0, 8.0, 0.0, 0.3, 0.0]]),
    )


def _median_ms(fn, runs: int, warmup: int = 2) -> tuple[float, float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), min(times)


def _denoiser_rows(planner: GoalFlowPlanner, runs: int) -> list[tuple[str, str, float, float]]:
    """One denoiser pass, ours vs the literal release forward, timed alternately (same machine state)."""
    denoiser = planner.traj_model.denoiser
    gen = torch.Generator().manual_seed(1)
    x_t = torch.randn(128, 12, 30, generator=gen)
    conditions = torch.randn(1, 2, denoiser.d_model, generator=gen)
    t = torch.tensor(0.4)
    calls = {
        "release, written out (baseline)": lambda: literal_release_forward(denoiser, x_t, t, conditions,
                                                                                   ConditionDropout.NONE),
        "ours": lambda: denoiser(x_t, t, conditions),
    }
    times: dict[str, list[float]] = {name: [] for name in calls}
    with torch.inference_mode():
        for _ in range(3):
            for call in calls.values():
                call()
        for _ in range(max(runs, 1) * 5):
            for name, call in calls.items():
                start = time.perf_counter()
                call()
                times[name].append((time.perf_counter() - start) * 1e3)
    medians = {name: statistics.median(ts) for name, ts in times.items()}
    rows = [("demo", f"denoiser pass M=128: {name}", medians[name], min(ts)) for name, ts in times.items()]
    ratio = medians["release, written out (baseline)"] / medians["ours"]
    rows.append(("demo", f"  speed-up vs baseline: {ratio:.2f}x", float("nan"), float("nan")))
    return rows


Row = tuple[str, str, float, float]


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return (time.perf_counter() - start) * 1e3, out


def _row(stage: str, times: list[float]) -> Row:
    return ("official", stage, statistics.median(times), min(times))


def _text(stage: str, config: str = "official") -> Row:
    return (config, stage, float("nan"), float("nan"))


def _max_diff(a: SceneEncoding, b: SceneEncoding) -> float:
    sa, sb = a.goal_scores, b.goal_scores
    im = np.abs(sa.distance_logits - sb.distance_logits).max()
    return float(max(im, np.abs(sa.dac_logits - sb.dac_logits).max()))


class _EchoedRows(list):
    """Rows that are also printed to stderr as they come (official runs take minutes)."""

    def append(self, row: Row) -> None:
        super().append(row)
        print(f"  ... {row[1]}: {row[2]:.0f} ms (load {os.getloadavg()[0]:.1f})", file=sys.stderr, flush=True)


def _official_rows(runs: int, official: GoalFlowConfig | None = None, bf16: bool = False) -> list[Row]:
    official = GoalFlowConfig.official() if official is None else official
    build_ms, planner = _timed(lambda: _planner(official))
    rows: list[Row] = _EchoedRows()
    rows.append(("official", "build both models (random init)", build_ms, build_ms))
    head = planner.navi_model.head
    scene_a, scene_b = _inputs(official, 0), _inputs(official, 1)

    def baseline() -> SceneEncoding:  # the code before the cache: no cache, fused (native) self-attention
        head.vocabulary_cache = VocabularyDecoderCache()
        head.set_native_self_attention(True)
        try:
            return planner.encode(scene_b)
        finally:
            head.set_native_self_attention(False)

    cold_ms, _ = _timed(lambda: planner.encode(scene_a))  # computes and caches the vocabulary decoder (SDPA)
    rows.append(("official", "encode, first scene (vocabulary decoder computed)", cold_ms, cold_ms))
    warm_cache = head.vocabulary_cache
    base_times, warm_times, base_enc, warm_enc = [], [], None, None
    for _ in range(runs):
        ms, base_enc = _timed(baseline)
        base_times.append(ms)
        head.vocabulary_cache = warm_cache  # what the first scene left
        ms, warm_enc = _timed(lambda: planner.encode(scene_b))
        warm_times.append(ms)
    rows.append(_row("encode, baseline (no cache, fused self-attention)", base_times))
    rows.append(_row("encode, second scene, vocabulary decoder cached", warm_times))
    ratio = statistics.median(base_times) / statistics.median(warm_times)
    rows.append(_text(f"  speed-up vs baseline: {ratio:.2f}x"))
    for label, enc in (("baseline", base_enc), ("cached", warm_enc)):
        for stage in ("perception", "navi_perception", "vocabulary_decoder", "scene_decoder"):
            ms = enc.timings_ms[stage]
            rows.append(("official", f"  {label}: {stage}", ms, ms))
    rows.append(_text(f"  max |logit diff| cached SDPA vs baseline: {_max_diff(warm_enc, base_enc):.2e}"))
    rows.extend(_floor_rows("official", "encode, second scene", lambda: planner.encode(scene_b),
                            statistics.median(warm_times)))
    with tempfile.TemporaryDirectory() as folder:
        vocabulary, decoder = planner.navi_model.vocabulary, head._voc_decoder
        context = head.vocabulary_context(vocabulary, torch.float32)
        value = warm_cache.lookup(decoder, vocabulary, context)
        write_ms, _ = _timed(lambda: VocabularyDecoderCache(folder).store(decoder, vocabulary, context, value))
        head.vocabulary_cache = VocabularyDecoderCache(folder)  # a new process: only the file is there
        read_ms, disk_enc = _timed(lambda: planner.encode(scene_b))
        rows.append(("official", "  write the disk cache file (digest + 32 MB)", write_ms, write_ms))
        rows.append(("official", "encode, second scene, reading the disk cache", read_ms, read_ms))
        same = all(np.array_equal(getattr(disk_enc.goal_scores, f), getattr(warm_enc.goal_scores, f))
                   for f in ("distance_logits", "dac_logits"))
        rows.append(_text(f"  disk-cached logits bit-identical to memory-cached: {same}"))
        head.vocabulary_cache = warm_cache
    if bf16:
        planner.autocast_dtype = torch.bfloat16
        try:
            planner.encode(scene_a)  # the bf16 vocabulary decoder (its own cache entry)
            bf16_ms, bf16_enc = _timed(lambda: planner.encode(scene_b))
        finally:
            planner.autocast_dtype = None
        rows.append(("official", "encode, second scene, bf16 autocast (opt-in)", bf16_ms, bf16_ms))
        rows.append(_text(f"  max |logit diff| bf16 vs float32: {_max_diff(bf16_enc, warm_enc):.2e}"))

    encoding = warm_enc
    params = replace(official.plan, steps=5, samples=128, shadow=True)
    planner.plan(encoding, params)  # measures this machine's denoiser throughput for the estimate
    plain_times, first_times, final_times, ks = [], [], [], []
    for i in range(runs):
        p = replace(params, sigma=0.1 + 0.01 * (i + 1))  # a sigma move: both flows run again
        ms, plain = _timed(lambda p=p: planner.plan(encoding, p))
        plain_times.append(ms)
        start = time.perf_counter()
        stream = planner.plan_progressive(encoding, p)
        provisional = next(stream)
        first_times.append((time.perf_counter() - start) * 1e3)
        final = next(stream)
        final_times.append((time.perf_counter() - start) * 1e3)
        ks.append(provisional.samples_shown if provisional.provisional else params.samples)
        assert np.array_equal(final.samples, plain.samples) and np.array_equal(final.output, plain.output)
    estimate = planner.estimate_plan(encoding, params)
    rows.append(_row("plan T=5 M=128 shadow on (baseline)", plain_times))
    rows.append(_row(f"progressive sigma re-plan: first visible (K={ks[-1]})", first_times))
    rows.append(_row("progressive sigma re-plan: final (= plan, checked)", final_times))
    sooner = statistics.median(plain_times) / statistics.median(first_times)
    rows.append(_text(f"  first visible {sooner:.1f}x sooner than a plain plan; estimate {estimate.full_ms:.0f} ms "
                      f"full, {estimate.provisional_ms or 0:.0f} ms provisional"))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="timed runs per demo row (median reported); 0 skips")
    parser.add_argument("--official-runs", type=int, default=2, help="timed runs per official row; 0 skips")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
    parser.add_argument("--bf16", action="store_true", help="official: also encode under bf16 autocast (slow "
                        "without AVX-512 BF16 / AMX) and report its logit error")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    rows: list[tuple[str, str, float, float]] = []
    if args.runs > 0:
        demo = GoalFlowConfig.demo()
        planner = _planner(demo)
        inputs = _inputs(demo)
        encoding = planner.encode(inputs)
        med, best = _median_ms(lambda: planner.encode(inputs), args.runs)
        rows.append(("demo", "encode (perception + goal scores, N=1024)", med, best))
        rows.extend(_denoiser_rows(planner, args.runs))
        for shadow in (False, True):
            for steps in (1, 5, 10, 20):
                params = replace(demo.plan, steps=steps, samples=128, shadow=shadow)
                med, best = _median_ms(lambda p=params: planner.plan(encoding, p), args.runs)
                rows.append(("demo", f"plan T={steps:<2d} M=128 shadow={'on ' if shadow else 'off'}", med, best))
                if steps == 5 and shadow:
                    rows.extend(_floor_rows("demo", "plan T=5 M=128 shadow on",
                                            lambda p=params: planner.plan(encoding, p), med))

    if args.official_runs > 0:
        rows.extend(_official_rows(args.official_runs, bf16=args.bf16))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU float32, load average {load:.2f}")
    print(f"{'config':<9} {'stage':<62} {'median ms':>10} {'min ms':>9}")
    for config_name, stage, med, best in rows:
        figures = "" if med != med else f"{med:>10.1f} {best:>9.1f}"  # NaN: a text-only row
        print(f"{config_name:<9} {stage:<62} {figures}")


if __name__ == "__main__":
    main()
