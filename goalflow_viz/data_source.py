"""Where scenes come from: --data-root flag > $OPENSCENE_DATA_ROOT > the embedded procedural demo.

`DataSpec` is the data flags, built once by a command; `open_dataset(spec)` opens the split and says what it opened
(`OpenedDataset.is_demo`, `.description`), so every command describes its data the same way.
"""

from __future__ import annotations

import difflib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from goalflow_core.data.openscene import NavsimDataset, available_splits, resolve_data_root
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.errors import DataRootError
from goalflow_viz.warnings_out import warn

DEFAULT_SPLIT = "mini"


@dataclass(frozen=True)
class DataSpec:
    """The data flags as given (None: the default of each, see `open_dataset`).

    Attributes:
        data_root: --data-root (else $OPENSCENE_DATA_ROOT, else the demo world).
        maps_root: --maps-root (else $NUPLAN_MAPS_ROOT, else <data_root>/maps).
        split: --split (else "mini", or the root's only split).
        filter_yaml: --filter, a NAVSIM scene-filter YAML (else NAVSIM's default filter).
        log_names: --log, only scenes of these logs (None: every log).
        max_scenes: --max-scenes, at most this many scenes (None: the filter's own limit).
    """

    data_root: Path | None = None
    maps_root: Path | None = None
    split: str | None = None
    filter_yaml: Path | None = None
    log_names: tuple[str, ...] | None = None
    max_scenes: int | None = None


@dataclass(frozen=True)
class OpenedDataset:
    """An open split and whether it is the embedded demo world."""

    dataset: NavsimDataset
    is_demo: bool

    @property
    def description(self) -> str:
        """One line: where scenes come from."""
        return describe_dataset(self.dataset, self.is_demo)


def describe_dataset(dataset: NavsimDataset, is_demo: bool) -> str:
    """One line: where the scenes of `dataset` come from."""
    kind = "embedded demo world" if is_demo else "NAVSIM data"
    return f"{kind} at `{dataset.data_root}`, split `{dataset.split}`"


def progress_line(done: int, total: int, elapsed_s: float, width: int = 30) -> str:
    """One progress-bar line of the demo generation, e.g. `[#####.....] 3/10 logs  12.3 s` (pure). Step 1 is the
    map."""
    filled = int(round(width * done / max(total, 1)))
    return f"[{'#' * filled}{'.' * (width - filled)}] {max(done - 1, 0)}/{max(total - 1, 0)} logs  {elapsed_s:.1f} s"


def resolve_root_or_demo(data_root: Path | None) -> tuple[Path, bool]:
    """(data root, is_demo): the flag, else $OPENSCENE_DATA_ROOT, else the demo world's data (generated once)."""
    root = resolve_data_root(data_root)
    if root is not None:
        return root, False
    from goalflow_core.world.demo import default_demo_root, ensure_default_demo_data, is_complete

    if is_complete(default_demo_root()):
        return default_demo_root(), True
    return Path(ensure_default_demo_data(progress=_demo_progress_printer(default_demo_root()))), True


def _demo_progress_printer(demo_dir: Path) -> Callable[[int, int], None]:
    """A progress callback for the first-use demo generation, so the first start never looks hung."""
    start = time.monotonic()
    sys.stderr.write(f"no NAVSIM data root given: generating the embedded demo world once into {demo_dir}\n")

    def report(done: int, total: int) -> None:
        end = "\n" if done >= total else ""
        sys.stderr.write("\r" + progress_line(done, total, time.monotonic() - start) + end)
        sys.stderr.flush()

    return report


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


def open_dataset(spec: DataSpec) -> OpenedDataset:
    """Open a split with NAVSIM's scene filter (YAML or defaults), optionally restricted to `spec.log_names` and
    `spec.max_scenes`.

    Maps: --maps-root > $NUPLAN_MAPS_ROOT > <data_root>/maps. Raises DataRootError on a bad root, split or log.
    """
    root, is_demo = resolve_root_or_demo(spec.data_root)
    maps_root = spec.maps_root
    if is_demo and maps_root is None:  # the demo's own map, even when $NUPLAN_MAPS_ROOT points at real maps
        maps_root = root / "maps"
    split_name = resolve_split(root, spec.split)
    scene_filter = SceneFilter.from_yaml(spec.filter_yaml) if spec.filter_yaml is not None else SceneFilter()
    if spec.max_scenes is not None:
        scene_filter = replace(scene_filter, max_scenes=spec.max_scenes)
    if spec.log_names:
        wanted = tuple(dict.fromkeys(str(n).removesuffix(".pkl") for n in spec.log_names))
        if scene_filter.log_names is not None:
            wanted = tuple(n for n in wanted if n in set(scene_filter.log_names))
        scene_filter = replace(scene_filter, log_names=wanted)
    dataset = NavsimDataset(root, split_name, maps_root, scene_filter)
    if spec.log_names:
        known = set(dataset.log_names())
        unknown = [n for n in scene_filter.log_names or () if n not in known]
        if unknown:
            near = difflib.get_close_matches(unknown[0], sorted(known), n=1, cutoff=0.6)
            hint = f"; did you mean {near[0]}?" if near else f"; the split has {len(known)} logs"
            raise DataRootError(f"log {unknown[0]} not found in split {split_name!r}{hint}")
    for line in shared_token_warnings(dataset):
        warn(line)
    return OpenedDataset(dataset, is_demo)


def shared_token_warnings(dataset: NavsimDataset) -> list[str]:
    """One line per group of logs that share frame tokens (NAVSIM silently takes such scenes from the last log)."""
    lines = []
    for logs, count in dataset.shared_tokens().items():
        lines.append(f"logs {', '.join(logs)} share {count} frame tokens; their scenes come from the last, "
                     f"{logs[-1]} (as NAVSIM does); remove the copy from navsim_logs/{dataset.split} if it is one")
    return lines
