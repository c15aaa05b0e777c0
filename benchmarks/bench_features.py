"""Time `build_model_inputs` (and its stages) on a NAVSIM-resolution scene and on a demo-resolution scene.

Writes real-format inputs into a temp folder (three textured JPEGs, a binary PCD), then reports the median of
several runs. Usage:

    .venv/bin/python benchmarks/bench_features.py [--runs 15] [--points 100000]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from goalflow_core.data.pcd import write_binary_pcd
from goalflow_core.data.types import (
    CAMERA_NAMES,
    Annotations,
    Camera,
    EgoState,
    Frame,
    Lidar,
    Scene,
    SceneMetadata,
)
from goalflow_core.model.features import (
    FeatureConfig,
    build_model_inputs,
    lidar_histogram,
    load_strip_images,
    stitch_camera_strip,
)


def _textured_jpeg(path: Path, width: int, height: int, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, size=(height // 8 + 1, width // 8 + 1, 3), dtype=np.uint8)
    image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_LINEAR)
    cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 90])
    return path


def _scene(folder: Path, width: int, height: int, num_points: int) -> Scene:
    cameras = {}
    for i, name in enumerate(CAMERA_NAMES):
        strip_camera = name in ("CAM_L0", "CAM_F0", "CAM_R0")
        path = _textured_jpeg(folder / f"{name}.jpg", width, height, i) if strip_camera else None
        cameras[name] = Camera(name, path, np.eye(3), np.eye(3), np.zeros(3), np.zeros(5))
    rng = np.random.default_rng(0)
    points = np.zeros((num_points, 6), dtype=np.float32)
    points[:, :2] = rng.uniform(-60, 60, size=(num_points, 2))
    points[:, 2] = rng.uniform(-1, 5, size=num_points)
    pcd = write_binary_pcd(folder / "sweep.pcd", points)
    ego = EgoState(np.zeros(3), np.array([5.0, 0.0]), np.zeros(2), np.array([0, 1, 0, 0]))
    frame = Frame("0" * 16, 0, ego, [], [], Annotations.empty(), cameras, Lidar(pcd, np.eye(4)))
    metadata = SceneMetadata("0" * 16, "bench", "s", "us-nv-las-vegas-strip", "bench", 1, 0)
    return Scene(metadata, [frame])


def _median_ms(fn: Callable[[], object], runs: int) -> float:
    fn()  # warm-up (imports, allocator)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--points", type=int, default=100_000, help="LiDAR points per sweep")
    args = parser.parse_args()
    cases = [
        ("1920x1080 official (512x2048)", 1920, 1080, FeatureConfig.official()),
        ("1920x1080 demo cfg (128x512)", 1920, 1080, FeatureConfig.demo()),
        ("320x180 demo cfg (128x512)", 320, 180, FeatureConfig.demo()),
    ]
    print(f"median of {args.runs} runs, {args.points} LiDAR points, {cv2.getNumThreads()} cv2 threads")
    print(f"{'case':34s} {'total':>9s} {'jpeg':>9s} {'stitch':>9s} {'pcd':>9s} {'hist':>9s}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, width, height, cfg in cases:
            folder = Path(tmp) / f"case{len(list(Path(tmp).iterdir()))}"
            folder.mkdir()
            scene = _scene(folder, width, height, args.points)
            images = load_strip_images(scene)
            points = scene.current_frame.lidar.load()
            total = _median_ms(lambda scene=scene, cfg=cfg: build_model_inputs(scene, cfg), args.runs)
            jpeg = _median_ms(lambda scene=scene: load_strip_images(scene), args.runs)
            stitch = _median_ms(lambda images=images, cfg=cfg: stitch_camera_strip(*images, cfg), args.runs)
            pcd = _median_ms(lambda scene=scene: scene.current_frame.lidar.load(), args.runs)
            hist = _median_ms(lambda points=points, cfg=cfg: lidar_histogram(points, cfg), args.runs)
            print(f"{label:34s} {total:7.1f}ms {jpeg:7.1f}ms {stitch:7.1f}ms {pcd:7.1f}ms {hist:7.1f}ms")


if __name__ == "__main__":
    main()
