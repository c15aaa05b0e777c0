"""What a scene load shows while `encode` runs: one line per stage, on a terminal and on the Viser page.

`GoalFlowPlanner.encode(..., progress=callback)` reports each stage as it starts (`EncodeProgress`). A demo-size
encode takes well under a second and says nothing; the official model takes tens of seconds on a CPU, so once a load
has run for `SHOW_AFTER_S` its stage is shown and kept up to date ("encoding: navi perception (3/6) 4.1 s").

`TerminalEncodeProgress` redraws one stderr line (only on a terminal: a log file or a pipe gets nothing, and the
batch commands, which already count scenes with a bar, do not use it); the interactive page feeds the same lines to
its status text (`interactive.session`).
"""

from __future__ import annotations

import inspect
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

from goalflow_core.model.types import EncodeProgress, EncodeProgressCallback, EncodeStage

SHOW_AFTER_S = 1.0  # a load faster than this shows nothing
REDRAW_EVERY_S = 0.5


def encode_stage_line(progress: EncodeProgress, elapsed_s: float | None = None) -> str:
    """One line for a stage (pure): "encoding: navi perception (3/6) 4.1 s", with the stage's detail when it has
    one ("encoding: vocabulary decoder (4/6, read from the disk cache) 4.2 s"), or "encoding: done (6 stages) in
    12.3 s". `elapsed_s`: the time to show (default: the report's own `elapsed_ms`)."""
    seconds = progress.elapsed_ms / 1e3 if elapsed_s is None else elapsed_s
    if progress.stage is EncodeStage.DONE:
        return f"encoding: done ({progress.total} stages) in {seconds:.1f} s"
    detail = f", {progress.detail}" if progress.detail else ""
    return f"encoding: {progress.stage.value} ({progress.index + 1}/{progress.total}{detail}) {seconds:.1f} s"


def accepts_progress(encode: Callable[..., object]) -> bool:
    """Whether a planner's `encode` takes a `progress` callback (any `ScenePlanner` may not)."""
    try:
        return "progress" in inspect.signature(encode).parameters
    except (TypeError, ValueError):
        return False


class DelayedStageLines:
    """Turns stage reports into lines for `show`, from the first moment the load has taken `show_after_s`.

    `report` is the `encode` progress callback; `tick` (called from a timer) redraws the current stage with the
    time so far, so a long stage does not look hung. `show(line, final)`: `final` on the DONE line. Thread-safe.
    """

    def __init__(self, show: Callable[[str, bool], None], show_after_s: float = SHOW_AFTER_S,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self._show, self._show_after_s, self._clock = show, show_after_s, clock
        self._lock = threading.Lock()
        self._current: EncodeProgress | None = None
        self._started: float | None = None
        self.shown = False  # whether any line went out

    def report(self, progress: EncodeProgress) -> None:
        with self._lock:
            if self._started is None:
                self._started = self._clock() - progress.elapsed_ms / 1e3
            self._current = progress
            self._draw_locked()

    def tick(self) -> None:
        with self._lock:
            if self._current is not None and self._current.stage is not EncodeStage.DONE:
                self._draw_locked()

    def _draw_locked(self) -> None:
        assert self._current is not None and self._started is not None
        elapsed = self._clock() - self._started
        done = self._current.stage is EncodeStage.DONE
        if elapsed < self._show_after_s and not (done and self.shown):
            return
        self.shown = True
        self._show(encode_stage_line(self._current, elapsed), done)


class EncodeProgressDisplay:
    """A context manager whose `callback` feeds `DelayedStageLines` to `show(line, final)` and, while a stage
    runs, redraws it every `redraw_every_s` from a timer thread (the encoder itself only reports stage starts)."""

    def __init__(self, show: Callable[[str, bool], None], *, show_after_s: float = SHOW_AFTER_S,
                 redraw_every_s: float = REDRAW_EVERY_S, enabled: bool = True) -> None:
        self.enabled = enabled
        self.lines = DelayedStageLines(show, show_after_s)
        self._redraw_every_s = redraw_every_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def callback(self) -> EncodeProgressCallback | None:
        return self.lines.report if self.enabled else None

    def _tick_until_stopped(self) -> None:
        while not self._stop.wait(self._redraw_every_s):
            self.lines.tick()

    def __enter__(self) -> EncodeProgressDisplay:
        if self.enabled:
            self._thread = threading.Thread(target=self._tick_until_stopped, name="encode-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class TerminalEncodeProgress(EncodeProgressDisplay):
    """`EncodeProgressDisplay` on one stderr line, redrawn in place with carriage returns and ended with a newline.
    Prints nothing when `stream` is not a terminal (unless `force`), or when the load is faster than
    `show_after_s`."""

    def __init__(self, stream: TextIO | None = None, *, show_after_s: float = SHOW_AFTER_S, force: bool = False,
                 redraw_every_s: float = REDRAW_EVERY_S) -> None:
        self._stream = stream if stream is not None else sys.stderr
        isatty = getattr(self._stream, "isatty", None)
        super().__init__(self._write, show_after_s=show_after_s, redraw_every_s=redraw_every_s,
                         enabled=force or bool(isatty and isatty()))
        self._width = 0

    def _write(self, line: str, final: bool) -> None:
        padding = " " * max(0, self._width - len(line))  # wipe the rest of a longer previous line
        self._width = len(line)
        self._stream.write("\r" + line + padding + ("\n" if final else ""))
        self._stream.flush()

    def __exit__(self, *exc: object) -> None:
        super().__exit__(*exc)
        if self.lines.shown and exc[0] is not None:  # an encode that failed: end the half-drawn line
            self._stream.write("\n")
            self._stream.flush()
