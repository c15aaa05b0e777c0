"""`goalflow-viz demo-data`: generate the procedural demo world as a real NAVSIM/OpenScene split (+ nuPlan map).

The defaults are the default demo set's (goalflow_core.world.demo.default_demo_config); without --out it
regenerates the per-user demo folder that the other commands use when no data root is given.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Annotated

import typer


def demo_data_command(
    out: Annotated[Path | None, typer.Option(
        help="Data root to write (navsim_logs/<split>, sensor_blobs/<split>, maps/); "
             "default: the per-user demo folder used when no data root is given.")] = None,
    logs: Annotated[int, typer.Option(min=1, max=500, help="Number of logs (scenarios cycle).")] = 10,
    rule_logs: Annotated[int, typer.Option(min=0, max=500, help=(
        "Logs appended after them whose logged drive breaks a NAVSIM v2.2 rule (red-light runs, a wrong-way pass, "
        "a slow lane change, hard braking); 0 writes what the generator wrote before they existed."))] = 5,
    frames: Annotated[int, typer.Option(min=16, max=400, help="2 Hz frames per log (>= 16 for 4+12).")] = 28,
    seed: Annotated[int, typer.Option(help="Master seed; the same seed gives byte-identical logs.")] = 0,
    split: Annotated[str, typer.Option(help="Split folder name.")] = "demo",
    width: Annotated[int, typer.Option(min=64, max=3840, help="Camera width in pixels (16:9).")] = 640,
    workers: Annotated[int, typer.Option(min=0, max=64, help="Processes (0 = up to 2).")] = 0,
) -> None:
    """Generate procedural driving logs in the NAVSIM format: 8 cameras, LiDAR, boxes, route and GPKG map."""
    from goalflow_core.world.demo import default_demo_root, generate_into
    from goalflow_core.world.generate import GenerationConfig
    from goalflow_viz.data_source import progress_line

    root = out if out is not None else default_demo_root()
    config = GenerationConfig(split=split, n_logs=logs, rule_logs=rule_logs, frames_per_log=frames,
                              image_width=width, seed=seed, workers=workers)
    start = time.perf_counter()

    def report(done: int, total: int) -> None:
        sys.stderr.write("\r" + progress_line(done, total, time.perf_counter() - start))
        sys.stderr.flush()

    report(0, logs + rule_logs + 1)
    generate_into(root, config, report)
    sys.stderr.write("\n")
    typer.echo(f"wrote {logs + rule_logs} logs x {frames} frames (split {split!r}) to {root} in "
               f"{time.perf_counter() - start:.1f} s; open it with --data-root {root} --split {split}")


def register(app: typer.Typer) -> None:
    app.command("demo-data")(demo_data_command)
