"""Fixtures of the triage tests: one small split for the module set."""

from __future__ import annotations

import pytest

from goalflow_core.triage import DataSpec
from tests.triage.fixtures import build_triage_split


@pytest.fixture(scope="session")
def triage_data(tmp_path_factory: pytest.TempPathFactory) -> DataSpec:
    return build_triage_split(tmp_path_factory.mktemp("triage_split"))
