"""Fixtures shared by the viewer tests."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
import viser

from goalflow_core.model.vocabulary_cache import CACHE_DIR_ENV


@pytest.fixture(scope="session", autouse=True)
def _private_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """The commands keep their disk caches in the default cache folder: point it into this run's temp folder, so a
    test run neither reads nor fills the user's ~/.cache."""
    before = os.environ.get(CACHE_DIR_ENV)
    os.environ[CACHE_DIR_ENV] = str(tmp_path_factory.mktemp("goalflow_viz_cache"))
    yield
    if before is None:
        os.environ.pop(CACHE_DIR_ENV, None)
    else:
        os.environ[CACHE_DIR_ENV] = before


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    """A real Viser server on a free port, stopped after the test."""
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()
