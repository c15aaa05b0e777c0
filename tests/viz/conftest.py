"""Fixtures shared by the viewer tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import viser


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    """A real Viser server on a free port, stopped after the test."""
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()
