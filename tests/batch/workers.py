"""Picklable worker setups for the batch tests: each item's value is (item, worker pid); chosen items raise, fill
the disk or kill their worker (once, remembered by a marker file, or every time); `sleep_s` makes every item
write its worker's pid to marker_dir and sleep."""

from __future__ import annotations

import errno
import os
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ItemFunction:
    fail: frozenset[str]
    disk_full: frozenset[str]
    die_once: frozenset[str]
    die_always: frozenset[str]
    marker_dir: Path | None
    sleep_s: float = 0.0

    def __call__(self, item: str) -> tuple[str, int]:
        if self.sleep_s:
            (self.marker_dir / f"pid-{os.getpid()}").write_text(item)
            time.sleep(self.sleep_s)
        if item in self.fail:
            raise ValueError(f"bad item {item}\nsecond line")
        if item in self.disk_full:
            raise OSError(errno.ENOSPC, "No space left on device")
        if item in self.die_always:
            os._exit(3)
        if item in self.die_once:
            marker = self.marker_dir / f"died-{item}"
            if not marker.exists():
                marker.write_text(str(os.getpid()))
                os._exit(3)
        return item, os.getpid()


@dataclass(frozen=True)
class FakeSetup:
    fail: frozenset[str] = frozenset()
    disk_full: frozenset[str] = frozenset()
    die_once: frozenset[str] = frozenset()
    die_always: frozenset[str] = frozenset()
    marker_dir: Path | None = None
    broken: bool = False
    sleep_s: float = 0.0

    def __call__(self) -> ItemFunction:
        if self.broken:
            raise RuntimeError("cannot load the model")
        return ItemFunction(self.fail, self.disk_full, self.die_once, self.die_always, self.marker_dir,
                            self.sleep_s)


@dataclass(frozen=True)
class RerunItemFunction:
    marker_dir: Path
    out_dir: Path
    seconds: float

    def __call__(self, item: str) -> str:
        import numpy as np
        import rerun as rr

        from goalflow_core.data.fileio import atomic_write

        def write(handle) -> None:  # keep Rerun busy, as a worker recording a scene does, writing as it goes
            rec = rr.RecordingStream("goalflow-batch-test")
            stream = rec.binary_stream()
            (self.marker_dir / f"pid-{os.getpid()}").write_text(item)
            deadline = time.monotonic() + self.seconds
            while time.monotonic() < deadline:
                rec.log("points", rr.Points3D(np.random.default_rng().random((2000, 3))))
                handle.write(stream.read(flush=False) or b"")
            rec.disconnect()

        atomic_write(self.out_dir / f"{item}.rrd", write)
        return item


@dataclass(frozen=True)
class RerunSetup:
    """Imports Rerun in the worker (which registers Rerun's atexit hook); each item then logs to a recording for
    `seconds`, writing its bytes to `out_dir/<item>.rrd` through a temp file, and writes its worker's pid to
    marker_dir."""

    marker_dir: Path
    out_dir: Path
    seconds: float = 60.0

    def __call__(self) -> RerunItemFunction:
        import rerun  # noqa: F401  (registers rerun_shutdown with atexit)

        return RerunItemFunction(self.marker_dir, self.out_dir, self.seconds)


@dataclass(frozen=True)
class HangingCleanupSetup:
    """Each item writes its worker's pid to marker_dir and sleeps; its clean-up (which a SIGTERM reaches) hangs."""

    marker_dir: Path

    def __call__(self) -> HangingCleanup:
        return HangingCleanup(self.marker_dir)


@dataclass(frozen=True)
class HangingCleanup:
    marker_dir: Path

    def __call__(self, item: str) -> str:
        (self.marker_dir / f"pid-{os.getpid()}").write_text(item)
        try:
            time.sleep(120)
        finally:
            time.sleep(120)
        return item
