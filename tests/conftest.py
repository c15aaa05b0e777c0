"""Shared pytest fixtures.

`small_split` (session-scoped): a real-format NAVSIM split written through goalflow_core.data.writer by
tests/data_fixtures.build_small_split: 3 logs x 16 frames (log 1 has a dropped frame -> a 1.0 s time gap; log 2's
first 5 frames have no route and its map_location is the alias "las_vegas"), 8 cameras of 160x90 JPEGs with one
colour per camera, 300 LiDAR points per frame, and a Las Vegas map (stored in EPSG:4326, meta projectedCoordSystem
EPSG:32611) under maps_root. Returns (data_root, split, maps_root); treat it as read-only (copy it to modify).
`small_split_info` returns the full tests.data_fixtures.SmallSplit (with the FrameRecords written).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.data_fixtures import SmallSplit, build_small_split


@pytest.fixture(scope="session")
def small_split_info(tmp_path_factory: pytest.TempPathFactory) -> SmallSplit:
    return build_small_split(tmp_path_factory.mktemp("small_split"))


@pytest.fixture(scope="session")
def small_split(small_split_info: SmallSplit) -> tuple[Path, str, Path]:
    """(data_root, split, maps_root) of the shared small split."""
    return small_split_info.data_root, small_split_info.split, small_split_info.maps_root
