"""`goalflow-viz scene --edit ...`: a bad edit, or a flag a what-if cannot be recorded with, is one line on stderr and
exit 9, before the model works (a syntax error before anything is read; an edit that does not fit the scene once
the scene is loaded), and no file is written."""

from __future__ import annotations

import pytest

from goalflow_core.edits.types import EditError
from tests.viz.scene_fixture import run_cli


def _scene_args(small_split, *more: str) -> list[str]:
    data_root, split, maps_root = small_split
    return ["scene", "--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split,
            "--samples", "4", "--steps", "1", "--no-denoise-steps", *more]


def _one_line_exit_9(code: int, err: str, message: str) -> None:
    assert code == EditError.exit_code == 9, err
    assert message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


@pytest.mark.parametrize(("edit", "message"), [
    ("warp=1", "unknown edit 'warp'"), ("remove", "expected KEY=VALUE"), ("move=abc", "expected TRACK:VALUES"),
    ("move=t0:1", "DX,DY[,DYAW_DEG] must be 2 to 3 numbers"), ("light=500:amber", "light=CONNECTOR:red"),
    ("command=up", "the command must be one of left, straight, right"), ("ego_speed=99", "within 0..60 m/s"),
])
def test_an_edit_that_does_not_parse_fails_before_anything_is_read(monkeypatch, capsys, tmp_path, edit, message):
    out = tmp_path / "never.rrd"
    args = ["scene", "--data-root", str(tmp_path / "no_such_root"), "--edit", "command=left", "--edit", edit,
            "--save", str(out)]
    code, _, err = run_cli(monkeypatch, capsys, *args)
    _one_line_exit_9(code, err, message)  # the missing data root is never reached
    assert not out.exists()


@pytest.mark.parametrize(("edit", "message"), [
    ("remove=ffffffffffffffff", "has no agent with track token ffffffffffffffff"),
    ("shift=ffffffffffffffff:1", "has no agent with track token ffffffffffffffff"),
    ("light=999:red", "lane connector 999 has no traffic light"),
])
def test_an_edit_that_does_not_fit_the_scene_is_one_line_exit_9(monkeypatch, capsys, small_split, tmp_path, edit,
                                                                message):
    out = tmp_path / "never.rrd"
    code, _, err = run_cli(monkeypatch, capsys, *_scene_args(small_split, "--edit", edit, "--save", str(out)))
    _one_line_exit_9(code, err, message)
    assert not out.exists() and not list(tmp_path.iterdir())  # no file, no temp file


def test_an_agent_edited_after_its_removal_is_refused(monkeypatch, capsys, small_split, tmp_path):
    from goalflow_core.data.openscene import NavsimDataset

    data_root, split, maps_root = small_split
    dataset = NavsimDataset(data_root, split, maps_root=maps_root)
    track = dataset.load_scene(dataset.tokens()[0]).current_frame.annotations.track_tokens[0]
    code, _, err = run_cli(monkeypatch, capsys, *_scene_args(small_split, "--edit", f"remove={track}", "--edit",
                                                             f"move={track}:1,0", "--save", str(tmp_path / "x.rrd")))
    _one_line_exit_9(code, err, f"agent {track} was removed by an earlier edit")


@pytest.mark.parametrize(("flags", "message"), [
    (("--compare", "sigma=0.2"), "drop --compare/--compare-checkpoint"),
    (("--compare-checkpoint", "demo"), "drop --compare/--compare-checkpoint"),
    (("--interactive",), "with --interactive make the edits on the page instead"),
    (("--goal-scores", "."), "drop --goal-scores or --edit"),
])
def test_edit_with_a_flag_it_cannot_be_recorded_with_says_what_to_do(monkeypatch, capsys, small_split, tmp_path,
                                                                     flags, message):
    save = () if "--interactive" in flags else ("--save", str(tmp_path / "x.rrd"))
    code, _, err = run_cli(monkeypatch, capsys, *_scene_args(small_split, "--edit", "command=left", *flags, *save))
    _one_line_exit_9(code, err, message)
    assert not list(tmp_path.iterdir())


def test_the_help_names_the_edit_syntax(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "400")  # one help line per option: no word of the syntax wrapped
    code, out, _ = run_cli(monkeypatch, capsys, "scene", "--help")
    assert code == 0
    flat = " ".join(out.split())
    assert "--edit" in flat and "remove=TRACK" in flat and "light=CONNECTOR:red|green" in flat
