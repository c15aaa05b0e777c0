"""The token index: built without sensors, cached by pickle size + mtime, reused without unpickling."""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import pytest

from goalflow_core.data import index as index_module
from goalflow_core.data.index import (
    build_split_index,
    default_index_cache_path,
    find_time_gaps,
    index_cache_path_for,
)
from goalflow_core.data.openscene import NavsimDataset
from tests.data_fixtures import LOG_NAMES, SmallSplit


@pytest.fixture()
def split_copy(small_split_info: SmallSplit, tmp_path: Path) -> Path:
    root = tmp_path / "root"
    shutil.copytree(small_split_info.data_root / "navsim_logs", root / "navsim_logs",
                    ignore=shutil.ignore_patterns(".goalflow_index"))
    return root


def _count_pickle_loads(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls = [0]
    real_load = pickle.load

    def counting_load(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        calls[0] += 1
        return real_load(*args, **kwargs)

    monkeypatch.setattr(index_module.pickle, "load", counting_load)
    return calls


def test_second_build_does_not_unpickle(split_copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = _count_pickle_loads(monkeypatch)
    first = NavsimDataset(split_copy, "mini")  # no sensor_blobs at all: indexing never touches sensors
    cache = split_copy / "navsim_logs" / ".goalflow_index" / "mini.json"
    assert calls[0] == 3 and first.index.stats.cache_written and cache.is_file()
    assert sorted(json.loads(cache.read_text())["logs"]) == sorted(LOG_NAMES)
    second = NavsimDataset(split_copy, "mini")
    assert calls[0] == 3
    assert second.index.stats.unpickled == [] and second.index.stats.from_cache == sorted(LOG_NAMES)
    assert not second.index.stats.cache_written
    assert second.tokens() == first.tokens() and second.index_rows() == first.index_rows()


def test_only_a_changed_log_is_unpickled_again(split_copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    NavsimDataset(split_copy, "mini")
    changed = split_copy / "navsim_logs" / "mini" / f"{LOG_NAMES[0]}.pkl"
    frames = pickle.loads(changed.read_bytes())[:15]  # one frame fewer: size changes
    changed.write_bytes(pickle.dumps(frames))
    (split_copy / "navsim_logs" / "mini" / f"{LOG_NAMES[2]}.pkl").unlink()
    calls = _count_pickle_loads(monkeypatch)
    rebuilt = build_split_index(split_copy / "navsim_logs" / "mini")
    assert calls[0] == 1 and rebuilt.stats.unpickled == [LOG_NAMES[0]]
    assert rebuilt.stats.from_cache == [LOG_NAMES[1]] and rebuilt.stats.cache_written
    assert len(rebuilt.logs[LOG_NAMES[0]]) == 15 and LOG_NAMES[2] not in rebuilt.logs


def test_same_size_new_mtime_is_rebuilt(split_copy: Path) -> None:
    log_dir = split_copy / "navsim_logs" / "mini"
    build_split_index(log_dir)
    path = log_dir / f"{LOG_NAMES[1]}.pkl"
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    assert build_split_index(log_dir).stats.unpickled == [LOG_NAMES[1]]


def test_damaged_cache_is_ignored(split_copy: Path) -> None:
    log_dir = split_copy / "navsim_logs" / "mini"
    cache = build_split_index(log_dir).stats.cache_path
    cache.write_text("{not json")
    rebuilt = build_split_index(log_dir)
    assert rebuilt.stats.unpickled == sorted(LOG_NAMES)
    assert json.loads(cache.read_text())["version"] == index_module.INDEX_VERSION


def test_no_cache_mode_writes_nothing(split_copy: Path) -> None:
    index = build_split_index(split_copy / "navsim_logs" / "mini", use_cache=False)
    assert index.stats.cache_path is None and len(index.logs) == 3
    assert not (split_copy / "navsim_logs" / ".goalflow_index").exists()


def test_cache_location_beside_the_split_or_in_the_user_cache(tmp_path: Path) -> None:
    log_dir = tmp_path / "ro" / "navsim_logs" / "mini"
    assert index_cache_path_for(log_dir, True, tmp_path / "xdg") == log_dir.parent / ".goalflow_index" / "mini.json"
    elsewhere = index_cache_path_for(log_dir, False, tmp_path / "xdg")
    assert elsewhere.parent == tmp_path / "xdg" / "goalflow-viz" / "index" and elsewhere.name.startswith("mini-")
    other = index_cache_path_for(tmp_path / "other" / "navsim_logs" / "mini", False, tmp_path / "xdg")
    assert other != elsewhere  # two data roots with the same split name do not share a cache
    log_dir.mkdir(parents=True)
    assert default_index_cache_path(log_dir) == log_dir.parent / ".goalflow_index" / "mini.json"


def test_find_time_gaps_tolerates_jitter_but_not_drops() -> None:
    stamps = [0, 500_020, 999_990, 2_000_000, 2_500_000, 2_500_000]
    assert find_time_gaps(stamps) == ((2, 1_000_010), (4, 0))
    assert find_time_gaps([5]) == ()


def test_numpy1_pickles_load(tmp_path: Path) -> None:
    """Released OpenScene pickles were written by numpy 1 (module path numpy.core); numpy 2 must read them."""
    import numpy as np

    from goalflow_core.data.index import load_log_pickle

    frames = [{"token": "a" * 16, "can_bus": np.arange(18.0)}]
    data = pickle.dumps(frames, protocol=0).replace(b"numpy._core", b"numpy.core")
    assert b"cnumpy.core.multiarray" in data
    path = tmp_path / "old.pkl"
    path.write_bytes(data)
    np.testing.assert_array_equal(load_log_pickle(path)[0]["can_bus"], np.arange(18.0))
