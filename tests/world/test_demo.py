"""The per-user demo data folder and the atomic generation."""

from __future__ import annotations

from pathlib import Path

import pytest

from goalflow_core.world import demo
from goalflow_viz.cmd_demo_data import progress_line
from tests.world.conftest import small_config


def test_demo_root_follows_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GOALFLOW_VIZ_DATA", str(tmp_path / "mine"))
    assert demo.default_demo_root() == tmp_path / "mine" / f"demo-v{demo.DEMO_FORMAT_VERSION}"
    monkeypatch.delenv("GOALFLOW_VIZ_DATA")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert demo.default_demo_root().parent == tmp_path / "xdg" / "goalflow-viz"
    monkeypatch.delenv("XDG_DATA_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert demo.default_demo_root().parent == tmp_path / "home" / ".local" / "share" / "goalflow-viz"


def test_an_interrupted_generation_leaves_nothing_behind(tmp_path: Path) -> None:
    root = tmp_path / "demo-v1"

    def interrupt(done: int, total: int) -> None:
        if done >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        demo.generate_into(root, small_config(frames_per_log=2, image_width=64), interrupt)
    assert not root.exists() and list(tmp_path.iterdir()) == []


def test_generate_into_writes_a_complete_marked_root(tmp_path: Path) -> None:
    root = demo.generate_into(tmp_path / "d", small_config(frames_per_log=2, image_width=64))
    assert demo.is_complete(root)
    assert (root / "navsim_logs" / "demo").is_dir() and (root / "maps" / "nuplan-maps-v1.0.json").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["d"]


def test_progress_line() -> None:
    assert progress_line(6, 11, 12.34, width=10) == "[#####.....] 5/10 logs  12.3 s"
