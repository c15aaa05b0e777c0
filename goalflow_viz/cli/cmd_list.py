"""`goalflow-viz list`: one row per scene of a split (token, log, map, time, command, speed, sensors, map)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from goalflow_viz.cli.options import DataOptions, with_option_bundles

if TYPE_CHECKING:  # the data layer (numpy, shapely) is imported only when the command runs
    from goalflow_core.data.openscene import NavsimDataset, SceneIndexRow

_COLUMNS = ("TOKEN", "LOG", "MAP", "TIME (UTC)", "COMMAND", "SPEED", "SENSORS", "MAP FILE", "GAPS")


def format_row(row: SceneIndexRow, sensors: str, map_present: bool) -> tuple[str, ...]:
    """The printed cells of one scene (pure)."""
    gaps = ",".join(f"{i}:{d / 1e6:.1f}s" for i, d in row.time_gaps) if row.time_gaps else "-"
    return (
        row.token,
        row.log_name,
        row.map_location,
        row.time_utc.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z",
        row.command.name.lower(),
        f"{row.ego_speed:.2f} m/s",
        sensors,
        "yes" if map_present else "no",
        gaps,
    )


def sensors_cell(dataset: NavsimDataset, token: str) -> str:
    status = dataset.sensor_status(token)
    if status.complete:
        return "all"
    if not status.lidar and status.cameras_present == 0:
        return "none"
    return f"{status.cameras_present}/{status.cameras_expected} cams" + (" +lidar" if status.lidar else " no lidar")


def render_table(rows: list[tuple[str, ...]]) -> str:
    """Left-aligned columns separated by two spaces, with a header (pure)."""
    table = [_COLUMNS, *rows]
    widths = [max(len(r[i]) for r in table) for i in range(len(_COLUMNS))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip() for r in table)


def list_scenes(dataset: NavsimDataset, limit: int | None) -> str:
    """The table text and a summary line for `dataset`."""
    index_rows = dataset.index_rows()
    shown = index_rows if limit is None else index_rows[:limit]
    map_status: dict[str, bool] = {}
    cells = []
    for row in shown:
        if row.map_location not in map_status:
            map_status[row.map_location] = dataset.map_repository.status(row.map_location)[0]
        cells.append(format_row(row, sensors_cell(dataset, row.token), map_status[row.map_location]))
    with_gaps = sum(1 for r in index_rows if r.time_gaps)
    summary = (
        f"{len(index_rows)} scenes in split {dataset.split!r} (from {len({r.log_name for r in index_rows})} of "
        f"{len(dataset.log_names())} logs, "
        f"{dataset.scene_filter.num_history_frames}+{dataset.scene_filter.num_future_frames} frames)"
    )
    if len(shown) < len(index_rows):
        summary += f"; showing {len(shown)}"
    if with_gaps:
        summary += f"; {with_gaps} with time gaps (frame deltas not 0.5 s)"
    missing = sorted(loc for loc, ok in map_status.items() if not ok)
    if missing:
        summary += f"; map missing for {', '.join(missing)} under {dataset.maps_root}"
    return (render_table(cells) + "\n" if cells else "") + summary


@with_option_bundles
def list_command(
    *,
    data: DataOptions,
    filter_yaml: Annotated[
        Path | None, typer.Option("--filter", help="NAVSIM scene-filter YAML (e.g. navtest.yaml).")
    ] = None,
    log: Annotated[
        list[str] | None, typer.Option(help="Only scenes of this log (repeatable).")
    ] = None,
    limit: Annotated[int | None, typer.Option(min=1, help="Print at most N scenes.")] = None,
) -> None:
    """List the scenes of a split: token, log, map, time, driving command, ego speed, sensors and map."""
    from goalflow_viz.data_source import open_dataset

    opened = open_dataset(data.spec(filter_yaml, log))
    typer.echo(list_scenes(opened.dataset, limit))


def register(app: typer.Typer) -> None:
    app.command("list")(list_command)
