"""The local backend: every item reported once, a bad item reported and skipped, a full disk stopping the batch
with the rest listed as not attempted, a failed setup stopping it too, a dead worker's chunk retried once, and
workers that die with a killed driver."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from contextlib import suppress
from pathlib import Path

import pytest

from goalflow_core.batch import LocalPool, RayNotInstalled, default_chunk_size, make_backend
from goalflow_core.batch.local import UNWIND_LIMIT_S
from goalflow_core.batch.outcome import split_chunks
from goalflow_core.data.fileio import process_alive
from goalflow_core.errors import InvalidParameter
from tests.batch.workers import FakeSetup

ITEMS = [f"t{i}" for i in range(8)]
REPO = Path(__file__).resolve().parents[2]


def by_item(outcomes):
    assert len(outcomes) == len({o.item for o in outcomes}), "an item was reported twice"
    return {o.item: o for o in outcomes}


@pytest.mark.parametrize("workers", [1, 2])
def test_bad_item_is_reported_and_the_batch_goes_on(workers):
    outcomes = by_item(list(LocalPool(workers).run(FakeSetup(fail=frozenset({"t2"})), ITEMS, chunk_size=3)))
    assert set(outcomes) == set(ITEMS)
    assert outcomes["t2"].error == "ValueError: bad item t2" and outcomes["t2"].value is None
    assert all(o.ok and o.value[0] == o.item for item, o in outcomes.items() if item != "t2")
    pids = {o.value[1] for o in outcomes.values() if o.ok}
    assert len(pids) == workers  # one process (this one) or two workers


@pytest.mark.parametrize("workers", [1, 2])
def test_full_disk_stops_the_batch(workers):
    outcomes = list(LocalPool(workers).run(FakeSetup(disk_full=frozenset({"t1"})), ITEMS, chunk_size=2))
    found = by_item(outcomes)
    assert set(found) == set(ITEMS) and found["t1"].fatal and "No space left" in found["t1"].error
    skipped = [o for o in outcomes if o.error and o.error.startswith("not attempted")]
    assert all(o.error.startswith("not attempted: the batch stopped at t1") for o in skipped)
    if workers == 1:  # with two, the other worker may have finished every other chunk before the stop
        assert skipped and outcomes[-1] is skipped[-1]


def test_failed_setup_stops_the_batch():
    outcomes = by_item(list(LocalPool(2).run(FakeSetup(broken=True), ITEMS, chunk_size=2)))
    assert set(outcomes) == set(ITEMS) and not any(o.ok for o in outcomes.values())
    assert "worker setup failed: RuntimeError: cannot load the model" in outcomes["t0"].error


def test_a_dead_worker_loses_only_its_chunk_which_is_retried_once(tmp_path):
    setup = FakeSetup(die_once=frozenset({"t4"}), die_always=frozenset({"t7"}), marker_dir=tmp_path)
    outcomes = by_item(list(LocalPool(2).run(setup, ITEMS, chunk_size=2)))
    assert set(outcomes) == set(ITEMS)
    assert (tmp_path / "died-t4").is_file()  # the first attempt did die
    assert outcomes["t4"].ok and outcomes["t4"].attempt == 2  # retried on a fresh worker
    assert outcomes["t5"].ok and outcomes["t5"].attempt == 2  # the rest of its chunk went with it
    assert all(outcomes[t].ok and outcomes[t].attempt == 1 for t in ("t0", "t1", "t2", "t3"))
    assert outcomes["t7"].error.startswith("worker died twice running this chunk") and outcomes["t7"].attempt == 2
    assert outcomes["t6"].ok  # reported before its worker died: not run again


def test_chunks_and_backend_choice():
    assert split_chunks(ITEMS, 3) == [ITEMS[:3], ITEMS[3:6], ITEMS[6:]]
    assert default_chunk_size(12_000, 8) == 16 and default_chunk_size(8, 2) == 1 and default_chunk_size(0, 2) == 1
    assert make_backend().name == "in-process" and make_backend(3).name == "local pool (3 workers)"
    with pytest.raises(InvalidParameter, match="--workers must be at least 1"):
        make_backend(0)


DRIVER = textwrap.dedent("""
    import sys
    from pathlib import Path
    from goalflow_core.batch import LocalPool
    from tests.batch.workers import FakeSetup, RerunSetup

    if __name__ == "__main__":
        for _ in LocalPool(2).run(FakeSetup(marker_dir=Path(sys.argv[1]), sleep_s=120.0), ["a", "b"], 1):
            pass
