"""`goalflow-viz list` through Typer's CliRunner, and the real entry point in a subprocess.

The command is mounted on a fresh multi-command Typer app (a callback forces group mode), which is how it runs in
goalflow_viz.cli once several commands are registered.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from goalflow_core.errors import DataRootError, InvalidParameter, MissingFileError
from goalflow_viz.cli import cmd_list
from tests.data_fixtures import LOG_NAMES, SmallSplit

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def run(monkeypatch: pytest.MonkeyPatch):  # noqa: ANN201
    monkeypatch.delenv("OPENSCENE_DATA_ROOT", raising=False)
    monkeypatch.delenv("NUPLAN_MAPS_ROOT", raising=False)
    app = typer.Typer()
    app.callback()(lambda: None)
    cmd_list.register(app)
    runner = CliRunner()
    return lambda *args: runner.invoke(app, ["list", *map(str, args)])


def test_lists_one_row_per_scene(run, small_split_info: SmallSplit) -> None:  # noqa: ANN001
    result = run("--data-root", small_split_info.data_root)
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert lines[0].split()[:4] == ["TOKEN", "LOG", "MAP", "TIME"]
    first = small_split_info.records[LOG_NAMES[0]][3]
    row = lines[1].split()
    assert row[:5] == [first.token, LOG_NAMES[0], "us-nv-las-vegas-strip", "2021-05-12T22:03:21.500Z", "straight"]
    assert row[5:] == ["5.00", "m/s", "all", "yes", "-"]
    assert lines[2].split()[-1] == "9:1.0s"  # log 1's dropped frame
    assert lines[-1].startswith("2 scenes in split 'mini' (from 2 of 3 logs, 4+10 frames); 1 with time gaps")


def test_filter_log_limit_and_env(run, small_split_info: SmallSplit, tmp_path: Path,  # noqa: ANN001
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    yaml_path = tmp_path / "f.yaml"
    yaml_path.write_text("num_history_frames: 4\nnum_future_frames: 10\nframe_interval: 1\nhas_route: true\n")
    monkeypatch.setenv("OPENSCENE_DATA_ROOT", str(small_split_info.data_root))
    result = run("--filter", yaml_path, "--log", LOG_NAMES[2], "--limit", 5)
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 3 and lines[1].split()[0] == small_split_info.records[LOG_NAMES[2]][5].token
    assert "1 scenes" in lines[-1]
    limited = run("--filter", yaml_path, "--limit", 2)
    assert len(limited.output.strip().splitlines()) == 4 and "7 scenes" in limited.output
    assert "showing 2" in limited.output


def test_missing_maps_are_reported(run, small_split_info: SmallSplit, tmp_path: Path) -> None:  # noqa: ANN001
    result = run("--data-root", small_split_info.data_root, "--maps-root", tmp_path / "none")
    assert result.exit_code == 0
    assert result.output.splitlines()[1].split()[-2:] == ["no", "-"]
    assert f"map missing for us-nv-las-vegas-strip under {tmp_path / 'none'}" in result.output


def _error(result) -> BaseException:  # noqa: ANN001
    assert result.exit_code != 0
    assert "\n" not in str(result.exception)
    return result.exception


def test_bad_root_split_log_and_filter(run, small_split_info: SmallSplit, tmp_path: Path) -> None:  # noqa: ANN001
    err = _error(run("--data-root", tmp_path / "absent"))
    assert isinstance(err, DataRootError) and "does not exist" in str(err) and err.exit_code == 2
    err = _error(run("--data-root", small_split_info.data_root, "--split", "trainval"))
    assert isinstance(err, DataRootError) and "available splits: mini" in str(err)
    err = _error(run("--data-root", small_split_info.data_root, "--log", LOG_NAMES[0][:-1]))
    assert isinstance(err, DataRootError) and f"did you mean {LOG_NAMES[0]}" in str(err)
    err = _error(run("--data-root", small_split_info.data_root, "--filter", tmp_path / "nope.yaml"))
    assert isinstance(err, MissingFileError) and "nope.yaml" in str(err)
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("num_frames_typo: 3\n")
    assert isinstance(_error(run("--data-root", small_split_info.data_root, "--filter", bad_yaml)), InvalidParameter)
    assert run("--data-root", small_split_info.data_root, "--limit", 0).exit_code == 2  # Typer range check


def test_module_entry_point_help() -> None:
    result = subprocess.run([sys.executable, "-m", "goalflow_viz", "--help"], capture_output=True, text=True,
                            cwd=REPO_ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "Usage" in result.stdout


def test_module_entry_point_bad_root_is_one_line_and_exit_code_2(tmp_path: Path) -> None:
    result = subprocess.run([sys.executable, "-m", "goalflow_viz", "list", "--data-root", str(tmp_path / "absent")],
                            capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert result.returncode == DataRootError.exit_code == 2
    assert result.stderr.strip() == f"error: data root {tmp_path / 'absent'} does not exist; pass --data-root or set " \
        "OPENSCENE_DATA_ROOT"
