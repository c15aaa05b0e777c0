"""Slider-to-logged latency of an interactive re-plan on the demo config (128 samples, T = 5, shadow on).

A real `InteractiveSession`: a Viser server on a free port, the demo planner (`model_source.load_planner()`: the
shipped demo checkpoint, else random demo weights, which cost the same), a Rerun recording streaming to a gRPC
server sink, and the scene's metrics. Each run moves one slider to a new value (the callback runs as a browser's
would, then the worker plans) and waits for the page update. Three sliders, three costs (`--sliders`):
- sigma: new start noise, so both flows run (also steps, samples, seed, alpha): the worst case;
- goal: the goal override moves, so the conditioned flow runs and the goal-free shadow flow is reused;
- lambda: the trajectory scorer's lambda, so both flows are reused (also the shadow threshold and toggle).
Figures per stage: queue (slider -> worker), plan (the planner call; its own flow / shadow flow / selection timings
beside it), metrics, Rerun logging, Viser update, and total (slider -> page updated; the Rerun log is complete before
the Viser update starts). When the plan is shown in two stages (a progressive re-plan: the planner estimates more than
150 ms), provisional_shown is slider -> the provisional plan of the first K samples on the page, and the other stages
are those of the final plan (plan counts from the end of the provisional stage). `cpu` is the process CPU time of
one re-plan over all threads (torch's included): on a
shared, loaded machine wall times grow with the other jobs, CPU time much less; on an idle 2-core machine the wall
time is at least cpu / 2.

    .venv/bin/python benchmarks/bench_replan.py --runs 40                 # demo world (or --data-root DIR)
    .venv/bin/python benchmarks/bench_replan.py --runs 40 --no-metrics    # without the PDM metrics stage
    .venv/bin/python benchmarks/bench_replan.py --via-websocket           # slider moves sent as a browser does
    .venv/bin/python benchmarks/bench_replan.py --samples 16              # how the plan stage scales
    .venv/bin/python benchmarks/bench_replan.py --sliders sigma           # only the full re-plan
    .venv/bin/python benchmarks/bench_replan.py --provisional-samples 0   # never two stages (the plain plan)
    .venv/bin/python benchmarks/bench_replan.py --main-thread-team        # load with 2 threads (see torch_threads.py)
    .venv/bin/python benchmarks/bench_replan.py --sliders sigma --neighbour 1 --compare-fixed
                                                   # quiet vs beside 1 busy process, this code vs 2 fixed threads

`--neighbour N` starts N CPU-bound processes (a Python busy loop each) and measures every slider in blocks of
`--block` runs, alternately quiet (the neighbours stopped with SIGSTOP) and busy (SIGCONT), so both conditions see
the same host drift; it prints busy / quiet ratios of the medians and p90s. `--compare-fixed` adds, in the same
blocks, the code before the thread policy: 2 fixed intra-op threads and the two flows one after the other.

The sigma slider also times a baseline after each run: the bare `plan` call for the same parameters (uncached, on the
worker thread, nothing around it), so `total / baseline` compares the whole slider path with the model alone under
the same load.

`steal %` is the share of CPU time the hypervisor gave to other guests while the runs went (from /proc/stat): on a
shared host the wall times grow with it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr
import torch
import viser

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_core.compute.cpu_share import contention_of, read_cpu_share  # noqa: E402
from goalflow_core.compute.pair_runner import PairRunner  # noqa: E402
from goalflow_core.compute.thread_policy import ThreadPolicy  # noqa: E402
from goalflow_core.model.types import GoalSource  # noqa: E402
from goalflow_viz.data_source import DataSpec, OpenedDataset, open_dataset  # noqa: E402
from goalflow_viz.interactive.session import InteractiveSession  # noqa: E402
from goalflow_viz.interactive.threads import single_threaded_torch  # noqa: E402
from goalflow_viz.model_source import load_planner  # noqa: E402
from goalflow_viz.recording import paths  # noqa: E402

STAGES = ("queue", "provisional_shown", "plan", "plan/flow", "plan/shadow_flow", "selection", "metrics", "rerun",
          "viser", "total", "cpu", "baseline", "threads")
NEIGHBOUR = "while True: pass"  # one CPU-bound process, as a training job or a test suite beside the viewer


def open_scenes(data_root: str | None, maps_root: str | None) -> OpenedDataset:
    if data_root is not None:
        return open_dataset(DataSpec(Path(data_root), Path(maps_root) if maps_root else None))
    try:
        import goalflow_core.world.demo  # noqa: F401

        return open_dataset(DataSpec())
    except ImportError:  # the demo world has not landed: the tests' small real-format split, same reader
        from tests.data_fixtures import build_small_split

        split = build_small_split(Path(tempfile.mkdtemp(prefix="bench_replan_")), image_size=(320, 180))
        return open_dataset(DataSpec(split.data_root, split.maps_root, split.split))


def percentile_table(records: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    out = {}
    for stage in STAGES:
        values = np.array([r[stage] for r in records if stage in r], dtype=np.float64)
        if len(values):
            out[stage] = {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
                          "n": int(len(values))}
    return out


SLIDER_NOTES = {
    "sigma": "new start noise: both flows run",
    "goal": "goal override: the conditioned flow runs, the shadow flow is reused",
    "lambda": "scorer lambda: both flows reused",
    "version": "the metrics version dropdown, v1.1 <-> v2.2: the shown plan re-scored, no plan (v2.2: its previous "
               "frame planned too)",
}


def slider_value(slider: str, run: int) -> object:
    """A new value for every run (never the current one, so every move re-plans)."""
    if slider == "sigma":
        return round(0.05 + 0.01 * (run % 40) + 0.0001 * (run // 40), 4)
    if slider == "goal":
        return (round(8.0 + 0.25 * (run % 80), 2), round(-2.0 + 0.05 * (run % 80) + 0.001 * (run // 80), 3))
    return round(0.05 + 0.01 * (run % 90) + 0.0001 * (run // 90), 4)


def baseline_plan_ms(app: InteractiveSession, params: object) -> float:
    """The bare planner call for the same parameters, uncached, on the worker thread (the thread with the OpenMP
    team), with nothing else around it: the baseline each slider run is compared with, measured right after it,
    so a loaded machine slows both alike."""
    timing: list[float] = []

    def plan_alone() -> None:
        start = time.perf_counter()
        app.planner.plan(app.loaded_encoding, params)
        timing.append((time.perf_counter() - start) * 1e3)

    app.worker.run_task(plan_alone)
    assert app.wait_idle(120) and timing
    return timing[0]


def measure(app: InteractiveSession, client: object | None, slider: str, warmup: int, runs: int,
            with_baseline: bool = False, offset: int = 0) -> list[dict]:
    controls = app.plan_controls
    handle = {"sigma": controls.numeric["sigma"], "goal": controls.goal_xy,
              "lambda": controls.numeric["scorer_lambda"]}[slider]
    label = {"sigma": "noise sigma", "goal": "goal override", "lambda": "scorer lambda"}[slider]
    field = {"sigma": "sigma", "goal": "goal_override_xy", "lambda": "scorer_lambda"}[slider]
    records: list[dict[str, float]] = []
    for run in range(warmup + runs):
        value = slider_value(slider, offset + run)  # offset: every block of a run moves to values of its own
        before = len(app.history)
        cpu_start = time.process_time()
        if client is not None:
            client.set_value(label, list(value) if isinstance(value, tuple) else value)
            while len(app.history) == before:
                time.sleep(0.0005)
        else:
            handle.value = value
        assert app.wait_idle(120)
        cpu_ms = (time.process_time() - cpu_start) * 1e3
        record = app.history[-1]
        logged = getattr(record.params, field)
        assert len(app.history) == before + 1 and np.allclose(logged, value), (slider, logged, value)
        if run >= warmup:
            row = dict(record.latency_ms)
            row["cpu"] = cpu_ms
            if with_baseline:
                row["baseline"] = baseline_plan_ms(app, record.params)
            for name in ("flow", "shadow_flow"):
                if name in record.result.timings_ms:
                    row[f"plan/{name}"] = record.result.timings_ms[name]
            if record.threads is not None:
                row["threads"] = float(record.threads)
            records.append(row)
        time.sleep(0.02)  # a human-paced slider: measure latency, not throughput
    return records


def measure_version_switch(app: InteractiveSession, warmup: int, runs: int) -> list[dict]:
    """The "metrics version" dropdown flipped v1.1 <-> v2.2: each switch re-scores the shown plan without planning
    (the first switch to v2.2 also encodes the previous frame: a warm-up run)."""
    records: list[dict[str, float]] = []
    for run in range(warmup + runs):
        version = "v2.2" if run % 2 == 0 else "v1.1"
        before = len(app.history)
        cpu_start = time.process_time()
        app.scoring.version.value = version
        assert app.wait_idle(120) and len(app.history) == before + 1
        record = app.history[-1]
        assert record.reason == "metrics version" and record.output_row is not None
        assert ("epdms" in record.output_row) == (version == "v2.2")
        if run >= warmup:
            records.append({**record.latency_ms, "cpu": (time.process_time() - cpu_start) * 1e3})
        time.sleep(0.02)
    return records


class Neighbours:
    """N busy-loop processes, paused (SIGSTOP) or running (SIGCONT) between blocks of runs."""

    def __init__(self, count: int) -> None:
        self.processes = [subprocess.Popen([sys.executable, "-c", NEIGHBOUR]) for _ in range(count)]
        self.pause()

    def pause(self) -> None:
        for process in self.processes:
            process.send_signal(signal.SIGSTOP)

    def resume(self) -> None:
        for process in self.processes:
            process.send_signal(signal.SIGCONT)

    def close(self) -> None:
        for process in self.processes:
            process.kill()
            process.wait()


def set_code(app: InteractiveSession, code: str, pair_runner: PairRunner | None) -> None:
    """'adaptive': this code (thread policy, concurrent flows); 'fixed': before it (2 threads, flows in turn)."""
    app.threads = ThreadPolicy() if code == "adaptive" else ThreadPolicy.fixed(2)
    app.planner.pair_runner = pair_runner if code == "adaptive" else None


def measure_conditions(app: InteractiveSession, client: object | None, slider: str, args: argparse.Namespace,
                       neighbours: Neighbours) -> dict[str, list[dict]]:
    """Blocks of `--block` runs per (quiet | busy) x (adaptive | fixed) condition, in turn, until `--runs` each."""
    codes = ["adaptive", "fixed"] if args.compare_fixed else ["adaptive"]
    conditions = [(load, code) for load in ("quiet", "busy") for code in codes]
    records: dict[str, list[dict]] = {f"{load} {code}": [] for load, code in conditions}
    pair_runner = app.planner.pair_runner
    blocks = -(-args.runs // args.block)
    offset = 0
    for block in range(blocks):
        for load, code in conditions:
            (neighbours.resume if load == "busy" else neighbours.pause)()
            set_code(app, code, pair_runner)
            time.sleep(1.2)  # the policy's window (1 s) holds only readings of this condition
            warmup = args.warmup if block == 0 else 0
            records[f"{load} {code}"] += measure(app, client, slider, warmup, args.block,
                                                 with_baseline=slider == "sigma", offset=offset)
            offset += warmup + args.block
    neighbours.pause()
    set_code(app, "adaptive", pair_runner)
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=40)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--data-root")
    parser.add_argument("--maps-root")
    parser.add_argument("--no-metrics", action="store_true")
    parser.add_argument("--via-websocket", action="store_true")
    parser.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    parser.add_argument("--samples", type=int, default=None, help="override the demo config's 128 samples")
    parser.add_argument("--steps", type=int, default=None, help="override the demo config's T = 5")
    parser.add_argument("--sliders", type=lambda v: v.split(","), default=["sigma", "goal", "lambda"],
                        help="comma-separated, from sigma, goal, lambda, version (the metrics version dropdown)")
    parser.add_argument("--main-thread-team", action="store_true",
                        help="load the planner with torch's threads on the main thread, as the CLI does not")
    parser.add_argument("--provisional-samples", type=int, default=None,
                        help="K of a progressive re-plan's first stage: default the planner's cost estimate decides "
                             "(two stages only when a plan would take > 150 ms), 0 never, K > 0 always")
    parser.add_argument("--neighbour", type=int, default=0, metavar="N",
                        help="start N CPU-bound processes and measure each slider quiet and beside them, in "
                             "alternating blocks (prints busy / quiet ratios)")
    parser.add_argument("--block", type=int, default=5, help="runs per block with --neighbour")
    parser.add_argument("--compare-fixed", action="store_true",
                        help="with --neighbour: also the code before the thread policy (2 threads, flows in turn)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    load_at_start = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    dataset = open_scenes(args.data_root, args.maps_root).dataset
    if args.main_thread_team:
        model = load_planner()
    else:
        with single_threaded_torch():  # as `goalflow-viz serve` loads it
            model = load_planner()
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="bench-replan", send_properties=False)
    rec.serve_grpc(grpc_port=0)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    defaults = model.planner.config.plan  # 128 samples, T = 5, shadow on, sigma 0.1
    changes = {k: v for k, v in (("samples", args.samples), ("steps", args.steps)) if v is not None}
    defaults = model.planner.with_defaults(**changes) if changes else defaults
    app = InteractiveSession(server, dataset, model, lambda _token: rec, defaults=defaults,
                             scores_fn=(lambda _s, _r: None) if args.no_metrics else None,
                             provisional_samples=args.provisional_samples, split=dataset).start()
    assert app.wait_idle(300), "the first plan did not finish"
    client = None
    if args.via_websocket:
        from tests.viz.viser_probe import ViserProbe

        client = ViserProbe(f"http://127.0.0.1:{server.get_port()}").connect()

    tables: dict[str, dict[str, dict[str, float]]] = {}
    for slider in args.sliders:
        if slider == "goal":  # the override needs its goal source first (one re-plan, not measured)
            app.plan_controls.goal_source.value = GoalSource.OVERRIDE.value
            assert app.wait_idle(120)
        steal_start = read_cpu_share()
        if args.neighbour:
            neighbours = Neighbours(args.neighbour)
            try:
                by_condition = measure_conditions(app, client, slider, args, neighbours)
            finally:
                neighbours.close()
            for condition, records in by_condition.items():
                tables[f"{slider}, {condition}"] = percentile_table(records)
            for code in ("adaptive", "fixed"):
                quiet, busy = tables.get(f"{slider}, quiet {code}"), tables.get(f"{slider}, busy {code}")
                if quiet and busy:
                    for stage in ("total", "provisional_shown"):
                        if stage in quiet and stage in busy:
                            busy[f"{stage}: busy / quiet"] = {
                                "median": busy[stage]["median"] / quiet[stage]["median"],
                                "p90": busy[stage]["p90"] / quiet[stage]["p90"]}
            app.plan_controls.goal_source.value = GoalSource.PREDICTED.value
            assert app.wait_idle(120)
            continue
        if slider == "version":
            records = measure_version_switch(app, args.warmup, args.runs)
        else:
            records = measure(app, client, slider, args.warmup, args.runs, with_baseline=slider == "sigma")
        tables[slider] = percentile_table(records)
        if slider == "sigma":
            ratios = np.array([r["total"] / r["baseline"] for r in records])
            tables[slider]["total / baseline"] = {"median": float(np.median(ratios)),
                                                  "p90": float(np.percentile(ratios, 90))}
        steal = contention_of([steal_start, read_cpu_share()]).steal_share
        tables[slider]["steal %"] = {"median": 100.0 * steal, "p90": float("nan")}
        app.plan_controls.goal_source.value = GoalSource.PREDICTED.value
        assert app.wait_idle(120)

    if client is not None:
        client.close()
    app.close()
    server.stop()
    params = defaults
    print(f"re-plan latency, {args.runs} runs per slider: samples {params.samples}, T {params.steps}, "
          f"shadow {params.shadow}, metrics {'off' if args.no_metrics else 'on'}, torch threads "
          f"{torch.get_num_threads()}, planner {model.checkpoint}, via {'websocket' if client else 'handle.value'}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {os.cpu_count()} CPUs, load average {load_at_start:.1f} at the start, {load:.1f} at the end; "
          "planner loaded "
          f"{'with torch threads on the main thread' if args.main_thread_team else 'single-threaded (as the CLI)'}")
    if args.neighbour:
        print(f"neighbours: {args.neighbour} busy-loop process(es), measured in alternating blocks of {args.block} "
              "runs (quiet = paused with SIGSTOP); 'adaptive' = this code (thread policy + concurrent flows), "
              "'fixed' = 2 threads, flows in turn (the code before)")
    for slider, table in tables.items():
        print(f"\nslider {slider} ({SLIDER_NOTES[slider.split(',')[0]]})")
        print(f"{'stage':<18}{'median ms':>12}{'p90 ms':>12}")
        for stage, row in table.items():
            p90 = "" if np.isnan(row["p90"]) else f"{row['p90']:>12.2f}"
            print(f"{stage:<18}{row['median']:>12.2f}{p90}")
        if "baseline" in table:
            print("  baseline = the bare plan call for the same parameters (uncached, worker thread), right after "
                  "each run; total / baseline is the per-run ratio")
    if args.json:
        args.json.write_text(json.dumps({"runs": args.runs, "sliders": tables}, indent=2))

if __name__ == "__main__":
    main()