""")


def test_workers_die_with_a_killed_driver(tmp_path):
    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    driver = subprocess.Popen([sys.executable, str(script), str(tmp_path)], cwd=REPO,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("pid-*"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        pids = [int(p.name.removeprefix("pid-")) for p in tmp_path.glob("pid-*")]
        assert len(pids) == 2, "the workers did not start"
    finally:
        driver.kill()  # SIGKILL: no cleanup code runs in the driver
        driver.wait()
    deadline = time.monotonic() + 15
    while any(process_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(process_alive(pid) for pid in pids)


QUIET_DRIVER = textwrap.dedent("""
    import sys
    import threading
    import time
    from pathlib import Path
    from goalflow_core.batch import LocalPool
    from tests.batch.workers import RerunSetup

    if __name__ == "__main__":
        threading.stack_size(256 * 1024)
        for _ in range(32):  # idle threads, as a real driver has (torch, BLAS, Rerun)
            threading.Thread(target=time.sleep, args=(600,), daemon=True).start()
        setup = RerunSetup(Path(sys.argv[1]), Path(sys.argv[2]))
        for _ in LocalPool(2).run(setup, [f"t{i}" for i in range(4)], 1):
            pass
""")


def test_workers_of_a_killed_driver_end_silently(tmp_path):
    """Workers whose driver got kill -9 print nothing on the terminal they share with it (no `Exception ignored in
    atexit callback: <function rerun_shutdown ...> SystemExit: 143`), however many SIGTERMs they get: Linux sends
    the parent-death signal again each time another thread of the dead driver exits, at moments a test cannot
    choose, so the test sends more until the workers are gone. The files they were writing leave no trace."""
    script = tmp_path / "driver.py"
    script.write_text(QUIET_DRIVER)
    markers, out = tmp_path / "markers", tmp_path / "out"
    markers.mkdir()
    out.mkdir()
    stderr_path = tmp_path / "stderr.txt"
    with stderr_path.open("wb") as stderr:  # the workers inherit it
        driver = subprocess.Popen([sys.executable, str(script), str(markers), str(out)], cwd=REPO,
                                  stderr=stderr, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + 60
        while len(list(markers.glob("pid-*"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        pids = [int(p.name.removeprefix("pid-")) for p in markers.glob("pid-*")]
        assert len(pids) == 2, "the workers did not start"
        time.sleep(0.3)  # both are logging to Rerun, into their temp files
        assert len(list(out.glob(".*.tmp"))) == 2
    finally:
        driver.kill()
        driver.wait()
    deadline = time.monotonic() + 15
    while any(process_alive(pid) for pid in pids) and time.monotonic() < deadline:
        for pid in pids:
            with suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
        time.sleep(0.002)
    assert not any(process_alive(pid) for pid in pids)
    assert list(out.iterdir()) == []  # neither a half recording nor its temp file
    printed = stderr_path.read_text(errors="replace")
    assert not any(bad in printed for bad in ("Exception ignored", "Traceback", "SystemExit", "Error")), printed


HANGING_DRIVER = textwrap.dedent("""
    import sys
    from pathlib import Path
    from goalflow_core.batch import LocalPool
    from tests.batch.workers import HangingCleanupSetup

    if __name__ == "__main__":
        for _ in LocalPool(2).run(HangingCleanupSetup(Path(sys.argv[1])), ["a", "b"], 1):
            pass
""")


def test_a_worker_whose_clean_up_hangs_still_dies_with_its_killed_driver(tmp_path):
    """Later SIGTERMs do not break into a worker's clean-up, so one that hangs is ended after UNWIND_LIMIT_S."""
    script = tmp_path / "driver.py"
    script.write_text(HANGING_DRIVER)
    driver = subprocess.Popen([sys.executable, str(script), str(tmp_path)], cwd=REPO,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("pid-*"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        pids = [int(p.name.removeprefix("pid-")) for p in tmp_path.glob("pid-*")]
        assert len(pids) == 2, "the workers did not start"
    finally:
        driver.kill()
        driver.wait()
    deadline = time.monotonic() + UNWIND_LIMIT_S + 10
    while any(process_alive(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(process_alive(pid) for pid in pids)


def test_ray_missing_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(RayNotInstalled, match=r"^--ray needs Ray, which is not installed; install it with `pip "
                                              r"install -e \.\[cluster\]`"):
        make_backend(2, "auto")
