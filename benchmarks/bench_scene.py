"""Benchmark `goalflow-viz scene TOKEN --save` and `goalflow-viz record`.

Reports, for one scene:
- wall time of the whole command from process start (imports, model build, index, encode, plan, metrics, logging,
  file write), median of --runs runs in fresh processes;
- time per stage (read back from the recording's own summary);
- the `.rrd` size against the scene's sensor bytes (`goalflow_viz.recording.rrd_size`: the current frame's camera
  image files the recording shows and its LiDAR file), where the bytes go (data, blueprint, footer) and the
  largest entities;
and `goalflow-viz record` over --record-scenes scenes: seconds per scene in steady state (process start-up and each
worker's first scene left out: the window from the k-th to the last recording written, k = workers, by the files'
modification times) for 1 process and 2 workers (each scene on the thread rule's count, as `record` runs), interleaved
--record-repeats times; the 2-worker throughput against the 1-process run of the same repeat; each run's per-scene
model floor (encode + plan + scoring context + metrics, from the recordings' own summaries) and the
`.rrd` / sensor-bytes ratio of every recorded scene. The load average is printed beside every figure: on a shared
host the wall times are inflated, CPU times and same-run ratios less so.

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
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

GOALFLOW_VIZ = [sys.executable, "-m", "goalflow_viz"]


def data_source(args: argparse.Namespace, workdir: Path) -> tuple[list[str], str, object]:
    """CLI flags selecting the data, a description, and the same selection as a `DataSpec` (for sensor bytes)."""
    from goalflow_viz.data_source import DataSpec

    if args.data_root is not None:
        flags = ["--data-root", str(args.data_root)] + (["--split", args.split] if args.split else [])
        return flags, f"data root {args.data_root}", DataSpec(args.data_root, split=args.split)
    try:
        from goalflow_core.world.demo import ensure_default_demo_data  # noqa: F401

        return [], "embedded demo world (default data)", DataSpec()
    except ImportError:
        from tests.data_fixtures import build_small_split

        info = build_small_split(workdir / "split", num_logs=4, image_size=(1920, 1080), num_points=20000)
        return (["--data-root", str(info.data_root), "--maps-root", str(info.maps_root), "--split", info.split],
                "test small split (demo world not installed yet): 1920x1080 JPEGs, 20k LiDAR points",
                DataSpec(info.data_root, info.maps_root, info.split))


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


def run_timed(command: list[str], env: Mapping[str, str] | None = None
              ) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall s, CPU s of the child and its workers, result). CPU time is robust to other load on the machine."""
    cpu0, start = children_cpu_s(), time.perf_counter()
    result = subprocess.run(command, check=True, capture_output=True, text=True,
                            env=None if env is None else {**os.environ, **env})
    return time.perf_counter() - start, children_cpu_s() - cpu0, result


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f} (5 min {five:.1f})"


def size_ratio(path: Path, dataset: object) -> tuple[int, int]:
    """(.rrd bytes, the scene's sensor bytes) of one recording of `dataset` (an open NavsimDataset)."""
    from goalflow_viz.recording.rrd_size import recorded_sensors, scene_sensor_bytes
    from tests.viz.scene_fixture import Recording

    token = Recording(path).properties()["token"]
    cameras, lidar = recorded_sensors(path)
    return path.stat().st_size, scene_sensor_bytes(dataset.load_scene(token), cameras, lidar)


@dataclass(frozen=True)
class RecordRun:
    """One `goalflow-viz record` run: what it cost, in steady state and in all.

    Attributes:
        label: how the table names it.
        scenes: scenes recorded; workers: worker processes (1: this process).
        wall_s / cpu_s: the whole command, process start included (CPU: the command and its workers).
        steady_s_per_scene: seconds per scene from the `workers`-th recording written to the last (start-up and
            each worker's first scene left out), by the files' modification times.
        floor_ms: median per scene of encode + plan + scoring context + metrics (the recordings' own timings).
        ratios: each recording's .rrd bytes / its scene's sensor bytes.
        load_before / load_after: the load average around the run.
    """

    label: str
    scenes: int
    workers: int
    wall_s: float
    cpu_s: float
    steady_s_per_scene: float
    floor_ms: float
    ratios: list[float]
    load_before: str
    load_after: str


FLOOR_STAGES = ("encode", "plan", "scoring_context", "metrics")


