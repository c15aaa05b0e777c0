"""The per-user demo data folder and the atomic generation."""

from __future__ import annotations

from pathlib import Path

import pytest

from goalflow_core.world import demo
from goalflow_viz.data_source import progress_line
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
    root = tmp_path / "demo-v3"

    def interrupt(done: int, total: int) -> None:
        if done >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        demo.generate_into(root, small_config(frames_per_log=2, image_width=64), interrupt)
    assert not root.exists() and list(tmp_path.iterdir()) == []


def test_generate_into_writes_a_complete_marked_root(tmp_path: Path) -> None:
    config = small_config(frames_per_log=2, image_width=64)
    root = demo.generate_into(tmp_path / "d", config)
    assert demo.is_complete(root)
    assert (root / "navsim_logs" / "demo").is_dir() and (root / "maps" / "nuplan-maps-v1.0.json").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["d"]
    # A second generation that loses the race keeps the first, complete copy in place (readers keep working).
    marker = root / demo.COMPLETE_MARKER
    inode = marker.stat().st_ino
    demo.generate_into(root, config, replace_existing=False)
    assert marker.stat().st_ino == inode and [p.name for p in tmp_path.iterdir()] == ["d"]
    demo.generate_into(root, config)  # the CLI regenerates in place
    assert marker.stat().st_ino != inode and [p.name for p in tmp_path.iterdir()] == ["d"]


def test_progress_line() -> None:
    assert progress_line(6, 11, 12.34, width=10) == "[#####.....] 5/10 logs  12.3 s"


def test_demo_data_command_writes_a_readable_split(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from goalflow_core.data.openscene import NavsimDataset
    from goalflow_viz.cli import app

    out = tmp_path / "root"
    result = CliRunner().invoke(app, ["demo-data", "--out", str(out), "--logs", "1", "--rule-logs", "0",
                                      "--frames", "16", "--width", "64", "--split", "mysplit", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert "wrote 1 logs x 16 frames" in result.output
    dataset = NavsimDataset(out, "mysplit", use_index_cache=False)
    assert len(dataset) == 1
    image = dataset.load_scene(dataset.tokens()[0]).current_frame.cameras["CAM_B0"].load_image()
    assert image.shape == (36, 64, 3)


def test_cli_defaults_are_the_default_demo_config() -> None:
    import inspect

    from goalflow_viz.cli import app

    command = next(c for c in app.registered_commands if c.name == "demo-data")
    params = inspect.signature(command.callback).parameters
    config = demo.default_demo_config()
    assert params["logs"].default == config.n_logs and params["frames"].default == config.frames_per_log
    assert params["rule_logs"].default == config.rule_logs
    assert params["width"].default == config.image_width and params["seed"].default == config.seed
    assert params["split"].default == config.split == demo.DEMO_SPLIT
