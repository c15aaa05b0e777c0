"""Benchmark `goalflow-viz scene TOKEN --save` and `goalflow-viz record`.

Reports, for one scene:
- wall time of the whole command from process start (imports, model build, index, encode, plan, metrics, logging,
  file write), median of --runs runs in fresh processes;
- time per stage (read back from the recording's own summary);
- the `.rrd` size and its largest entities;
and `record` throughput (scenes per second) with 1 and 2 worker processes.

    .venv/bin/python benchmarks/bench_scene.py                      # embedded demo world (or the test split)
    .venv/bin/python benchmarks/bench_scene.py --data-root R --split S --token T

Without a data root and without the demo world installed, it writes the test suite's small split (3 logs,
tests/data_fixtures.py, 1920x1080 JPEGs and 20k LiDAR points per frame) to a temp folder and says so.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

GOALFLOW_VIZ = [sys.executable, "-m", "goalflow_viz"]


def data_source(args: argparse.Namespace, workdir: Path) -> tuple[list[str], str]:
    """CLI flags selecting the data, and a description."""
    if args.data_root is not None:
        flags = ["--data-root", str(args.data_root)] + (["--split", args.split] if args.split else [])
        return flags, f"data root {args.data_root}"
    try:
        from goalflow_core.world.demo import ensure_default_demo_data  # noqa: F401

        return [], "embedded demo world (default data)"
    except ImportError:
        from tests.data_fixtures import build_small_split

        info = build_small_split(workdir / "split", num_logs=4, image_size=(1920, 1080), num_points=20000)
        return (["--data-root", str(info.data_root), "--maps-root", str(info.maps_root), "--split", info.split],
                "test small split (demo world not installed yet): 1920x1080 JPEGs, 20k LiDAR points")


def stage_timings(summary: str) -> dict[str, float]:
    """The `| stage | ms |` rows of a recording's summary."""
    section = summary.split("## Timings (ms)", 1)[-1]
    return {m.group(1): float(m.group(2)) for m in re.finditer(r"^\| ([\w/]+) \| ([\d.]+) \|$", section, re.M)}


def entity_sizes(path: Path) -> dict[str, int]:
    from rerun.chunk import RrdReader

    sizes: dict[str, int] = defaultdict(int)
    for chunk in RrdReader(str(path)).store().stream().to_chunks():
        sizes[chunk.entity_path] += chunk.to_record_batch().nbytes
    return dict(sizes)


def children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_timed(command: list[str]) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall s, CPU s of the child and its workers, result). CPU time is robust to other load on the machine."""
    cpu0, start = children_cpu_s(), time.perf_counter()
    result = subprocess.run(command, check=True, capture_output=True, text=True)
    return time.perf_counter() - start, children_cpu_s() - cpu0, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path)
    parser.add_argument("--split")
    parser.add_argument("--token")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--record-scenes", type=int, default=4)
    args = parser.parse_args()

    from tests.viz.scene_fixture import Recording

    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        flags, description = data_source(args, workdir)
        token = [args.token] if args.token else []
        print(f"data: {description}")
        print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
        walls, cpus, stages_per_run = [], [], []
        out = workdir / "scene.rrd"
        command = [*GOALFLOW_VIZ, "scene", *token, *flags, "--save", str(out)]
        for _ in range(args.runs):
            wall, cpu, _ = run_timed(command)
            walls.append(wall)
            cpus.append(cpu)
            stages_per_run.append(stage_timings(Recording(out).last("/summary", "TextDocument:text")[0]))
        print(f"\n`goalflow-viz scene {' '.join(token) or '<first token>'} --save`: wall from process start "
              f"median {statistics.median(walls):.2f} s over {args.runs} runs (min {min(walls):.2f}, "
              f"max {max(walls):.2f}); CPU time median {statistics.median(cpus):.2f} s")
        print("| stage | median ms |\n|---|---|")
        for stage in stages_per_run[0]:
            print(f"| {stage} | {statistics.median(s.get(stage, float('nan')) for s in stages_per_run):.1f} |")
        size = out.stat().st_size
        print(f"\n.rrd size: {size / 1e6:.2f} MB; largest entities (uncompressed arrow bytes):")
        for entity, nbytes in sorted(entity_sizes(out).items(), key=lambda kv: -kv[1])[:8]:
            print(f"  {entity}: {nbytes / 1e6:.2f} MB")

        for workers in (1, 2):
            out_dir = workdir / f"rec{workers}"
            listing = subprocess.run([*GOALFLOW_VIZ, "list", *flags], check=True, capture_output=True, text=True)
            tokens = re.findall(r"^([0-9a-f]{16})\s", listing.stdout, re.M)[: args.record_scenes]
            seconds, cpu, _ = run_timed([*GOALFLOW_VIZ, "record", *tokens, *flags, "--out", str(out_dir),
                                         "--workers", str(workers)])
            print(f"\n`goalflow-viz record` {len(tokens)} scenes, --workers {workers}: {seconds:.1f} s wall "
                  f"(process start included) = {len(tokens) / seconds:.2f} scenes/s; CPU {cpu:.1f} s "
                  f"({cpu / len(tokens):.1f} s per scene); load average now {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