@contextmanager
def cpu_ms(totals: dict[str, float], stage: str, count: bool) -> Iterator[None]:
    """Add the block's CPU milliseconds (the whole process: Rerun encodes on threads of its own) to `stage`."""
    start = time.process_time()
    yield
    if count:
        totals[stage] += (time.process_time() - start) * 1e3


def stage_cpu_ms(spec: object, tokens: list[str], plan_changes: Mapping[str, object]) -> dict[str, float]:
    """CPU milliseconds per scene of each stage of recording `tokens[1:]` in this process, as `record` runs them
    (each scene on the thread rule's count, `ThreadPolicy`; `tokens[0]` warms up): steadier than wall time on a busy
    host."""
    from goalflow_core.compute.thread_policy import ThreadPolicy
    from goalflow_viz.data_source import open_dataset
    from goalflow_viz.model_source import ModelSpec, load_planner
    from goalflow_viz.planned_scene import PlannedScene, open_loaded_scene
    from goalflow_viz.recording.batch import batch_replan
    from goalflow_viz.recording.log_replan import log_replan
    from goalflow_viz.recording.sinks import memory_recording, write_recording_bytes

    opened, model = open_dataset(spec), load_planner(ModelSpec())
    totals: dict[str, float] = defaultdict(float)
    threads = ThreadPolicy()
    with tempfile.TemporaryDirectory() as out:
        for k, token in enumerate(tokens):
            count = k > 0
            threads.apply()
            with cpu_ms(totals, "load scene", count):
                session = open_loaded_scene(opened, token, model)
            with cpu_ms(totals, "sensors", count):
                session.sensors  # noqa: B018 - read and cached here
            with cpu_ms(totals, "encode", count):
                session.encoding  # noqa: B018 - computed and cached here
            params = session.default_params(**plan_changes)
            with cpu_ms(totals, "plan", count):
                result = session.plan(params)
            with cpu_ms(totals, "scoring context", count):
                session.scoring_context  # noqa: B018 - built and cached here
            with cpu_ms(totals, "metrics", count):
                scores = session.score(result)
            replan = batch_replan(PlannedScene(session, result, scores))
            with cpu_ms(totals, "logging + .rrd encoding", count), memory_recording() as (rec, data):
                log_replan(rec, replan)  # the stream is encoded as the block ends
            with cpu_ms(totals, ".rrd write", count):
                write_recording_bytes(Path(out) / f"{token}.rrd", data[0])
    return {stage: ms / (len(tokens) - 1) for stage, ms in totals.items()}


