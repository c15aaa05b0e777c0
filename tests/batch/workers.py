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
