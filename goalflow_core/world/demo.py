"""The embedded default data: the procedural demo split, generated once per user and reused.

Location: $GOALFLOW_VIZ_DATA, else $XDG_DATA_HOME/goalflow-viz, else ~/.local/share/goalflow-viz; the data root is
`<that>/demo-v<DEMO_FORMAT_VERSION>` (OPENSCENE_DATA_ROOT layout: navsim_logs/demo, sensor_blobs/demo, maps/).
Generation writes into a temporary sibling folder and renames it into place at the end, so an interrupted run
never leaves a half dataset behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from goalflow_core.world.generate import GenerationConfig, generate_dataset

ENV_DEMO_DATA = "GOALFLOW_VIZ_DATA"
DEMO_SPLIT = "demo"
DEMO_FORMAT_VERSION = 5  # bump when the generator's output changes (a new folder is generated)
COMPLETE_MARKER = "demo_complete.json"


def default_demo_config() -> GenerationConfig:
    """The default demo split: 15 logs: one per SCENARIO_CYCLE entry, 10 over every layout (the 4-way junction
    approached with each command), then one per RULE_SCENARIO_CYCLE entry, 5 whose logged drive breaks a NAVSIM
    v2.2 rule (TLC, LK, DDC, HC); 28 frames
    each (two non-overlapping 4+10 scenes per log, 30 scenes), 640x360 cameras; about 45 s of CPU per core on 2
    cores."""
    return GenerationConfig(split=DEMO_SPLIT, n_logs=10, rule_logs=5, frames_per_log=28, image_width=640, seed=0)


def demo_base_dir() -> Path:
    """The per-user folder that holds demo data."""
    if os.environ.get(ENV_DEMO_DATA):
        return Path(os.environ[ENV_DEMO_DATA]).expanduser()
    if os.environ.get("XDG_DATA_HOME"):
        return Path(os.environ["XDG_DATA_HOME"]).expanduser() / "goalflow-viz"
    return Path.home() / ".local" / "share" / "goalflow-viz"


def default_demo_root() -> Path:
    """The data root of the default demo split (may not exist yet)."""
    return demo_base_dir() / f"demo-v{DEMO_FORMAT_VERSION}"


def is_complete(root: Path) -> bool:
    return (Path(root) / COMPLETE_MARKER).is_file()


def generate_into(root: Path, config: GenerationConfig, progress: Callable[[int, int], None] | None = None,
                  replace_existing: bool = True) -> Path:
    """Generate `config` into `root` atomically: a temp sibling folder, renamed to `root` when complete.

    An existing `root` is replaced, unless `replace_existing` is False and it is complete (another process won the
    race; readers of it keep working). Returns `root`.
    """
    root = Path(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.partial-", dir=root.parent))
    try:
        generate_dataset(tmp, config, progress)
        marker = {"format_version": DEMO_FORMAT_VERSION, "config": asdict(config)}
        (tmp / COMPLETE_MARKER).write_text(json.dumps(marker, indent=2, default=str))
        tmp.chmod(0o755)  # mkdtemp makes it private; the data is not
        if root.exists() and not replace_existing and is_complete(root):
            shutil.rmtree(tmp, ignore_errors=True)
        elif root.exists():
            old = root.with_name(f".{root.name}.old-{os.getpid()}")
            root.rename(old)
            tmp.rename(root)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root


def ensure_default_demo_data(progress: Callable[[int, int], None] | None = None) -> Path:
    """The default demo data root, generated on first use (about a minute on 2 cores)."""
    root = default_demo_root()
    if is_complete(root):
        return root
    try:
        return generate_into(root, default_demo_config(), progress, replace_existing=False)
    except OSError:  # another process renamed its copy into place between our check and our rename
        if is_complete(root):
            return root
        raise
