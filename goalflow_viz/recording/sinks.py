"""Where recordings go: the sink set-up, the only place besides `streams` and `blueprint` that touches Rerun.

- `RerunSink`: a live recording of one scene (the page's, streaming to a gRPC server) as a view of re-plans: it
  logs the scene with its first re-plan and only the plan after that.
- `atomic_rrd` / `write_replan`: one finished `.rrd` file, built in memory, then temp file + rename.
- `snapshot_rrd`: the bytes of one re-plan's recording (the page's "save .rrd").
- `grpc_recording_factory`: per-token recordings streaming into one gRPC server.

Every one of them logs through `recording.log_replan.log_replan`, so a file, a snapshot and the live page hold the
same entities for the same `Replan`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import rerun as rr

from goalflow_core.data.fileio import atomic_write_bytes, describe_write_error, remove_stale_temps
from goalflow_core.edits.types import SceneEdits
from goalflow_core.errors import OutputError
from goalflow_viz.recording import paths
from goalflow_viz.recording.log_replan import log_replan
from goalflow_viz.recording.streams import Recording
from goalflow_viz.replan import Replan

# Rerun's memory sink has no writer thread that can die, so this bounds only a stuck batcher, never a disk.
FLUSH_TIMEOUT_S = 300.0

RecordingFactory = Callable[[str], Recording]


class RerunSink:
    """One scene's live recording as a view of the page's re-plans (`on_replan`), on the worker thread."""

    latency_stage = None  # it stamps its own `rerun` stage, and `total`, before it logs the latency

    def __init__(self, rec: Recording) -> None:
        self.rec = rec
        self._logged_edits: SceneEdits | None = None  # the what-if edits of the scene version logged last (None: none)

    def on_replan(self, replan: Replan) -> None:
        """The first re-plan brings the scene's streams; each later one only its plan, at its own index, and the
        scene's streams again at that index when it was planned on another version of the scene (a what-if edit,
        or the logged scene after one)."""
        first = self._logged_edits is None
        again = not first and replan.edits != self._logged_edits
        log_replan(self.rec, replan, with_scene=first or again, live=True, scene_replan=replan.index if again else None)
        self._logged_edits = replan.edits

    def flush(self, timeout_s: float = 5.0) -> None:
        self.rec.flush(timeout_sec=timeout_s)


def new_recording(recording_id: str | None = None, *, send_properties: bool = True) -> Recording:
    """A recording of this application that is not connected anywhere yet."""
    return rr.RecordingStream(paths.APPLICATION_ID, recording_id=recording_id, send_properties=send_properties)


def spawn_viewer(rec: Recording, grpc_port: int, executable: str | None) -> None:
    """Start the native viewer listening on `grpc_port` and stream `rec` to it (needs a display)."""
    rr.spawn(port=grpc_port, connect=False, executable_path=executable, recording=rec)
    rec.connect_grpc(f"rerun+http://127.0.0.1:{grpc_port}/proxy")


def grpc_recording_factory(grpc_uri: str) -> RecordingFactory:
    """Per-token recordings streaming into one gRPC server (the viewer lists them side by side; the orchestrator
    sends the blueprint and the recording name)."""

    def make(token: str) -> Recording:
        rec = new_recording(f"interactive-{token}")
        rec.connect_grpc(grpc_uri)
        return rec

    return make


def write_recording_bytes(path: Path, data: bytes) -> Path:
    """Write finished `.rrd` bytes to `path` atomically; any OS failure (full disk, read-only) is an OutputError.

    Temps that dead processes left for this name are removed first.
    """
    path = Path(path)
    remove_stale_temps(path.parent, path.name)
    try:
        return atomic_write_bytes(path, data, sync=True)
    except OSError as exc:
        raise OutputError(describe_write_error(path, exc)) from exc


@contextmanager
def memory_recording(recording_id: str | None = None, *, what: str = "the recording",
                     send_properties: bool = True) -> Iterator[tuple[Recording, list[bytes]]]:
    """A recording kept in memory: (recording, a list that holds its bytes once the block ends without error).

    Why not `rr.FileSink`: when its writer thread dies (disk full), Rerun 0.41's `flush` waits for ever. Owning the
    bytes turns a full disk into an ordinary OSError from our own write.
    """
    rec = new_recording(recording_id, send_properties=send_properties)
    # A finished file has the recording's own timelines (frame, timestamp, denoise_step, replan); Rerun's automatic
    # `log_time` (when each row was logged, within a second of the file's start) would add a column to every chunk
    # and to the footer's manifest, ~1.5 % of a demo scene's file.
    rec.set_log_time_enabled(False)
    stream = rec.binary_stream()
    out: list[bytes] = []
    try:
        yield rec, out
        try:
            data = stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:  # Rerun's flush timeout; no disk is involved yet
            raise OutputError(f"Rerun did not finish encoding {what} within {FLUSH_TIMEOUT_S:.0f} s ({exc}); "
                              "nothing was written, try again") from exc
        if not data:
            raise OutputError(f"{what} came out empty (Rerun produced no bytes); nothing was written")
        out.append(data)
    finally:
        rec.disconnect()
        stream.read(flush=False)  # drop what an interrupted or failed recording left: unread bytes make Rerun warn


@contextmanager
def atomic_rrd(path: Path, recording_id: str | None = None) -> Iterator[Recording]:
    """A recording kept in memory; on success its bytes are written to `path` (temp file + rename). Nothing reaches
    the disk if logging fails."""
    path = Path(path)
    with memory_recording(recording_id, what=f"the recording for {path}") as (rec, data):
        yield rec
    write_recording_bytes(path, data[0])


def write_replan(replan: Replan, path: Path, recording_id: str | None = None) -> Path:
    """One re-plan as a finished `.rrd` file at `path` (temp file + rename)."""
    with atomic_rrd(path, recording_id) as rec:
        log_replan(rec, replan)
    return Path(path)


def snapshot_rrd(replan: Replan) -> bytes:
    """The .rrd bytes of one scene and one re-plan, with the same scores, reference, summary and latency as the
    page showed: a self-contained snapshot of the page's state."""
    recording_id = f"{replan.token}-replan{replan.index}"
    with memory_recording(recording_id, what="the page's snapshot", send_properties=False) as (rec, data):
        log_replan(rec, replan)
    return data[0]
