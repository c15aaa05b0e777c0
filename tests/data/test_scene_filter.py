"""NAVSIM's window cutting, token semantics and scene-filter YAMLs."""

from __future__ import annotations

from pathlib import Path

import pytest

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.scene_filter import SceneFilter, cut_windows, filter_scenes
from goalflow_core.errors import InvalidParameter, MissingFileError
from tests.data_fixtures import LOG_NAMES, NO_ROUTE_FRAMES, SmallSplit

TOKENS = [f"t{i:02d}" for i in range(30)]


def test_non_overlapping_windows_drop_the_short_tail() -> None:
    windows = cut_windows("log", TOKENS, [True] * 30, SceneFilter())
    assert [(w.start, w.current, w.token) for w in windows] == [(0, 3, "t03"), (14, 17, "t17")]
    assert all(w.num_frames == 14 for w in windows)


def test_frame_interval_and_future_length() -> None:
    windows = cut_windows("log", TOKENS, [True] * 30, SceneFilter(num_future_frames=12, frame_interval=5))
    assert [w.start for w in windows] == [0, 5, 10]  # 15 + 16 > 30
    assert [w.token for w in windows] == ["t03", "t08", "t13"]
    overlapping = cut_windows("log", TOKENS, [True] * 30, SceneFilter(frame_interval=1))
    assert len(overlapping) == 30 - 14 + 1 and overlapping[-1].token == "t19"


def test_has_route_looks_only_at_the_current_frame() -> None:
    route = [True] * 30
    route[3] = False
    route[0] = False  # history frames without a route do not matter
    windows = cut_windows("log", TOKENS, route, SceneFilter(frame_interval=1))
    assert "t03" not in [w.token for w in windows] and windows[0].token == "t04"
    assert cut_windows("log", TOKENS, route, SceneFilter(frame_interval=1, has_route=False))[0].token == "t03"


def test_tokens_log_names_and_max_scenes() -> None:
    logs = [("a", TOKENS, [True] * 30), ("b", [t + "b" for t in TOKENS], [True] * 30)]
    assert [w.token for w in filter_scenes(logs, SceneFilter(log_names=("b.pkl",)))] == ["t03b", "t17b"]
    picked = filter_scenes(logs, SceneFilter(frame_interval=1, tokens=("t05", "t10b", "nope")))
    assert [(w.log_name, w.token) for w in picked] == [("a", "t05"), ("b", "t10b")]
    assert [w.token for w in filter_scenes(logs, SceneFilter(max_scenes=3))] == ["t03", "t17", "t03b"]
    assert filter_scenes(logs, SceneFilter(max_scenes=0)) == []


def test_dataset_windows_with_frame_interval_one(small_split_info: SmallSplit, tmp_path: Path) -> None:
    ds = NavsimDataset(small_split_info.data_root, "mini", scene_filter=SceneFilter(frame_interval=1),
                       index_cache_path=tmp_path / "i.json")
    rows = ds.index_rows()
    per_log = {name: [r.current for r in rows if r.log_name == name] for name in LOG_NAMES}
    assert per_log[LOG_NAMES[0]] == [3, 4, 5]
    assert per_log[LOG_NAMES[1]] == [3, 4, 5]
    # log 2: current frames 3 and 4 have no route (first NO_ROUTE_FRAMES frames)
    assert per_log[LOG_NAMES[2]] == [NO_ROUTE_FRAMES]
    records = small_split_info.records
    assert ds.tokens()[:3] == [records[LOG_NAMES[0]][i].token for i in (3, 4, 5)]


def test_yaml_like_navsim_navtest(tmp_path: Path, small_split_info: SmallSplit) -> None:
    wanted = small_split_info.records[LOG_NAMES[1]][4].token
    path = tmp_path / "navtest.yaml"
    path.write_text(
        "_target_: navsim.common.dataclasses.SceneFilter\n_convert_: 'all'\n\nnum_history_frames: 4\n"
        "num_future_frames: 10\nframe_interval: 1\nhas_route: true\n\nmax_scenes: null\n"
        f"log_names:\n  - {LOG_NAMES[1]}\n  - {LOG_NAMES[2]}\ntokens:\n  - '{wanted}'\n  - 'ffffffffffffffff'\n"
    )
    scene_filter = SceneFilter.from_yaml(path)
    assert scene_filter == SceneFilter(4, 10, 1, True, None, (LOG_NAMES[1], LOG_NAMES[2]), (wanted, "ffffffffffffffff"))
    ds = NavsimDataset(small_split_info.data_root, "mini", scene_filter=scene_filter,
                       index_cache_path=tmp_path / "i.json")
    assert ds.tokens() == [wanted]


def test_yaml_nested_split_file_and_defaults(tmp_path: Path) -> None:
    nested = tmp_path / "split.yaml"
    nested.write_text("data_split: mini\nscene_filter:\n  num_history_frames: 4\n  num_future_frames: 12\n"
                      "  frame_interval: null\n  has_route: false\n  tokens: null\n")
    assert SceneFilter.from_yaml(nested) == SceneFilter(num_future_frames=12, has_route=False)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert SceneFilter.from_yaml(empty) == SceneFilter()
    assert SceneFilter(num_future_frames=0).num_frames == 4  # private_test_e2e: 4 / 0


def test_yaml_errors(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="absent.yaml"):
        SceneFilter.from_yaml(tmp_path / "absent.yaml")
    typo = tmp_path / "typo.yaml"
    typo.write_text("num_histroy_frames: 4\n")
    with pytest.raises(InvalidParameter, match=r"unknown keys \['num_histroy_frames'\]"):
        SceneFilter.from_yaml(typo)
    broken = tmp_path / "broken.yaml"
    broken.write_text("tokens: [a, b\n")
    with pytest.raises(InvalidParameter, match="not valid YAML"):
        SceneFilter.from_yaml(broken)
    bad_value = tmp_path / "bad.yaml"
    bad_value.write_text("frame_interval: often\n")
    with pytest.raises(InvalidParameter, match="frame_interval must be an integer"):
        SceneFilter.from_yaml(bad_value)
    with pytest.raises(InvalidParameter, match="frame_interval must be >= 1"):
        SceneFilter(frame_interval=0)
