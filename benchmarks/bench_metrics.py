"""Scoring time of goalflow_core.metrics: 128 samples + the human (129) / 512 candidates against 50 agents.

Usage: .venv/bin/python benchmarks/bench_metrics.py [--runs 7]
Builds the metrics test scenario (a real GPKG map written and read back) in a temp dir, 50 GT agents (40 moving
vehicles, 5 pedestrians, 5 static objects spread over the road), and random smooth candidate trajectories.
Prints the median wall time of `score_trajectories` per configuration: the default (NAVSIM's LQR tracker + bicycle),
the same with the LQR written as NAVSIM's matrices (tests/metrics/literal_lqr.py, the baseline of the closed
forms, with its ratio), and the interpolated deviation; plus goal-DAC labelling of 8192 poses.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_core.metrics import (  # noqa: E402
    MetricsConfig,
    goal_dac_labels,
    scene_context_from_scene,
    score_trajectories,
    states,  # noqa: E402
)
from tests.metrics.literal_lqr import matrix_simulation  # noqa: E402
from tests.metrics.scenario import Agent, load_patch, make_scene, write_map  # noqa: E402


def _agents(rng: np.random.Generator, count: int = 50) -> list[Agent]:
    agents = []
    for k in range(count):
        x, y = rng.uniform(-40, 120), rng.uniform(-5, 8)
        if k < 40:
            agents.append(Agent(f"veh{k}", x, y, vx=rng.uniform(0, 12) * (1 if y < 1.75 else -1)))
        elif k < 45:
            agents.append(Agent(f"ped{k}", x, y, vy=rng.uniform(-1.5, 1.5), length=0.6, width=0.6,
                                name="pedestrian"))
        else:
            agents.append(Agent(f"cone{k}", x, y, length=0.5, width=0.5, name="traffic_cone"))
    return agents


def _candidates(rng: np.random.Generator, count: int) -> np.ndarray:
    t = np.arange(1, 9) * 0.5
    speed = rng.uniform(0, 15, (count, 1))
    curvature = rng.uniform(-0.04, 0.04, (count, 1))
    s = speed * t[None]
    heading = curvature * s
    x = np.where(np.abs(curvature) > 1e-6, np.sin(heading) / np.where(curvature == 0, 1, curvature), s)
    y = np.where(np.abs(curvature) > 1e-6, (1 - np.cos(heading)) / np.where(curvature == 0, 1, curvature), 0.0)
    return np.stack([x, y, heading], axis=-1)


def _median_ms(fn, runs: int) -> tuple[float, float]:
    """(median wall ms, median process-CPU ms); CPU time is less sensitive to other jobs on a shared machine."""
    fn()  # warm-up (caches, imports)
    wall, cpu = [], []
    for _ in range(runs):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return statistics.median(wall), statistics.median(cpu)


@contextlib.contextmanager
def _literal_lqr(enabled: bool) -> Iterator[None]:
    """Swap in the step-by-step matrix form of NAVSIM's PDMSimulator (the baseline) while enabled."""
    if not enabled:
        yield
        return
    saved = states.simulate_lqr_reference
    states.simulate_lqr_reference = matrix_simulation
    try:
        yield
    finally:
        states.simulate_lqr_reference = saved


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        patch = load_patch(write_map(Path(tmp)))
    scene = make_scene(_agents(rng), ego_speed=8.0)
    context = scene_context_from_scene(scene, patch)
    print(f"scene: {context.observation.num_tracks} tracks x {context.observation.num_times} times, "
          f"{len(context.lane_ids)} lane polygons")
    for count in (129, 512):
        candidates = _candidates(rng, count)
        timed = {}
        for label, mode, literal in (("lqr_bicycle (default)", "lqr_bicycle", False),
                                     ("lqr_bicycle, matrix LQR", "lqr_bicycle", True),
                                     ("interpolated", "interpolated", False)):
            config = MetricsConfig(state_mode=mode)
            with _literal_lqr(literal):
                timed[label] = _median_ms(lambda c=candidates, cfg=config: score_trajectories(c, context, cfg),
                                          args.runs)
            wall, cpu = timed[label]
            print(f"score_trajectories  {label:24s} M={count:4d}: {wall:8.1f} ms wall, {cpu:8.1f} ms CPU "
                  f"(median of {args.runs})")
        ratio = timed["lqr_bicycle, matrix LQR"][0] / timed["lqr_bicycle (default)"][0]
        print(f"  closed-form LQR vs matrix LQR, M={count}: {ratio:.2f}x faster")
    goals = np.column_stack([rng.uniform(-20, 80, 8192), rng.uniform(-15, 15, 8192), rng.uniform(-np.pi, np.pi, 8192)])
    wall, cpu = _median_ms(lambda: goal_dac_labels(goals, patch), args.runs)
    print(f"goal_dac_labels     N=8192:              {wall:8.1f} ms wall, {cpu:8.1f} ms CPU (median of {args.runs})")


if __name__ == "__main__":
    main()
