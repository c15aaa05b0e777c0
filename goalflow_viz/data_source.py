"""Resolve where scenes come from: --data-root flag > $OPENSCENE_DATA_ROOT > the embedded procedural demo."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from goalflow_core.data.openscene import NavsimDataset, available_splits, resolve_data_root
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.errors import DataRootError
from goalflow_viz.warnings_out import warn

DEFAULT_SPLIT = "mini"


def resolve_root_or_demo(data_root: Path | None) -> tuple[Path, bool]:
    """(data root, is_demo): the flag, else $OPENSCENE_DATA_ROOT, else the demo world's data (generated once)."""
    root = resolve_data_root(data_root)
    if root is not None:
        return root, False
    from goalflow_core.world.demo import default_demo_root, ensure_default_demo_data, is_complete

    if is_complete(default_demo_root()):
        return default_demo_root(), True
    return Path(ensure_default_demo_data(progress=_demo_progress_printer())), True


def _demo_progress_printer() -> Callable[[int, int], None]:
    """A progress callback for the first-use demo generation, so the first start never looks hung."""
    from goalflow_viz.cli.cmd_demo_data import progress_line

    start = time.monotonic()
    sys.stderr.write(f"no NAVSIM data root given: generating the embedded demo world once into {_demo_dir()}\n")

    def report(done: int, total: int) -> None:
        end = "\n" if done >= total else ""
        sys.stderr.write("\r" + progress_line(done, total, time.monotonic() - start) + end)
        sys.stderr.flush()

    return report


def _demo_dir() -> Path:
    from goalflow_core.world.demo import default_demo_root

    return default_demo_root()


def resolve_split(data_root: Path, split: str | None) -> str:
    """The split to open: the given one, else "mini" when present, else the only split of the root."""
    if split:
        return split
    splits = available_splits(data_root)
    if DEFAULT_SPLIT in splits or not splits:
        return DEFAULT_SPLIT
    if len(splits) == 1:
        return splits[0]
    raise DataRootError(f"{data_root} has several splits ({', '.join(splits)}); pick one with --split")


def open_dataset(
    data_root: Path | None,
    split: str | None,
    maps_root: Path | None,
    filter_yaml: Path | None,
    log_names: tuple[str, ...] | None = None,
) -> NavsimDataset:
    """Open a split with NAVSIM's scene filter (YAML or defaults), optionally restricted to `log_names`.

    Maps: --maps-root > $NUPLAN_MAPS_ROOT > <data_root>/maps. Raises DataRootError on a bad root, split or log.
    """
    root, is_demo = resolve_root_or_demo(data_root)
    if is_demo and maps_root is None:  # the demo's own map, even when $NUPLAN_MAPS_ROOT points at real maps
        maps_root = root / "maps"
    split_name = resolve_split(root, split)
    scene_filter = SceneFilter.from_yaml(filter_yaml) if filter_yaml is not None else SceneFilter()
    if log_names:
        wanted = tuple(dict.fromkeys(str(n).removesuffix(".pkl") for n in log_names))
        if scene_filter.log_names is not None:
            wanted = tuple(n for n in wanted if n in set(scene_filter.log_names))
        scene_filter = replace(scene_filter, log_names=wanted)
    dataset = NavsimDataset(root, split_name, maps_root, scene_filter)
    if log_names:
        known = set(dataset.log_names())
        unknown = [n for n in scene_filter.log_names or () if n not in known]
        if unknown:
            import difflib

            near = difflib.get_close_matches(unknown[0], sorted(known), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]}?" if near else f"; the split has {len(known)} logs"
            raise DataRootError(f"log {unknown[0]} not found in split {split_name!r}{hint}")
    for line in shared_token_warnings(dataset):
        warn(line)
    return dataset


def shared_token_warnings(dataset: NavsimDataset) -> list[str]:
    """One line per group of logs that share frame tokens (NAVSIM silently takes such scenes from the last log)."""
    lines = []
    for logs, count in dataset.shared_tokens().items():
        lines.append(f"logs {', '.join(logs)} share {count} frame tokens; their scenes come from the last, "
                     f"{logs[-1]} (as NAVSIM does); remove the copy from navsim_logs/{dataset.split} if it is one")
    return lines
