"""Benchmark triage throughput on the batch backends, Ray's overhead, and a projection for navtest.

Reports (medians of --runs runs, each into a fresh output folder, every scene planned and scored with the
checkpoint's default plan parameters):
- scenes/s end to end (start-up, model loading and the report included) for 1 process, 2 local workers and a local
  Ray with 2 actors, and the ratio of each to 1 process;
- the per-scene cost inside a worker (plan + score, the records' own timing);
- Ray's start-up, and its overhead per item: a no-op function over --noop-items items, chunk size 1 (the worst
  case, one round trip per item) and the default chunk size, against the same on the local pool;
- a worked projection for navtest (12,146 scenes) on N machines, from the measured per-scene cost and the measured
  2-worker scaling.

    nice -n 10 .venv/bin/python benchmarks/bench_triage.py [--scenes 20] [--runs 3] [--data-root R --split S]

Data: the embedded demo world when installed (its 20 scenes), else the test suite's small split in a temp folder.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from goalflow_core.batch import LocalPool, RayBackend  # noqa: E402
from goalflow_core.batch.outcome import default_chunk_size  # noqa: E402
from goalflow_core.triage import DataSpec, PlannerSpec, TriageJob, run_triage  # noqa: E402

NAVTEST_SCENES = 12_146


@dataclass(frozen=True)
class NoOp:
    """A worker setup whose function does nothing: what is left is the backend's own cost per item."""

    def __call__(self):
        return _identity


def _identity(item: str) -> str:
    return item


def data_spec(args: argparse.Namespace, workdir: Path) -> tuple[DataSpec, str]:
    if args.data_root is not None:
        return DataSpec(args.data_root, args.split or "mini", args.maps_root), f"data root {args.data_root}"
    from goalflow_core.world.demo import DEMO_SPLIT, default_demo_root, is_complete

    root = default_demo_root()
    if is_complete(root):
        return DataSpec(root, DEMO_SPLIT, root / "maps"), f"embedded demo world ({root})"
    from tests.data_fixtures import build_small_split

    info = build_small_split(workdir / "split", num_logs=6, frames_per_log=28)
    return DataSpec(info.data_root, info.split, info.maps_root), "test small split (demo world not installed)"


def time_triage(job: TriageJob, tokens: list[str], backend, workdir: Path, run: int) -> tuple[float, list[float]]:
    out = workdir / f"{backend.name.replace(' ', '_')}_{run}"
    start = time.perf_counter()
    summary = run_triage(job, tokens, out, backend)
    wall = time.perf_counter() - start
    if summary.failed:
        raise SystemExit(f"{len(summary.failed)} scenes failed on {backend.name}: {summary.failed[0].error}")
    return wall, [r.seconds for r in summary.results.records]


def time_noop(backend, items: list[str], chunk_size: int | None) -> float:
    start = time.perf_counter()
    count = sum(1 for outcome in backend.run(NoOp(), items, chunk_size) if outcome.ok)
    assert count == len(items)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--noop-items", type=int, default=400)
    parser.add_argument("--data-root", type=Path)
    parser.add_argument("--maps-root", type=Path)
    parser.add_argument("--split")
    args = parser.parse_args()
    try:
        import ray
    except ImportError:
        raise SystemExit("bench_triage needs Ray for its Ray rows: pip install -e .[cluster]") from None

    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        data, described = data_spec(args, workdir)
        tokens = data.open().tokens()[: args.scenes]
        cores = os.cpu_count() or 1
        print(f"data: {described}; {len(tokens)} scenes; {cores} cores; load average {os.getloadavg()[0]:.1f}")
        # One torch thread per worker everywhere, so the rows differ only in how many workers run.
        job = TriageJob(data, PlannerSpec(), torch_threads=1)
        backends = {"1 process": LocalPool(1), "2 local workers": LocalPool(2),
                    "Ray local, 2 workers": RayBackend("local", workers=2)}
        walls: dict[str, list[float]] = {name: [] for name in backends}
        per_scene: dict[str, list[float]] = {name: [] for name in backends}
        for run in range(args.runs):
            for name, backend in backends.items():
                wall, seconds = time_triage(job, tokens, backend, workdir, run)
                walls[name].append(wall)
                per_scene[name] += seconds
                print(f"  run {run + 1} {name}: {wall:.1f} s", flush=True)

        start = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=100 * 1024 * 1024)
        ray_start = time.perf_counter() - start
        items = [f"i{k}" for k in range(args.noop_items)]
        overhead = {}
        for label, chunk in (("chunk 1", 1), (f"chunk {default_chunk_size(len(items), 2)}", None)):
            overhead[f"Ray, {label}"] = statistics.median(time_noop(RayBackend(workers=2), items, chunk)
                                                          for _ in range(args.runs)) / len(items)
        ray.shutdown()
        for label, chunk in (("chunk 1", 1), (f"chunk {default_chunk_size(len(items), 2)}", None)):
            overhead[f"local pool, {label}"] = statistics.median(time_noop(LocalPool(2), items, chunk)
                                                                 for _ in range(args.runs)) / len(items)

    base = statistics.median(walls["1 process"])
    print("\n| triage backend | wall (s) | scenes/s | vs 1 process | per scene in a worker (s) |")
    print("|---|---|---|---|---|")
    for name in backends:
        wall = statistics.median(walls[name])
        print(f"| {name} | {wall:.1f} | {len(tokens) / wall:.2f} | {base / wall:.2f}x | "
              f"{statistics.median(per_scene[name]):.2f} |")
    print(f"\nRay start-up (ray.init, 2 CPUs): {ray_start:.1f} s")
    print("| no-op item, 2 workers | overhead per item (ms) |\n|---|---|")
    for name, value in overhead.items():
        print(f"| {name} | {value * 1e3:.1f} |")

    cost = statistics.median(per_scene["1 process"])
    scaling = base / statistics.median(walls["2 local workers"]) / 2  # parallel efficiency of 2 workers here
    ray_extra = overhead[f"Ray, chunk {default_chunk_size(NAVTEST_SCENES, 2)}"] \
        if f"Ray, chunk {default_chunk_size(NAVTEST_SCENES, 2)}" in overhead else overhead["Ray, chunk 1"]
    print(f"\nProjection for navtest ({NAVTEST_SCENES} scenes) on Ray, from {cost:.2f} s per scene on one core "
          f"(this machine, CPU, the checkpoint's plan defaults), a measured 2-worker efficiency of {scaling:.2f} "
          f"and {ray_extra * 1e3:.1f} ms Ray overhead per scene; one actor per core, 16-core machines:")
    print("| machines | actors | hours |\n|---|---|---|")
    for machines in (1, 4, 16, 64):
        actors = machines * 16
        seconds = NAVTEST_SCENES * (cost / max(scaling, 1e-6) + ray_extra) / actors
        print(f"| {machines} | {actors} | {seconds / 3600:.2f} |")


if __name__ == "__main__":
    main()
