"""Writing recordings under faults, as a user meets them: a full disk (a small tmpfs in a private mount namespace),
a read-only folder, a folder in place of the --save file, Ctrl-C, stale temps of dead processes and a `record`
parent killed with SIGKILL. Each ends in one line and a non-zero exit, never a hang, a traceback or a partial file."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import rerun as rr

from goalflow_core.data.fileio import remove_stale_temps, temp_owner
from goalflow_viz.cli.app import INTERRUPTED_MESSAGE
from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.recording import sinks
from tests.data_fixtures import build_small_split
from tests.viz.scene_fixture import Recording, run_cli

FAST = ("--samples", "4", "--steps", "1", "--no-metrics")
HANG_GUARD_S = 240  # a hang fails the test instead of stalling the suite; not a timing assertion


def _split_flags(split_triple) -> list[str]:
    data_root, split, maps_root = split_triple
    return ["--data-root", str(data_root), "--maps-root", str(maps_root), "--split", split]


def _first_token(split_triple) -> str:
    data_root, split, maps_root = split_triple
    return open_dataset(DataSpec(data_root, maps_root, split)).dataset.tokens()[0]


def _cli_command(*args: str) -> str:
    return shlex.join([sys.executable, "-m", "goalflow_viz", *args])


def _namespace_mounts_available() -> str | None:
    """None when this process may mount in a private mount namespace (`unshare -m`), else the reason it may not."""
    try:
        probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                               capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare is not usable here ({exc})"
    if probe.returncode != 0:
        return f"cannot mount in a private mount namespace (needs CAP_SYS_ADMIN): {probe.stderr.strip()}"
    return None


NO_MOUNTS = _namespace_mounts_available()
needs_mounts = pytest.mark.skipif(NO_MOUNTS is not None, reason=f"disk-full / read-only tests skipped: {NO_MOUNTS}")


def _in_private_mount(setup: str, command: str, folder: Path) -> subprocess.CompletedProcess:
    """Run `command` after `setup` (mounts on `folder`) in a private mount namespace; the mount vanishes with it.
    The listing of `folder` after the command is printed on a last stdout line `LEFT:...`."""
    script = f"{setup} && {{ {command}; rc=$?; echo \"LEFT:$(ls -A {shlex.quote(str(folder))} | tr '\\n' ' ')\"; " \
             "exit $rc; }"
    return subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True,
                          timeout=HANG_GUARD_S)


def _left_over(stdout: str) -> str:
    lines = [line for line in stdout.splitlines() if line.startswith("LEFT:")]
    assert lines, stdout
    return lines[-1].removeprefix("LEFT:").strip()


def _tmpfs(folder: Path, size: str) -> str:
    return f"mount -t tmpfs -o size={size} tmpfs {shlex.quote(str(folder))}"


# --- a full disk ------------------------------------------------------------------------------------------------


@needs_mounts
def test_disk_full_during_scene_save_is_one_line_not_a_hang(small_split, tmp_path):
    folder = tmp_path / "full"
    folder.mkdir()
    target = folder / "scene.rrd"
    # 16 kB holds the write probe but not a recording of a scene with eight camera images
    done = _in_private_mount(_tmpfs(folder, "16k"), _cli_command(
        "scene", _first_token(small_split), *_split_flags(small_split), *FAST, "--save", str(target)), folder)
    assert done.returncode == 10, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1] == (
        f"error: cannot write {target}: no space left on the device (or quota exceeded); free some space or write "
        "somewhere else")
    assert _left_over(done.stdout) == ""  # no partial recording, no temp


@needs_mounts
def test_disk_full_during_record_stops_the_batch_with_a_summary(tmp_path):
    info = build_small_split(tmp_path / "split", num_logs=4)  # 3 scenes
    out = tmp_path / "full"
    out.mkdir()
    done = _in_private_mount(_tmpfs(out, "16k"), _cli_command(
        "record", "--all", "--data-root", str(info.data_root), "--maps-root", str(info.maps_root), "--split",
        info.split, "--out", str(out), *FAST), out)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert "wrote 0/3 recordings" in done.stdout
    first = [line for line in done.stdout.splitlines() if "OutputError: cannot write" in line]
    assert len(first) == 1 and "no space left on the device" in first[0]
    assert done.stdout.count("not recorded: the disk is full") == 2  # the rest is not even attempted
    assert _left_over(done.stdout) == ""


@needs_mounts
def test_save_into_a_read_only_folder_is_refused_before_loading(small_split, tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    target = folder / "scene.rrd"
    q = shlex.quote(str(folder))
    # a data root that does not exist: the output check must come first, before the split is even opened
    done = _in_private_mount(f"mount --bind {q} {q} && mount -o remount,bind,ro {q}", _cli_command(
        "scene", "--data-root", str(tmp_path / "no-such-root"), "--save", str(target)), folder)
    assert done.returncode == 10, done.stderr
    assert done.stderr.strip() == (
        f"error: --save {target}: {folder}: read-only file system; choose a folder you can write to")
    assert _left_over(done.stdout) == ""


@needs_mounts
def test_record_into_a_read_only_folder_is_refused_before_loading(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    q = shlex.quote(str(folder))
    done = _in_private_mount(f"mount --bind {q} {q} && mount -o remount,bind,ro {q}", _cli_command(
        "record", "--all", "--data-root", str(tmp_path / "no-such-root"), "--out", str(folder / "recs")), folder)
    assert done.returncode == 10, done.stderr
    assert done.stderr.strip() == (
        f"error: --out {folder / 'recs'}: {folder}: read-only file system; choose a folder you can write to")


# --- a folder or a file in the way ------------------------------------------------------------------------------


def test_save_onto_an_existing_folder_is_refused_up_front(monkeypatch, capsys, tmp_path):
    target = tmp_path / "taken.rrd"
    target.mkdir()
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(tmp_path / "no-such-root"),
                           "--save", str(target))
    assert code == 10
    assert err.strip() == f"error: --save {target} is a folder; give a file name, e.g. --save {target / 'scene.rrd'}"
    assert list(target.iterdir()) == []


def test_save_under_a_file_is_refused_up_front(monkeypatch, capsys, tmp_path):
    blocker = tmp_path / "notes.txt"
    blocker.write_text("a file, not a folder")
    target = blocker / "scene.rrd"
    code, _, err = run_cli(monkeypatch, capsys, "scene", "--data-root", str(tmp_path / "no-such-root"),
                           "--save", str(target))
    assert code == 10
    assert err.strip() == f"error: --save {target}: {blocker} is a file, not a folder; choose another path"


def test_record_out_that_is_a_file_is_refused_up_front(monkeypatch, capsys, tmp_path):
    out = tmp_path / "recordings"
    out.write_text("")
    code, _, err = run_cli(monkeypatch, capsys, "record", "--all", "--data-root", str(tmp_path / "no-such-root"),
                           "--out", str(out))
    assert code == 10
    assert err.strip() == f"error: --out {out} is a file, not a folder; choose another folder"


# --- Ctrl-C -----------------------------------------------------------------------------------------------------


def _interrupt_while_logging(monkeypatch):
    """Ctrl-C in the middle of logging a scene (after real data went into the recording)."""
    real_log = sinks.log_replan

    def log_then_interrupt(rec, *args, **kwargs):
        rec.log("interrupted_here", rr.TextLog("about to be interrupted"))
        raise KeyboardInterrupt

    monkeypatch.setattr(sinks, "log_replan", log_then_interrupt)
    return real_log


def test_ctrl_c_during_scene_save_says_interrupted_and_leaves_nothing(monkeypatch, capsys, small_split, tmp_path):
    _interrupt_while_logging(monkeypatch)
    target = tmp_path / "scene.rrd"
    code, _, err = run_cli(monkeypatch, capsys, "scene", *_split_flags(small_split), *FAST, "--save", str(target))
    assert code == 130
    assert err.strip().splitlines()[-1] == INTERRUPTED_MESSAGE
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_during_record_says_interrupted_and_leaves_nothing(monkeypatch, capsys, small_split, tmp_path):
    _interrupt_while_logging(monkeypatch)
    out = tmp_path / "recs"
    code, _, err = run_cli(monkeypatch, capsys, "record", "--all", *_split_flags(small_split), *FAST, "--out",
                           str(out))
    assert code == 130
    assert err.strip().splitlines()[-1] == INTERRUPTED_MESSAGE
    assert list(out.iterdir()) == []


def _workers_of(parent: psutil.Process) -> list[psutil.Process]:
    try:
        children = parent.children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    workers = []
    for child in children:
        try:
            if "spawn_main" in " ".join(child.cmdline()):
                workers.append(child)
        except psutil.NoSuchProcess:
            continue
    return workers


def _start_record_with_workers(info, out: Path) -> tuple[subprocess.Popen, list[psutil.Process]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "goalflow_viz", "record", "--all", "--workers", "2", "--data-root",
         str(info.data_root), "--maps-root", str(info.maps_root), "--split", info.split, "--out", str(out), *FAST],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    parent = psutil.Process(proc.pid)
    deadline = time.monotonic() + HANG_GUARD_S
    workers: list[psutil.Process] = []
    while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
        workers = _workers_of(parent)
    assert len(workers) == 2, f"workers never started: {proc.poll()}"
    return proc, workers


@pytest.fixture(scope="module")
def worker_split(tmp_path_factory):
    return build_small_split(tmp_path_factory.mktemp("worker_split"), num_logs=4)


def test_ctrl_c_during_record_with_workers_stops_them_without_tracebacks(worker_split, tmp_path):
    out = tmp_path / "recs"
    proc, workers = _start_record_with_workers(worker_split, out)
    os.killpg(proc.pid, signal.SIGINT)  # what the terminal does: the whole foreground group gets it
    try:
        _, stderr = proc.communicate(timeout=HANG_GUARD_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1] == INTERRUPTED_MESSAGE
    _, alive = psutil.wait_procs(workers, timeout=HANG_GUARD_S)
    assert alive == []
    assert not list(out.glob(".*.tmp"))


def test_workers_die_with_a_killed_record_parent(worker_split, tmp_path):
    out = tmp_path / "recs"
    proc, workers = _start_record_with_workers(worker_split, out)
    proc.kill()  # SIGKILL: the parent gets no chance to stop its workers
    proc.communicate(timeout=HANG_GUARD_S)
    _, alive = psutil.wait_procs(workers, timeout=HANG_GUARD_S)
    for orphan in alive:  # never leave them behind, even when the test fails
        orphan.kill()
    assert alive == [], "workers went on recording after their parent was killed"
    assert not list(out.glob(".*.tmp")) if out.exists() else True


ARMED_CHILD = """
import multiprocessing as mp, os, sys, time
from goalflow_core.batch.local import die_with_parent

