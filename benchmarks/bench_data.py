"""Time the data layer on a generated real-format split: token index cold / warm, scene + sensors, map query.

Writes, into a temp folder, a split of --logs logs (tiny sensors) through goalflow_core.data.writer, plus a one-log
split with NAVSIM-size sensors (8 x 1920x1080 JPEGs, --points LiDAR points) for the sensor timing. Reports medians of
--runs runs. Usage (from the repo root):

    .venv/bin/python benchmarks/bench_data.py [--logs 50] [--frames 40] [--runs 5] [--points 100000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.data_fixtures

from goalflow_core.data.index import build_split_index  # noqa: E402
from goalflow_core.data.nuplan_map import MapRepository  # noqa: E402
from goalflow_core.data.openscene import NavsimDataset  # noqa: E402
from goalflow_core.data.scene_filter import SceneFilter  # noqa: E402
from tests.data_fixtures import build_small_split  # noqa: E402


def median_seconds(fn: Callable[[], object], runs: int) -> float:
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=50)
    parser.add_argument("--frames", type=int, default=40, help="frames per log (2 Hz)")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--points", type=int, default=100_000, help="LiDAR points of the full-size log")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_data_") as tmp:
        tmp_path = Path(tmp)
        t0 = time.perf_counter()
        many = build_small_split(tmp_path / "many", num_logs=args.logs, frames_per_log=args.frames,
                                 image_size=(64, 36), num_points=500)
        t_write_many = time.perf_counter() - t0
        t0 = time.perf_counter()
        full = build_small_split(tmp_path / "full", num_logs=1, frames_per_log=14, image_size=(1920, 1080),
                                 num_points=args.points)
        t_write_full = time.perf_counter() - t0

        log_dir = many.data_root / "navsim_logs" / many.split
        cache = tmp_path / "index.json"
        frames = args.logs * args.frames

        def cold() -> None:
            cache.unlink(missing_ok=True)
            index = build_split_index(log_dir, cache)
            assert len(index.stats.unpickled) == args.logs

        def warm() -> None:
            index = build_split_index(log_dir, cache)
            assert not index.stats.unpickled

        t_cold = median_seconds(cold, args.runs)
        build_split_index(log_dir, cache)
        t_warm = median_seconds(warm, args.runs)
        t_dataset_warm = median_seconds(
            lambda: NavsimDataset(many.data_root, many.split, scene_filter=SceneFilter(frame_interval=1),
                                  index_cache_path=cache), args.runs)
        overlapping = NavsimDataset(many.data_root, many.split, scene_filter=SceneFilter(frame_interval=1),
                                    index_cache_path=cache)

        dataset = NavsimDataset(full.data_root, full.split, full.maps_root, index_cache_path=tmp_path / "full.json")
        token = dataset.tokens()[0]

        def scene_frames_only() -> None:
            dataset._log_cache.clear()  # measure the log unpickle too
            dataset.load_scene(token, with_map=False)

        def scene_all_sensors() -> None:
            dataset._log_cache.clear()
            frame = dataset.load_scene(token, with_map=False).current_frame
            images = [cam.load_image() for cam in frame.cameras.values()]
            points = frame.lidar.load()
            assert len(images) == 8 and images[0].shape == (1080, 1920, 3) and points.shape == (args.points, 6)

        t_scene = median_seconds(scene_frames_only, args.runs)
        t_sensors = median_seconds(scene_all_sensors, args.runs)

        def map_first_load() -> None:
            MapRepository(full.maps_root).get("us-nv-las-vegas-strip").query(
                dataset.load_scene(token, with_map=False).current_frame.ego.pose_global)

        city = MapRepository(full.maps_root).get("us-nv-las-vegas-strip")
        pose = dataset.load_scene(token, with_map=False).current_frame.ego.pose_global
        city.query(pose)
        t_map_first = median_seconds(map_first_load, args.runs)
        t_query = median_seconds(lambda: city.query(pose, 64.0), args.runs)

    print(f"generated split: {args.logs} logs x {args.frames} frames ({frames} frames) in {t_write_many:.1f} s; "
          f"full-size log (8 x 1920x1080 JPEG, {args.points} points x 14 frames) in {t_write_full:.1f} s")
    print(f"median of {args.runs} runs:")
    print(f"  {f'token index, cold (unpickle {args.logs} logs):':43} {t_cold * 1e3:8.1f} ms")
    print(f"  token index, warm (JSON cache):             {t_warm * 1e3:8.1f} ms")
    print(f"  NavsimDataset open, warm, frame_interval=1: {t_dataset_warm * 1e3:8.1f} ms "
          f"({len(overlapping)} scenes)")
    print(f"  load_scene, frames only (incl. unpickle):   {t_scene * 1e3:8.1f} ms")
    print(f"  load_scene + 8 images decoded + LiDAR:      {t_sensors * 1e3:8.1f} ms")
    print(f"  map: open city + first query (fixture map): {t_map_first * 1e3:8.1f} ms")
    print(f"  map: query radius 64 m (warm):              {t_query * 1e3:8.1f} ms")


if __name__ == "__main__":
    main()
