"""Scoring time under NAVSIM v2.2 (EPDMS) against v1.1 (PDMS), the same scenes and trajectories in one run.

Usage: .venv/bin/python benchmarks/bench_scoring_versions.py [--scenes 10] [--runs 5] [--no-reactive]
       [--data-root DIR --split S]
Default data: the embedded demo world (generated on first use), every frame a scene (frame_interval 1), so that
v2.2's extended comfort has its previous frame. Per scene: 128 smooth candidate trajectories around the logged
human's speed plus the human itself (129 rows), scored by `score_plan`:
- context: `build_scoring_context` (NAVSIM's metric cache: map, observation, PDM-Closed; v2.2 adds the red
  lights, the logged past, its own PDM-Closed choice and the human filter's run);
- score: `score_plan` of the 129 rows (v2.2 with EC against the previous frame's plan, its states simulated too);
- reactive (when MetricsConfig has `traffic`): v2.2 with NAVSIM's IDM traffic, per candidate, and its cost per row.
Prints the median over scenes of each scene's median over runs, and v2.2 / v1.1 ratios. Target: score <= 1.5x.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_core.data.openscene import NavsimDataset  # noqa: E402
from goalflow_core.data.scene_filter import SceneFilter  # noqa: E402
from goalflow_core.metrics.pdm import MetricsConfig  # noqa: E402
from goalflow_core.metrics.previous_frame import previous_frame_of  # noqa: E402
from goalflow_core.metrics.scoring import build_scoring_context, score_plan  # noqa: E402

SAMPLES = 128


def candidates(rng: np.random.Generator, speed: float, count: int = SAMPLES) -> np.ndarray:
    """(count, 8, 3) smooth arcs at speeds around `speed` (ego frame, 0.5 .. 4.0 s)."""
    t = np.arange(1, 9) * 0.5
    v = np.clip(speed + rng.uniform(-3.0, 3.0, (count, 1)), 0.0, None)
    curvature = rng.uniform(-0.05, 0.05, (count, 1))
    s = v * t[None]
    heading = curvature * s
    safe = np.where(np.abs(curvature) > 1e-6, curvature, 1.0)
    x = np.where(np.abs(curvature) > 1e-6, np.sin(heading) / safe, s)
    y = np.where(np.abs(curvature) > 1e-6, (1 - np.cos(heading)) / safe, 0.0)
    return np.stack([x, y, heading], axis=-1)


def median_ms(fn: Callable[[], object], runs: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def open_split(args: argparse.Namespace) -> NavsimDataset:
    if args.data_root is None:
        from goalflow_core.world.demo import DEMO_SPLIT, ensure_default_demo_data

        root = ensure_default_demo_data()
        return NavsimDataset(root, DEMO_SPLIT, root / "maps", SceneFilter(frame_interval=1))
    return NavsimDataset(Path(args.data_root), args.split, scene_filter=SceneFilter(frame_interval=1))


def configs(reactive: bool = True) -> dict[str, MetricsConfig]:
    out = {"v1.1": MetricsConfig(), "v2.2": MetricsConfig(version="v2.2")}
    if reactive and "traffic" in {f.name for f in dataclasses.fields(MetricsConfig)}:
        out["v2.2 reactive"] = MetricsConfig(version="v2.2", traffic="reactive")
    return out


def bench_scene(dataset: NavsimDataset, token: str, runs: int, rng: np.random.Generator, reactive: bool = True
                ) -> dict[str, tuple[float, float]]:
    """version -> (context ms, score ms) of one scene; the versions' score calls interleaved run by run, so a
    host whose speed drifts slows them alike."""
    scene = dataset.load_scene(token)
    speed = float(np.hypot(*scene.current_frame.ego.velocity_ego))
    samples = candidates(rng, speed)
    human = scene.future_trajectory(8).astype(np.float32)

    def plan(before):  # the previous frame's "plan": its own human and one arc (a planner-free stand-in)
        return {"output": before.future_trajectory(8), "human": before.future_trajectory(8).astype(np.float32)}

    previous = previous_frame_of(dataset, scene, plan)
    chosen = configs(reactive)
    context_ms = {name: median_ms(lambda config=config: build_scoring_context(scene, config), max(1, runs // 2))
                  for name, config in chosen.items()}
    calls = {}
    for name, config in chosen.items():
        context = build_scoring_context(scene, config)
        frame = previous if config.version == "v2.2" else None
        calls[name] = lambda context=context, frame=frame: score_plan(context, {"human": human}, samples,
                                                                      previous_frame=frame)
        calls[name]()  # warm-up
    times: dict[str, list[float]] = {name: [] for name in chosen}
    for _ in range(runs):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append((time.perf_counter() - start) * 1e3)
    return {name: (context_ms[name], statistics.median(times[name])) for name in chosen}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--data-root", default=None)
    parser.add_argument("--split", default="mini")
    parser.add_argument("--no-reactive", action="store_true", help="leave out the (slow) reactive traffic row")
    args = parser.parse_args()
    dataset = open_split(args)
    tokens = [t for t in dataset.tokens() if dataset.previous_token(t) is not None]
    step = max(1, len(tokens) // args.scenes)
    tokens = tokens[::step][: args.scenes]
    rng = np.random.default_rng(0)
    per_scene = [bench_scene(dataset, token, args.runs, rng, not args.no_reactive) for token in tokens]
    names = list(per_scene[0])
    print(f"{len(tokens)} scenes, {SAMPLES} samples + human per scene, {args.runs} runs each (median of medians)")
    print(f"{'version':<16}{'context ms':>12}{'score ms':>12}{'score / v1.1':>14}{'ms per row':>12}")
    base = statistics.median(s["v1.1"][1] for s in per_scene)
    for name in names:
        context = statistics.median(s[name][0] for s in per_scene)
        score = statistics.median(s[name][1] for s in per_scene)
        print(f"{name:<16}{context:>12.1f}{score:>12.1f}{score / base:>13.2f}x{score / (SAMPLES + 1):>12.2f}")


if __name__ == "__main__":
    main()
