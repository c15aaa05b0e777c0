"""Benchmark the procedural world: simulation per log, rendering and ray casting per frame, bytes per frame, and
the time to generate the default demo set.

    .venv/bin/python benchmarks/bench_world.py            # per-frame figures + one default log (about a minute)
    .venv/bin/python benchmarks/bench_world.py --full     # + the whole default demo set (2 workers)

Figures are CPU seconds (medians over `--repeats` runs) because shared CPUs skew wall times; the load is printed.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from goalflow_core.data.writer import encode_jpeg
from goalflow_core.world.demo import default_demo_config
from goalflow_core.world.generate import (
    GenerationConfig,
    generate_dataset,
    plan_dataset,
    setup_scenario,
    simulate,
)
from goalflow_core.world.lidar import cast_lidar
from goalflow_core.world.render import render_camera
from goalflow_core.world.rig import LidarConfig, camera_rig, image_size_for_width
from goalflow_core.world.scene import StaticScenery, frame_geometry


def median_time(fn, repeats: int) -> float:  # noqa: ANN001
    """Median CPU seconds of `fn` (process time: robust to other jobs on a shared machine); wall in CPU_WALL."""
    cpu, wall = [], []
    for _ in range(repeats):
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        fn()
        cpu.append(time.process_time() - start_cpu)
        wall.append(time.perf_counter() - start_wall)
    CPU_WALL.append(statistics.median(wall))
    return statistics.median(cpu)


CPU_WALL: list[float] = []


def cpu_seconds_with_children() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def folder_bytes(root: Path, pattern: str) -> int:
    return sum(p.stat().st_size for p in root.rglob(pattern) if p.is_file())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--full", action="store_true", help="also time the whole default demo set")
    args = parser.parse_args()
    print(f"cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")

    config = default_demo_config()
    _, logs = plan_dataset(config)
    spec = logs[0]  # 4-way junction, the busiest layout
    layout = spec.layout.build()
    sim_s = median_time(lambda: simulate(setup_scenario(layout, spec), config.frames_per_log), args.repeats)
    print(f"simulation ({config.frames_per_log} frames, 10 Hz, 4-way junction): CPU {sim_s:.2f} s per log")

    snapshots = simulate(setup_scenario(layout, spec), 12)
    scenery = StaticScenery.of(layout)
    snap = snapshots[10]
    geom_s = median_time(lambda: frame_geometry(scenery, snap.agents, snap.ego_pose), args.repeats)
    geometry = frame_geometry(scenery, snap.agents, snap.ego_pose)
    print(f"frame geometry (ego-frame prisms/polygons): CPU {1000 * geom_s:.1f} ms per frame")
    for width in (640, 960, 1920):
        rig = camera_rig(width)
        w, h = image_size_for_width(width)
        images: dict = {}

        def render_all(rig=rig, w=w, h=h, images=images) -> None:  # noqa: ANN001
            for name, calib in rig.items():
                images[name] = render_camera(geometry, calib, w, h)

        render_s = median_time(render_all, args.repeats)
        jpeg_s = median_time(lambda images=images: [encode_jpeg(im, config.jpeg_quality) for im in images.values()],
                             args.repeats)
        jpeg_bytes = sum(len(encode_jpeg(im, config.jpeg_quality)) for im in images.values())
        print(f"cameras {w}x{h}: CPU render 8 = {1000 * render_s:.0f} ms, JPEG encode 8 = {1000 * jpeg_s:.0f} ms, "
              f"{jpeg_bytes / 1e3:.0f} kB per frame")
    for lidar in (config.lidar, LidarConfig(beams=64, azimuth_steps=1024)):
        rng = np.random.default_rng(0)
        lidar_s = median_time(lambda lidar=lidar, rng=rng: cast_lidar(geometry, lidar, rng), args.repeats)
        n = len(cast_lidar(geometry, lidar, rng))
        print(f"LiDAR {lidar.beams}x{lidar.azimuth_steps}: CPU {1000 * lidar_s:.0f} ms per sweep, {n} points "
              f"({n * 24 / 1e3:.0f} kB PCD)")

    with tempfile.TemporaryDirectory() as tmp:
        one = GenerationConfig(**{**config.__dict__, "n_logs": 1, "workers": 1})
        start, start_cpu = time.perf_counter(), cpu_seconds_with_children()
        generate_dataset(Path(tmp), one)
        total, total_cpu = time.perf_counter() - start, cpu_seconds_with_children() - start_cpu
        root = Path(tmp)
        frames = one.frames_per_log
        print(f"one default log ({frames} frames at {one.image_width} px, incl. map): CPU {total_cpu:.1f} s "
              f"({total_cpu / frames:.2f} s per frame), wall {total:.1f} s")
        print(f"size per frame: JPEG {folder_bytes(root, '*.jpg') / frames / 1e3:.0f} kB, "
              f"PCD {folder_bytes(root, '*.pcd') / frames / 1e3:.0f} kB, "
              f"pickle {folder_bytes(root, '*.pkl') / frames / 1e3:.1f} kB; "
              f"map {folder_bytes(root, '*.gpkg') / 1e6:.2f} MB")
    if args.full:
        with tempfile.TemporaryDirectory() as tmp:
            start, start_cpu = time.perf_counter(), cpu_seconds_with_children()
            generate_dataset(Path(tmp), config)
            total, total_cpu = time.perf_counter() - start, cpu_seconds_with_children() - start_cpu
            size = folder_bytes(Path(tmp), "*")
            workers = config.workers or min(2, os.cpu_count() or 1)
            print(f"default demo set ({config.n_logs} logs x {config.frames_per_log} frames, {config.image_width} px, "
                  f"{workers} workers): wall {total:.1f} s, CPU {total_cpu:.1f} s "
                  f"(= {total_cpu / workers:.0f} s on {workers} idle cores), {size / 1e6:.0f} MB")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
