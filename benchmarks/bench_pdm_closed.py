"""NAVSIM's metric cache per scene: PDM-Closed (metrics.pdm_closed), the whole scoring context and one score_plan.

Usage: .venv/bin/python benchmarks/bench_pdm_closed.py [--runs 5] [--radius 200] [--no-demo]

- synthetic: the metrics test scenario (a real GPKG map written and read back, tests/metrics/scenario.py) with 50
  GT agents (40 vehicles, 5 pedestrians, 5 static objects) spread over the road;
- demo: every scene of the default demo split. The installed default demo data is used when complete; otherwise
  the same split is generated into a temp folder with tiny sensors and no rendering, as tests/metrics/
  test_demo_human.py does (the scenes, maps and annotations are identical; about a minute on 2 cores).
The map patch (radius --radius around the ego, the route of the log) is queried once per scene outside the
timing; the PDM-Closed time is `pdm_closed_reference_from_scene` alone: route correction, Dijkstra, 15 IDM
proposals, LQR simulation and scoring. On the demo split it also times `build_scoring_context` (the two map queries,
PDM-Closed and scoring its trajectory: what a scene pays once) and `score_plan` of 128 samples + 4 named
trajectories (what a recording pays per plan). Prints the median, min and max per scene, wall and process CPU time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_core.metrics.pdm_closed import pdm_closed_reference_from_scene  # noqa: E402
from goalflow_core.metrics.scoring import build_scoring_context, score_plan  # noqa: E402
from tests.metrics.scenario import Agent, load_patch, make_scene, write_map  # noqa: E402


def _time(fn, runs: int) -> tuple[float, float]:
    """Median (wall, process CPU) seconds of `runs` calls after one warm-up. CPU time is reported too because
    the machine may be shared: wall time then includes waiting for a core."""
    fn()  # warm-up (imports, caches)
    wall, cpu = [], []
    for _ in range(runs):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def synthetic(runs: int, workdir: Path) -> tuple[float, float]:
    rng = np.random.default_rng(0)
    agents = []
    for k in range(50):
        x, y = rng.uniform(-40, 120), rng.uniform(-5, 8)
        if k < 40:
            agents.append(Agent(f"veh{k}", x, y, vx=rng.uniform(0, 12) * (1 if y < 1.75 else -1)))
        elif k < 45:
            agents.append(Agent(f"ped{k}", x, y, vy=rng.uniform(-1.5, 1.5), length=0.6, width=0.6, name="pedestrian"))
        else:
            agents.append(Agent(f"cone{k}", x, y, length=0.5, width=0.5, name="traffic_cone"))
    patch = load_patch(write_map(workdir))
    scene = make_scene(agents, 8.0)
    return _time(lambda: pdm_closed_reference_from_scene(scene, patch), runs)


def _demo_dataset(workdir: Path):
    import dataclasses

    from goalflow_core.data.openscene import NavsimDataset
    from goalflow_core.data.types import CAMERA_NAMES
    from goalflow_core.world import generate
    from goalflow_core.world.demo import default_demo_config, default_demo_root, is_complete
    from goalflow_core.world.rig import LidarConfig, image_size_for_width

    config = default_demo_config()
    root = default_demo_root()
    if is_complete(root):
        return NavsimDataset(root, config.split, maps_root=root / "maps"), f"installed demo data {root}"
    tiny = dataclasses.replace(config, image_width=64, lidar=LidarConfig(beams=2, azimuth_steps=16))

    def blank(scenery, snapshot, width, lidar, rng_):
        w, h = image_size_for_width(width)
        return {name: np.zeros((h, w, 3), dtype=np.uint8) for name in CAMERA_NAMES}, np.zeros((1, 6),
                                                                                                   np.float32)

    original = generate.render_frame
    generate.render_frame = blank  # forked workers inherit it; restored below
    try:
        generate.generate_dataset(workdir / "demo", tiny)
    finally:
        generate.render_frame = original
    return (NavsimDataset(workdir / "demo", tiny.split, maps_root=workdir / "demo" / "maps"),
            "default demo split generated with tiny sensors (no rendering)")


def _plan_like(scene, rng: np.random.Generator) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """128 samples scattered around the human trajectory and the 4 named rows a recording scores."""
    human = scene.future_trajectory(8).astype(np.float32)
    drift = rng.normal(0.0, 0.3, (128, 8, 3)).cumsum(axis=1) * np.array([1.0, 1.0, 0.02])
    samples = (human[None] + drift).astype(np.float32)
    return {"output": samples[0], "chosen": samples[1], "shadow": samples[2], "human": human}, samples


def demo(runs: int, radius: float, workdir: Path) -> tuple[dict[str, list[tuple[float, float]]], str, int]:
    """Per scene: PDM-Closed alone, the whole scoring context (map queries + PDM-Closed + scoring the reference),
    and `score_plan` of 128 samples + 4 named trajectories."""
    dataset, source = _demo_dataset(workdir)
    times: dict[str, list[tuple[float, float]]] = {"pdm_closed": [], "scoring_context": [], "score_plan": []}
    failures = 0
    rng = np.random.default_rng(0)
    for token in dataset.tokens():
        scene = dataset.load_scene(token)
        frame = scene.current_frame
        patch = scene.map.query(frame.ego.pose_global, radius, frame.roadblock_ids)
        try:
            times["pdm_closed"].append(
                _time(lambda scene=scene, patch=patch: pdm_closed_reference_from_scene(scene, patch), runs))
            times["scoring_context"].append(_time(lambda scene=scene: build_scoring_context(scene), runs))
            context = build_scoring_context(scene)
            named, samples = _plan_like(scene, rng)
            times["score_plan"].append(
                _time(lambda c=context, n=named, s=samples: score_plan(c, n, s), runs))
        except Exception as err:  # noqa: BLE001 - report and go on: the benchmark measures the scenes that run
            failures += 1
            print(f"  {token}: {type(err).__name__}: {err}")
    return times, source, failures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--radius", type=float, default=200.0, help="map patch radius for PDM-Closed, metres")
    parser.add_argument("--no-demo", action="store_true", help="only the synthetic scene")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        wall, cpu = synthetic(args.runs, work)
        print(f"synthetic scene (50 agents): median {wall * 1e3:.1f} ms wall, {cpu * 1e3:.1f} ms CPU")
        if not args.no_demo:
            times, source, failures = demo(args.runs, args.radius, work)
            print(f"demo split ({source}): {len(times['pdm_closed'])} scenes, {failures} failed; per scene:")
            labels = {"pdm_closed": "PDM-Closed", "scoring_context": "build_scoring_context",
                      "score_plan": "score_plan 128 + 4"}
            for name, per_scene in times.items():
                if per_scene:
                    ms = np.array(per_scene) * 1e3  # (scenes, 2) wall, CPU
                    print(f"  {labels[name]:22s} median {np.median(ms[:, 0]):6.1f} ms wall (min "
                          f"{ms[:, 0].min():.1f}, max {ms[:, 0].max():.1f}), median {np.median(ms[:, 1]):.1f} ms CPU")


if __name__ == "__main__":
    main()
