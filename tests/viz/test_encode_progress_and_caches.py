"""Progress while a scene encodes (the stderr line and its timing rule), the vocabulary-cache flags, the one parser
of a second parameter set, and `--write-goal-scores` -> `--goal-scores` through the real CLI (demo checkpoint, the
shared small split)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from goalflow_core.errors import InvalidParameter
from goalflow_core.model.goal_score_files import read_goal_score_files
from goalflow_core.model.types import EncodeProgress, EncodeStage, GoalSource, ShadowRule
from goalflow_core.model.vocabulary_cache import CACHE_DIR_ENV
from goalflow_viz.cli.options import parse_compare_params, parse_plan_settings, vocabulary_cache_dir
from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.encode_progress import DelayedStageLines, TerminalEncodeProgress, encode_stage_line
from goalflow_viz.model_source import ModelSpec, load_planner
from goalflow_viz.recording import paths
from goalflow_viz.recording.trajectory_poses import latest_poses, read_recorded_poses
from tests.viz.scene_fixture import Recording, run_cli

FAST = ("--samples", "8", "--steps", "2", "--no-metrics")


def _data_flags(small_split) -> list[str]:
    data_root, split, maps_root = small_split
    return ["--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split]


def test_stage_lines_name_the_stage_its_position_detail_and_time():
    navi = EncodeProgress(EncodeStage.NAVI_PERCEPTION, 2, 6, "", 4100.0)
    assert encode_stage_line(navi) == "encoding: navi perception (3/6) 4.1 s"
    voc = EncodeProgress(EncodeStage.VOCABULARY_DECODER, 3, 6, "read from the disk cache", 4200.0)
    assert encode_stage_line(voc) == "encoding: vocabulary decoder (4/6, read from the disk cache) 4.2 s"
    assert encode_stage_line(EncodeProgress(EncodeStage.DONE, 6, 6, "", 12_345.0)) == \
        "encoding: done (6 stages) in 12.3 s"


def test_a_load_shows_nothing_before_a_second_then_every_stage_and_the_end():
    now = [0.0]
    shown: list[tuple[str, bool]] = []
    lines = DelayedStageLines(lambda line, final: shown.append((line, final)), show_after_s=1.0,
                              clock=lambda: now[0])
    lines.report(EncodeProgress(EncodeStage.FEATURES, 0, 3, "", 0.0))
    now[0] = 0.4
    lines.report(EncodeProgress(EncodeStage.PERCEPTION, 1, 3, "", 400.0))
    lines.tick()
    assert shown == []  # fast so far: silent
    now[0] = 1.5
    lines.tick()  # the timer redraws the running stage once the load is slow
    now[0] = 2.0
    lines.report(EncodeProgress(EncodeStage.SCENE_DECODER, 2, 3, "", 2000.0))
    now[0] = 2.5
    lines.report(EncodeProgress(EncodeStage.DONE, 3, 3, "", 2500.0))
    assert shown == [("encoding: perception (2/3) 1.5 s", False), ("encoding: scene decoder (3/3) 2.0 s", False),
                     ("encoding: done (3 stages) in 2.5 s", True)]
    quick: list[tuple[str, bool]] = []
    fast = DelayedStageLines(lambda line, final: quick.append((line, final)), clock=lambda: 0.2)
    fast.report(EncodeProgress(EncodeStage.FEATURES, 0, 1, "", 0.0))
    fast.report(EncodeProgress(EncodeStage.DONE, 1, 1, "", 200.0))
    assert quick == []  # a fast load ends silently too


def test_the_terminal_line_reports_a_real_encode_and_stays_silent_off_a_terminal(small_split):
    model = load_planner(ModelSpec())
    opened = open_dataset(DataSpec(*small_split[:1], small_split[2], small_split[1]))
    scene = opened.dataset.load_scene(opened.dataset.tokens()[0])
    stream = io.StringIO()  # not a terminal
    with TerminalEncodeProgress(stream) as silent:
        assert silent.callback is None
    shown = io.StringIO()
    with TerminalEncodeProgress(shown, force=True, show_after_s=0.0) as progress:
        model.planner.encode(scene, progress=progress.callback)
    text = shown.getvalue()
    assert stream.getvalue() == "" and text.endswith("\n") and text.count("\n") == 1  # one line, redrawn in place
    drawn = [part.strip() for part in text.split("\r") if part.strip()]
    stages = [line.split(" (")[0].removeprefix("encoding: ") for line in drawn]
    expected = [s.value for s in (EncodeStage.FEATURES, EncodeStage.PERCEPTION, EncodeStage.NAVI_PERCEPTION,
                                  EncodeStage.VOCABULARY_DECODER, EncodeStage.SCENE_DECODER, EncodeStage.DONE)]
    assert list(dict.fromkeys(stages)) == expected
    assert any("vocabulary decoder (4/5, computing)" in line for line in drawn)


def test_cache_flags_choose_the_folder_or_none(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "env"))
    assert vocabulary_cache_dir(None, False) == tmp_path / "env"
    assert vocabulary_cache_dir(tmp_path / "mine", False) == tmp_path / "mine"
    assert vocabulary_cache_dir(None, True) is None
    with pytest.raises(InvalidParameter, match="contradict"):
        vocabulary_cache_dir(tmp_path / "mine", True)


def test_one_parser_reads_both_spellings_of_a_second_parameter_set():
    as_compare = parse_compare_params("sigma=0.2,steps=1,goal_source=ground_truth")
    as_compare_set = parse_plan_settings(["sigma=0.2", "steps=1", "goal_source=ground_truth"], "--compare-set")
    mixed = parse_plan_settings(["sigma=0.2,steps=1", "goal_source=ground_truth"], "--compare-set")
    assert as_compare == as_compare_set == mixed == {"sigma": 0.2, "steps": 1,
                                                      "goal_source": GoalSource.GROUND_TRUTH}
    assert parse_plan_settings(["shadow_rule=paper_main_deviation", "shadow=off"]) == {
        "shadow_rule": ShadowRule.PAPER_MAIN_DEVIATION, "shadow": False}
    with pytest.raises(InvalidParameter, match="--compare-set: seed is given twice"):
        parse_plan_settings(["seed=1", "seed=2"], "--compare-set")


def test_record_writes_goal_scores_that_a_later_scene_reads_to_the_same_plan(monkeypatch, capsys, small_split,
                                                                             tmp_path):
    data = _data_flags(small_split)
    token = open_dataset(DataSpec(small_split[0], small_split[2], small_split[1])).dataset.tokens()[0]
    scores, cache, recs = tmp_path / "scores", tmp_path / "cache", tmp_path / "recs"
    code, _, err = run_cli(monkeypatch, capsys, "record", token, *data, *FAST, "--out", str(recs),
                           "--cache-dir", str(cache), "--write-goal-scores", str(scores))
    assert code == 0, err
    assert list((cache / "vocabulary-decoder").glob("*.pt")), "--cache-dir holds the vocabulary-decoder cache"
    planner = load_planner(ModelSpec()).planner
    encoding = planner.encode(open_dataset(DataSpec(small_split[0], small_split[2], small_split[1]))
                              .dataset.load_scene(token))
    im, dac = read_goal_score_files(scores, token, planner.vocabulary.shape[0])
    assert np.array_equal(im, encoding.goal_scores.distance_logits)  # the navi logits, bit for bit
    assert np.array_equal(dac, encoding.goal_scores.dac_logits)

    empty = tmp_path / "env_cache"
    monkeypatch.setenv(CACHE_DIR_ENV, str(empty))
    replay = tmp_path / "replay.rrd"
    code, _, err = run_cli(monkeypatch, capsys, "scene", token, *data, *FAST, "--goal-scores", str(scores),
                           "--no-cache", "--save", str(replay))
    assert code == 0, err
    assert not empty.exists()  # --no-cache: nothing written to the default folder
    goal_first = Recording(recs / f"{token}.rrd").last(paths.GOAL_SELECTED, "Points3D:positions")
    goal_again = Recording(replay).last(paths.GOAL_SELECTED, "Points3D:positions")
    assert goal_first == goal_again  # the same goal from the files as from the navi model
    first, again = read_recorded_poses(recs / f"{token}.rrd"), read_recorded_poses(replay)
    assert np.array_equal(latest_poses(first, paths.PLAN_OUTPUT).poses, latest_poses(again, paths.PLAN_OUTPUT).poses)


def test_write_goal_scores_refuses_a_file_in_the_way(monkeypatch, capsys, small_split, tmp_path):
    blocker = tmp_path / "scores"
    blocker.write_text("not a folder")
    code, _, err = run_cli(monkeypatch, capsys, "record", "--all", *_data_flags(small_split), "--out",
                           str(tmp_path / "recs"), "--write-goal-scores", str(blocker))
    assert code != 0 and "--write-goal-scores" in err and len(err.strip().splitlines()) == 1


def test_triage_writes_the_goal_scores_of_the_scenes_it_encodes(monkeypatch, capsys, small_split, tmp_path):
    data = DataSpec(small_split[0], small_split[2], small_split[1])
    token = open_dataset(data).dataset.tokens()[0]
    scores, cache = tmp_path / "scores", tmp_path / "cache"
    code, out, err = run_cli(monkeypatch, capsys, "triage", *_data_flags(small_split), "--samples", "8", "--steps",
                             "2", "--limit", "1", "--no-record-worst", "--out", str(tmp_path / "triage"),
                             "--cache-dir", str(cache), "--write-goal-scores", str(scores))
    assert code == 0, out + err
    planner = load_planner(ModelSpec()).planner
    encoding = planner.encode(open_dataset(data).dataset.load_scene(token))
    im, dac = read_goal_score_files(scores, token, planner.vocabulary.shape[0])
    assert np.array_equal(im, encoding.goal_scores.distance_logits)
    assert np.array_equal(dac, encoding.goal_scores.dac_logits)
    assert list((cache / "vocabulary-decoder").glob("*.pt"))