def record_run(label: str, tokens: list[str], flags: list[str], out_dir: Path, workers: int, dataset: object,
               env: Mapping[str, str] | None = None) -> RecordRun:
    """One `record` run of `tokens` into `out_dir` (see `RecordRun`)."""
    from tests.viz.scene_fixture import Recording

    before = load()
    wall, cpu, _ = run_timed([*GOALFLOW_VIZ, "record", *tokens, *flags, "--out", str(out_dir), "--workers",
                              str(workers)], env)
    after = load()
    files = sorted(out_dir.glob("*.rrd"), key=lambda p: p.stat().st_mtime_ns)
    done = [p.stat().st_mtime_ns / 1e9 for p in files]
    k = min(workers, len(done) - 1)
    steady = (done[-1] - done[k - 1]) / (len(done) - k) if len(done) > k else float("nan")
    floors = []
    for path in files:
        stages = stage_timings(Recording(path).last("/summary", "TextDocument:text")[0])
        floors.append(sum(stages.get(stage, 0.0) for stage in FLOOR_STAGES))
    ratios = [a / b for a, b in (size_ratio(p, dataset) for p in files)]
    return RecordRun(label, len(files), workers, wall, cpu, steady, statistics.median(floors), ratios, before,
                     after)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path)
    parser.add_argument("--split")
    parser.add_argument("--token")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--record-scenes", type=int, default=10)
    parser.add_argument("--record-repeats", type=int, default=2)
    parser.add_argument("--stage-scenes", type=int, default=8)
    args = parser.parse_args()

    from goalflow_viz.data_source import open_dataset
    from goalflow_viz.recording.rrd_size import rrd_parts
    from tests.viz.scene_fixture import Recording

    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        flags, description, spec = data_source(args, workdir)
        dataset = open_dataset(spec).dataset
        token = [args.token] if args.token else []
        print(f"data: {description}")
        print(f"machine: {os.cpu_count()} CPUs, {load()} at start")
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
              f"max {max(walls):.2f}); CPU time median {statistics.median(cpus):.2f} s; {load()}")
        print("| stage | median ms |\n|---|---|")
        for stage in stages_per_run[0]:
            print(f"| {stage} | {statistics.median(s.get(stage, float('nan')) for s in stages_per_run):.1f} |")
        size, sensors = size_ratio(out, dataset)
        parts = rrd_parts(out.read_bytes())
        print(f"\n.rrd size: {size / 1e3:.1f} kB; the scene's sensor bytes (its current frame's camera image files "
              f"the recording shows + its LiDAR file): {sensors / 1e3:.1f} kB; ratio {size / sensors:.2f}x")
        print(f"  where the bytes go: recording chunks {parts.recording / 1e3:.1f} kB, blueprint chunks "
              f"{parts.blueprint / 1e3:.1f} kB, footer (Rerun's manifests) {parts.footer / 1e3:.1f} kB, other "
              f"{parts.other / 1e3:.1f} kB; without the footer the ratio would be "
              f"{(size - parts.footer) / sensors:.2f}x")
        print("largest entities (uncompressed arrow bytes):")
        for entity, nbytes in sorted(entity_sizes(out).items(), key=lambda kv: -kv[1])[:8]:
            print(f"  {entity}: {nbytes / 1e6:.3f} MB")

        listing = subprocess.run([*GOALFLOW_VIZ, "list", *flags], check=True, capture_output=True, text=True)
        tokens = re.findall(r"^([0-9a-f]{16})\s", listing.stdout, re.M)[: args.record_scenes]
        before = load()
        stages = stage_cpu_ms(spec, tokens[: args.stage_scenes + 1], {"keep_denoise_steps": True})
        print(f"\nCPU ms per scene of each stage, this process as `record` runs it (the thread rule's count "
              f"per scene, BLAS on 1 thread), {args.stage_scenes} scenes after one warm-up; {before} / {load()}")
        print("| " + " | ".join(stages) + " | total |\n|" + "---|" * (len(stages) + 1))
        print("| " + " | ".join(f"{ms:.1f}" for ms in stages.values()) + f" | {sum(stages.values()):.1f} |")
        floor = sum(stages[stage] for stage in ("encode", "plan", "scoring context", "metrics"))
        print(f"model + metrics floor {floor:.0f} ms CPU; the recording (logging, .rrd encoding and write) "
              f"{stages['logging + .rrd encoding'] + stages['.rrd write']:.0f} ms")

        runs = []
        for repeat in range(args.record_repeats):  # interleaved, so that both see the same host
            for workers in (1, 2):
                label = "1 process" if workers == 1 else f"{workers} workers"
                runs.append(record_run(f"{label} (#{repeat + 1})", tokens, flags, workdir / f"rec{workers}-{repeat}",
                                       workers, dataset))
        print(f"\n`goalflow-viz record` of {len(tokens)} scenes, each scene on the thread rule's count (steady "
              "state: from the k-th recording written to the last, k = workers; floor: encode + plan + scoring "
              "context + metrics per scene, median, from the recordings' own timings)")
        print("| run | wall s (start-up incl.) | CPU s | steady s/scene | scenes/s | floor ms | "
              "steady / floor | .rrd / sensor bytes (median, max) | load before / after |")
        print("|---|---|---|---|---|---|---|---|---|")
        for run in runs:
            print(f"| {run.label} | {run.wall_s:.1f} | {run.cpu_s:.1f} | {run.steady_s_per_scene:.3f} | "
                  f"{1 / run.steady_s_per_scene:.2f} | {run.floor_ms:.0f} | "
                  f"{run.steady_s_per_scene * 1e3 / run.floor_ms:.2f} | {statistics.median(run.ratios):.2f}x, "
                  f"{max(run.ratios):.2f}x | {run.load_before} / {run.load_after} |")
        one = statistics.median(r.steady_s_per_scene for r in runs if r.workers == 1)
        two = statistics.median(r.steady_s_per_scene for r in runs if r.workers == 2)
        pairs = [a.steady_s_per_scene / b.steady_s_per_scene for a, b in zip(runs[::2], runs[1::2], strict=True)]
        print(f"median steady s/scene: 1 process {one:.3f}, 2 workers {two:.3f}; 2-worker throughput against 1 "
              f"process in the same repeat: {', '.join(f'{p:.2f}x' for p in pairs)} (ideal on 2 quiet cores: 2x); "
              f"{load()}")


if __name__ == "__main__":
    main()
