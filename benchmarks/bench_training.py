"""Seconds per optimisation step of each demo training stage on the CPU (synthetic batches, demo config).

Usage:
    .venv/bin/python benchmarks/bench_training.py [--runs 5] [--threads 2]

Prints the median over --runs steps (after one warm-up step) for: stage 1 perception (batch 8), stage 2 flow
(batch 64, cached F_env; also with the weight-average update, and the ratio of the two), stage 3 goal scorer
(batch 16, cached BEV tokens, 1024-point vocabulary), the ego-status MLP (batch 64), and the eval-mode perception
forward used to cache the encodings (per sample).
Multiply by the steps of a run (`TrainPlan` defaults: 1040 scenes -> 130 / 1700 / 520 / 4900 steps) to budget it.
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_core.model.config import GoalFlowConfig  # noqa: E402
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel  # noqa: E402
from goalflow_core.model.vocabulary import synthetic_vocabulary  # noqa: E402
from goalflow_core.training.baselines import EgoStatusMLP  # noqa: E402
from goalflow_core.training.stages import (  # noqa: E402
    ego_mlp_parameters,
    ego_mlp_step_fn,
    encode_training_set,
    flow_parameters,
    flow_step_fn,
    goal_parameters,
    goal_step_fn,
    init_navi_from_traj,
    perception_parameters,
    perception_step_fn,
)
from tests.training.fixtures import tiny_training_set  # noqa: E402


def _time_steps(step_fn, params, batch: int, runs: int, average: bool = False) -> float:
    """Median seconds of one optimisation step; `average` adds the weight-average update run_stage makes with
    ema_decay > 0."""
    params = list(params)
    opt = torch.optim.Adam(params, lr=1e-4)
    ema = [p.detach().clone() for p in params] if average else None
    rng, gen = random.Random(0), torch.Generator().manual_seed(0)
    times = []
    for i in range(runs + 1):
        index = torch.arange(batch)
        start = time.perf_counter()
        loss, _ = step_fn(index, rng, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if ema is not None:
            with torch.no_grad():
                torch._foreach_lerp_(ema, [p.detach() for p in params], 1e-3)
        if i:
            times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = GoalFlowConfig.demo()
    data = tiny_training_set(cfg, num=64)
    data.dac = torch.zeros(64, cfg.goal.vocabulary_size)
    torch.manual_seed(0)
    traj = GoalFlowTrajModel(cfg)
    rows = [("perception step (B=8)", _time_steps(perception_step_fn(traj, data), perception_parameters(traj), 8,
                                                  args.runs))]
    start = time.perf_counter()
    enc = encode_training_set(traj, data, batch_size=32)
    rows.append(("eval perception per sample", (time.perf_counter() - start) / len(data)))
    rows.append(("flow step (B=64)", _time_steps(flow_step_fn(traj, data, enc), flow_parameters(traj), 64,
                                                 args.runs)))
    rows.append(("flow step + weight average", _time_steps(flow_step_fn(traj, data, enc), flow_parameters(traj),
                                                           64, args.runs, average=True)))
    navi = GoalFlowNaviModel(cfg, synthetic_vocabulary(cfg.goal.vocabulary_size))
    init_navi_from_traj(navi, traj)
    rows.append(("goal step (B=16, N=1024)", _time_steps(goal_step_fn(navi, data, enc), goal_parameters(navi), 16,
                                                         args.runs)))
    mlp = EgoStatusMLP()
    rows.append(("ego-MLP step (B=64)", _time_steps(ego_mlp_step_fn(mlp, data), ego_mlp_parameters(mlp), 64,
                                                    args.runs)))
    print(f"threads {args.threads}, median of {args.runs} steps")
    for name, seconds in rows:
        print(f"{name:32s} {seconds * 1e3:9.1f} ms")
    plain, averaged = rows[2][1], rows[3][1]
    print(f"weight average / plain flow step: {averaged / plain:.2f}x")


if __name__ == "__main__":
    main()
