"""The latest-wins slot and the single re-plan worker: coalescing, ordering, failures, shutdown, thread-local time."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from goalflow_viz.interactive.worker import LatestWinsSlot, ReplanWorker, SlotClosedError


def test_slot_keeps_only_the_latest_item_and_reports_replacement() -> None:
    slot: LatestWinsSlot[int] = LatestWinsSlot()
    assert slot.put(1) is False
    assert slot.put(2) is True
    assert slot.put(3) is True
    assert slot.take(timeout=0) == 3
    assert slot.take(timeout=0.01) is None
    slot.close()
    try:
        slot.take(timeout=0)
        raise AssertionError("take on a closed empty slot must raise")
    except SlotClosedError:
        pass
    assert slot.put(4) is False and not slot.pending


def test_burst_while_busy_runs_first_and_last_only() -> None:
    release = threading.Event()
    handled: list[int] = []

    def handle(request: int) -> None:
        if request == 0:
            release.wait(5)
        handled.append(request)

    with ReplanWorker(handle) as worker:
        worker.submit(0)
        assert _wait_until(lambda: worker.busy)
        for value in range(1, 51):
            worker.submit(value)
        assert worker.pending
        release.set()
        assert worker.wait_idle(5)
        stats = worker.stats
    assert handled == [0, 50]
    assert (stats.submitted, stats.handled, stats.coalesced) == (51, 2, 49)


def test_a_failing_handler_clears_busy_reports_and_keeps_serving() -> None:
    errors: list[tuple[object, str]] = []

    def handle(request: str) -> None:
        if request == "bad":
            raise ValueError("planner exploded")
        handled.append(request)

    handled: list[str] = []
    with ReplanWorker(handle, on_error=lambda r, e: errors.append((r, str(e)))) as worker:
        worker.submit("bad")
        assert worker.wait_idle(5)
        assert not worker.busy
        worker.submit("good")
        assert worker.wait_idle(5)
        stats = worker.stats
    assert errors == [("bad", "planner exploded")]
    assert handled == ["good"]
    assert stats.failed == 1 and stats.last_error == "ValueError: planner exploded"


def test_tasks_run_in_order_on_the_worker_thread_between_requests() -> None:
    seen: list[tuple[str, str]] = []
    worker: ReplanWorker[str] = ReplanWorker(lambda r: seen.append(("request", threading.current_thread().name)),
                                             name="replan-under-test")
    with worker:
        for name in ("a", "b", "c"):
            worker.run_task(lambda n=name: seen.append((n, threading.current_thread().name)))
        worker.submit("x")
        assert worker.wait_idle(5)
        assert worker.stats.tasks_run == 3
    assert [s[0] for s in seen] == ["a", "b", "c", "request"]
    assert {s[1] for s in seen} == {"replan-under-test"}


def test_stop_joins_and_ignores_later_work() -> None:
    handled: list[int] = []
    worker = ReplanWorker(handled.append).start()
    worker.submit(1)
    assert worker.wait_idle(5)
    worker.stop()
    assert not worker._thread.is_alive()
    worker.submit(2)
    worker.run_task(lambda: handled.append(99))
    assert handled == [1] and worker.stats.submitted == 1


def test_time_set_on_the_worker_thread_tags_its_logs(tmp_path: Path) -> None:
    rec = rr.RecordingStream("unit_replan_worker", recording_id="worker", send_properties=False)
    stream = rec.binary_stream()
    rec.set_time("frame", sequence=7)  # main-thread time: thread-local, must not leak into the worker's logs

    def handle(index: int) -> None:
        rec.reset_time()
        rec.set_time("replan", sequence=index)
        rec.log("/replan/value", rr.Scalars(float(index) * 0.5))

    with ReplanWorker(handle) as worker:
        for index in (1, 2, 3):
            worker.submit(index)
            assert worker.wait_idle(5)
    path = tmp_path / "worker.rrd"
    path.write_bytes(stream.read(flush=True) or b"")
    chunks = RrdReader(str(path)).store().stream().filter(content="/replan/value").to_chunks()
    batches = [c.to_record_batch() for c in chunks]
    replans = [v for b in batches for v in b.column("replan").to_pylist()]
    values = [v[0] for b in batches for v in b.column("Scalars:scalars").to_pylist()]
    assert replans == [1, 2, 3]
    assert np.allclose(values, [0.5, 1.0, 1.5])
    assert all("frame" not in b.schema.names for b in batches)


def _wait_until(predicate, timeout: float = 5.0) -> bool:  # noqa: ANN001
    event = threading.Event()
    for _ in range(int(timeout / 0.01)):
        if predicate():
            return True
        event.wait(0.01)
    return predicate()


def test_on_idle_runs_on_the_worker_thread_only_while_nothing_is_pending() -> None:
    """The thread policy reads the machine between re-plans: never during one, never blocking a submit."""
    busy = threading.Event()
    release = threading.Event()
    calls: list[tuple[bool, bool]] = []  # (on the worker thread, during a request)

    def handle(_request: int) -> None:
        busy.set()
        release.wait(5)
        busy.clear()

    worker: ReplanWorker[int] = ReplanWorker(handle, on_idle=lambda: calls.append(
        (worker.on_worker_thread, busy.is_set())), idle_interval_s=0.01)
    with worker:
        threading.Event().wait(0.1)
        idle_calls = len(calls)
        worker.submit(1)
        assert busy.wait(5)
        threading.Event().wait(0.1)  # a request is running: no reading
        assert len(calls) == idle_calls
        release.set()
        assert worker.wait_idle(5)
        threading.Event().wait(0.1)
    assert idle_calls >= 3 and len(calls) > idle_calls
    assert all(on_worker and not during for on_worker, during in calls)
