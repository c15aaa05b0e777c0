"""Slider-to-logged latency of an interactive re-plan on the demo config (128 samples, T = 5, shadow on).

A real `InteractiveSession`: a Viser server on a free port, the demo planner (`session.load_planner("demo")`: the
shipped demo checkpoint, else random demo weights, which cost the same), a Rerun recording streaming to a gRPC
server sink, and the scene's metrics. Each run moves the sigma slider to a new value (the callback runs as a
browser's would, then the worker plans) and waits for the page update. Figures per stage: queue (slider -> worker),
plan (the planner call; its own flow / shadow flow / selection timings beside it), metrics, Rerun logging, Viser
update, and total (slider -> page updated; the Rerun log is complete before the Viser update starts). `cpu` is the
process CPU time of one re-plan over all threads (torch's included): on a shared, loaded machine wall times grow
with the other jobs, CPU time much less; on an idle 2-core machine the wall time is at least cpu / 2.

    .venv/bin/python benchmarks/bench_replan.py --runs 40                 # demo world (or --data-root DIR)
    .venv/bin/python benchmarks/bench_replan.py --runs 40 --no-metrics    # without the PDM metrics stage
    .venv/bin/python benchmarks/bench_replan.py --via-websocket           # slider moves sent as a browser does
    .venv/bin/python benchmarks/bench_replan.py --samples 16              # how the plan stage scales
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr
import torch
import viser

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from goalflow_viz import paths, session  # noqa: E402
from goalflow_viz.data_source import open_dataset  # noqa: E402
from goalflow_viz.interactive import InteractiveSession  # noqa: E402

STAGES = ("queue", "plan", "plan/flow", "plan/shadow_flow", "selection", "metrics", "rerun", "viser", "total",
          "cpu")


def open_scenes(data_root: str | None, maps_root: str | None) -> object:
    if data_root is not None:
        return open_dataset(Path(data_root), None, Path(maps_root) if maps_root else None, None)
    try:
        import goalflow_core.world.demo  # noqa: F401

        return open_dataset(None, None, None, None)
    except ImportError:  # the demo world has not landed: the tests' small real-format split, same reader
        from tests.data_fixtures import build_small_split

        split = build_small_split(Path(tempfile.mkdtemp(prefix="bench_replan_")), image_size=(320, 180))
        return open_dataset(split.data_root, split.split, split.maps_root, None)


def percentile_table(records: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    out = {}
    for stage in STAGES:
        values = np.array([r[stage] for r in records if stage in r], dtype=np.float64)
        if len(values):
            out[stage] = {"median": float(np.median(values)), "p90": float(np.percentile(values, 90)),
                          "n": int(len(values))}
    return out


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
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    dataset = open_scenes(args.data_root, args.maps_root)
    model = session.load_planner("demo")
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id="bench-replan", send_properties=False)
    rec.serve_grpc(grpc_port=0)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    defaults = model.planner.config.plan  # 128 samples, T = 5, shadow on, sigma 0.1
    changes = {k: v for k, v in (("samples", args.samples), ("steps", args.steps)) if v is not None}
    defaults = model.planner.with_defaults(**changes) if changes else defaults
    app = InteractiveSession(server, dataset, model, lambda _token: rec, defaults=defaults,
                             metrics_fn=(lambda _s, _r: None) if args.no_metrics else None).start()
    assert app.wait_idle(300), "the first plan did not finish"
    sigma = app.plan_controls.numeric["sigma"]
    client = None
    if args.via_websocket:
        from goalflow_viz.viser_probe import ViserProbe

        client = ViserProbe(f"http://127.0.0.1:{server.get_port()}").connect()

    records: list[dict[str, float]] = []
    for run in range(args.warmup + args.runs):
        value = round(0.05 + 0.01 * (run % 40), 2)
        if value == sigma.value:
            value = round(value + 0.005, 3)
        before = len(app.history)
        cpu_start = time.process_time()
        if client is not None:
            client.set_value("noise sigma", value)
            while len(app.history) == before:
                time.sleep(0.0005)
        else:
            sigma.value = value
        assert app.wait_idle(120)
        cpu_ms = (time.process_time() - cpu_start) * 1e3
        record = app.history[-1]
        assert record.params.sigma == value and len(app.history) == before + 1
        if run >= args.warmup:
            row = dict(record.latency_ms)
            row["cpu"] = cpu_ms
            for name in ("flow", "shadow_flow"):
                if name in record.result.timings_ms:
                    row[f"plan/{name}"] = record.result.timings_ms[name]
            records.append(row)
        time.sleep(0.02)  # a human-paced slider: measure latency, not throughput

    if client is not None:
        client.close()
    app.close()
    server.stop()
    table = percentile_table(records)
    params = defaults
    print(f"re-plan latency over {len(records)} runs: samples {params.samples}, T {params.steps}, "
          f"shadow {params.shadow}, metrics {'off' if args.no_metrics else 'on'}, torch threads "
          f"{torch.get_num_threads()}, planner {model.checkpoint}, via {'websocket' if client else 'handle.value'}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {os.cpu_count()} CPUs, load average {load:.1f} at the end")
    print(f"{'stage':<18}{'median ms':>12}{'p90 ms':>12}")
    for stage, row in table.items():
        print(f"{stage:<18}{row['median']:>12.1f}{row['p90']:>12.1f}")
    if args.json:
        args.json.write_text(json.dumps({"runs": len(records), "stages": table}, indent=2))


if __name__ == "__main__":
    main()