def child(parent_pid, ready):
    die_with_parent(parent_pid)
    ready.put(os.getpid())
    time.sleep(600)

if __name__ == "__main__":
    context = mp.get_context("spawn")
    ready = context.Queue()
    context.Process(target=child, args=(os.getpid(), ready)).start()
    print(ready.get(), flush=True)
    time.sleep(600)
"""


def test_an_armed_worker_dies_when_its_parent_is_killed(tmp_path):
    # the worker is past start-up (the kernel's parent-death signal is armed), unlike a worker killed mid-import
    script = tmp_path / "parent.py"
    script.write_text(ARMED_CHILD)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=tmp_path,
                              start_new_session=True)
    try:
        worker = psutil.Process(int(parent.stdout.readline()))
        parent.kill()
        parent.wait(timeout=HANG_GUARD_S)
        _, alive = psutil.wait_procs([worker], timeout=HANG_GUARD_S)
    finally:
        if parent.poll() is None:
            parent.kill()
    for orphan in alive:
        orphan.kill()
    assert alive == []


# --- temps of dead processes ------------------------------------------------------------------------------------


def _dead_pid() -> int:
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


def test_temp_names_carry_their_writer():
    assert temp_owner(Path(".abc.rrd.4242.tmp")) == ("abc.rrd", 4242)  # the name older versions wrote
    assert temp_owner(Path(".abc.rrd.pid4242.x_9k2mq1.tmp")) == ("abc.rrd", 4242)
    assert temp_owner(Path(".abc.rrd.pid4242.12345678.tmp")) == ("abc.rrd", 4242)  # an all-digit random part
    assert temp_owner(Path(".x.pid7.rrd.pid4242.pid1234.tmp")) == ("x.pid7.rrd", 4242)
    assert temp_owner(Path("abc.rrd")) is None
    assert temp_owner(Path(".abc.rrd.tmp")) is None


def test_stale_temps_of_dead_processes_are_removed_live_ones_kept(tmp_path):
    dead = _dead_pid()
    stale_old = tmp_path / f".aaaa.rrd.{dead}.tmp"
    stale_new = tmp_path / f".bbbb.rrd.pid{dead}.k3j9x_2a.tmp"
    live = tmp_path / f".cccc.rrd.pid{os.getppid()}.k3j9x_2a.tmp"  # a live writer: maybe mid-write
    mine = tmp_path / f".dddd.rrd.pid{os.getpid()}.k3j9x_2a.tmp"
    other_kind = tmp_path / f".index.json.pid{dead}.k3j9x_2a.tmp"
    for path in (stale_old, stale_new, live, mine, other_kind):
        path.write_bytes(b"partial")
    removed = remove_stale_temps(tmp_path, "*.rrd")
    assert sorted(removed) == sorted([stale_old, stale_new])
    assert live.exists() and mine.exists() and other_kind.exists()


def test_record_cleans_temps_that_a_killed_record_left(monkeypatch, capsys, small_split, tmp_path):
    token = _first_token(small_split)
    out = tmp_path / "recs"
    out.mkdir()
    left_by_kill_9 = out / f".{token}.rrd.{_dead_pid()}.tmp"
    left_by_kill_9.write_bytes(b"RRF2 half a recording")
    code, stdout, _ = run_cli(monkeypatch, capsys, "record", token, *_split_flags(small_split), *FAST, "--out",
                              str(out))
    assert code == 0, stdout
    assert sorted(p.name for p in out.iterdir()) == [f"{token}.rrd"]
    assert Recording(out / f"{token}.rrd").properties()["token"] == token


def test_write_recording_bytes_replaces_and_cleans(tmp_path):
    target = tmp_path / "s.rrd"
    stale = tmp_path / f".s.rrd.pid{_dead_pid()}.abcdefgh.tmp"
    stale.write_bytes(b"x")
    sinks.write_recording_bytes(target, b"RRF2 first")
    sinks.write_recording_bytes(target, b"RRF2 second")
    assert target.read_bytes() == b"RRF2 second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.rrd"]
