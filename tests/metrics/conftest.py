"""Fixtures for the metrics tests: the scenario GPKG (written once per session) and its map patch."""

from __future__ import annotations

from pathlib import Path

import pytest

from goalflow_core.data.map_types import MapPatch
from tests.metrics.scenario import load_patch, write_map


@pytest.fixture(scope="session")
def scenario_gpkg(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_map(tmp_path_factory.mktemp("metrics_maps"))


@pytest.fixture(scope="session")
def scenario_patch(scenario_gpkg: Path) -> MapPatch:
    return load_patch(scenario_gpkg)
