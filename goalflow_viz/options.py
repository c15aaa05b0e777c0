"""CLI option aliases shared by several commands, declared once (Annotated types for Typer parameters)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

DataRootOption = Annotated[
    Path | None,
    typer.Option(help="OpenScene data root (navsim_logs/, sensor_blobs/); default $OPENSCENE_DATA_ROOT, "
                      "else the embedded demo world."),
]
MapsRootOption = Annotated[
    Path | None, typer.Option(help="nuPlan maps root; default $NUPLAN_MAPS_ROOT, else <data-root>/maps.")
]
SplitOption = Annotated[
    str | None, typer.Option(help="Split folder under navsim_logs/; default mini (or the only split).")
]
CheckpointOption = Annotated[
    str,
    typer.Option(help="'demo', one of our checkpoint files, or the official Lightning traj checkpoint "
                      "(with --vocabulary)."),
]
NaviCheckpointOption = Annotated[Path | None, typer.Option(help="Official goal-point (navi) checkpoint.")]
VocabularyOption = Annotated[Path | None, typer.Option(help="Goal vocabulary .npy (N, 3) for official files.")]
TrustCheckpointOption = Annotated[
    bool, typer.Option(help="Allow pickled objects in official Lightning checkpoints (only for files you trust).")
]
SigmaOption = Annotated[float | None, typer.Option(help="Start-noise scale sigma (config default 0.1).")]
StepsOption = Annotated[int | None, typer.Option(help="Euler steps T (config default 5).")]
SamplesOption = Annotated[int | None, typer.Option(help="Sampled trajectories M (config default 128).")]
SeedOption = Annotated[int | None, typer.Option(help="Noise seed (config default 0).")]
MetricsOption = Annotated[bool, typer.Option(help="Score every trajectory with the PDM-style metrics (needs a map).")]
