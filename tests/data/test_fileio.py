"""fileio.atomic_write: the final file appears whole or not at all, with the mode a plain open() gives."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from goalflow_core.data.fileio import atomic_write, atomic_write_bytes


def test_written_file_gets_the_umask_mode_not_the_temp_files_0600(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    os.umask(mask)
    path = atomic_write_bytes(tmp_path / "out" / "scene.rrd", b"bytes")
    assert path.read_bytes() == b"bytes"
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask


def test_a_failing_write_leaves_neither_the_file_nor_a_temp(tmp_path: Path) -> None:
    def fail(handle) -> None:  # noqa: ANN001
        handle.write(b"half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(tmp_path / "scene.rrd", fail)
    assert list(tmp_path.iterdir()) == []
