"""Latency of GoalFlowPlanner.encode / plan on the CPU (randomly initialised weights: timing only).

Usage:
    .venv/bin/python benchmarks/bench_model.py                 # demo table + official (2 runs each)
    .venv/bin/python benchmarks/bench_model.py --official-runs 0   # demo only
    .venv/bin/python benchmarks/bench_model.py --runs 0 --official-runs 1    # official only

Demo: `plan` with 128 samples at T = 1, 5, 10, 20, shadow on and off, median of --runs; `encode` median of --runs.
Denoiser pass (demo, 128 samples x 14 tokens): our forward against the release's forward written out
(`tests/model/literal_denoiser.py`, the baseline), interleaved in one loop, with the ratio.
Official (D 1024, VoVNet-99 / ResNet-34, vocabulary 8192): encode and plan (T = 5, 128 samples, shadow on) for
--official-runs runs each. Prints one table; all numbers are milliseconds.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.flow.denoiser import ConditionDropout
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import ModelInputs
from goalflow_core.model.vocabulary import synthetic_vocabulary

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.model.literal_denoiser import literal_release_forward  # noqa: E402


def _planner(config: GoalFlowConfig) -> GoalFlowPlanner:
    torch.manual_seed(0)
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size)
    return GoalFlowPlanner(config, GoalFlowTrajModel(config), vocabulary, GoalFlowNaviModel(config, vocabulary))


def _inputs(config: GoalFlowConfig) -> ModelInputs:
    gen = torch.Generator().manual_seed(0)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10, help="timed runs per demo row (median reported); 0 skips")
    parser.add_argument("--official-runs", type=int, default=2, help="timed runs per official row; 0 skips")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch default)")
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

    if args.official_runs > 0:
        official = GoalFlowConfig.official()
        start = time.perf_counter()
        planner = _planner(official)
        build_ms = (time.perf_counter() - start) * 1e3
        rows.append(("official", "build both models (random init)", build_ms, build_ms))
        inputs = _inputs(official)
        encodings = []
        med, best = _median_ms(lambda: encodings.append(planner.encode(inputs)), args.official_runs, warmup=0)
        rows.append(("official", "encode (perception + goal scores, N=8192)", med, best))
        stages = encodings[-1].timings_ms
        rows.append(("official", "  of which perception (traj trunk)", stages["perception"], stages["perception"]))
        rows.append(("official", "  of which goal scores (navi model)", stages["goal_scores"], stages["goal_scores"]))
        for shadow in (False, True):
            params = replace(official.plan, steps=5, samples=128, shadow=shadow)
            med, best = _median_ms(lambda p=params: planner.plan(encodings[-1], p), args.official_runs, warmup=0)
            rows.append(("official", f"plan T=5  M=128 shadow={'on ' if shadow else 'off'}", med, best))

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU float32, load average {load:.2f}")
    print(f"{'config':<9} {'stage':<46} {'median ms':>10} {'min ms':>9}")
    for config_name, stage, med, best in rows:
        figures = "" if med != med else f"{med:>10.1f} {best:>9.1f}"  # NaN: a text-only row
        print(f"{config_name:<9} {stage:<46} {figures}")


if __name__ == "__main__":
    main()
