"""Atomic file writes: every file the data layer produces is written to a temp path in the same folder, then renamed.

Temp names carry the writer's process id (`.NAME.pidPID.RANDOM.tmp`), so a temp left by a process that died
(kill -9, power loss) can be told apart from one a live process is still writing, and removed later.
"""

from __future__ import annotations

import errno
import os
import re
import tempfile
from collections.abc import Callable
from fnmatch import fnmatch
from pathlib import Path
from typing import BinaryIO

from goalflow_core.errors import OutputError

# `.NAME.pidPID.RANDOM.tmp` (this module) and `.NAME.PID.tmp` (recordings written before temp names carried "pid").
# The RANDOM part is required in the first form, so a NAME that itself ends in ".pidN" cannot be misread.
_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.pid(?P<pid>\d+)\.[A-Za-z0-9_]+\.tmp$")
_OLD_TEMP_NAME = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.tmp$")


def _process_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# mkstemp creates 0600 files; the final file gets the mode a plain open() would give it (0666 & ~umask), so shared
# recordings and checkpoints stay readable. Read once, at import, before any thread could race the two calls.
_FILE_MODE = 0o666 & ~_process_umask()


def _mkstemp_next_to(path: Path) -> tuple[int, str]:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.pid{os.getpid()}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, _FILE_MODE)
    return fd, tmp


def atomic_write(path: str | Path, write: Callable[[BinaryIO], object], sync: bool = False) -> Path:
    """Call `write(handle)` on a temp file in `path`'s folder, then rename it to `path`. Creates parent folders.

    An interrupted or failing write leaves no file under the final name (and removes its temp file). `sync=True`
    also fsyncs before the rename: file systems with delayed allocation report a full disk only there.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _mkstemp_next_to(path)
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            if sync:
                handle.flush()
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | Path, data: bytes, sync: bool = False) -> Path:
    """Write `data` to `path` atomically (see `atomic_write`)."""
    return atomic_write(path, lambda handle: handle.write(data), sync)


def temp_path_for(path: Path) -> Path:
    """A unique temp path next to `path` (for writers, such as sqlite3, that need a file name, not bytes)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _mkstemp_next_to(path)
    os.close(fd)
    Path(tmp).unlink()
    return Path(tmp)


def temp_owner(temp: Path) -> tuple[str, int] | None:
    """(final file name, writer pid) of a temp name this module (or an older recording writer) makes; else None."""
    match = _TEMP_NAME.match(temp.name) or _OLD_TEMP_NAME.match(temp.name)
    return None if match is None else (match["name"], int(match["pid"]))


def process_alive(pid: int) -> bool:
    """Whether a process with this id exists (signal 0 probes without sending anything)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    except OSError as exc:
        return exc.errno != errno.ESRCH
    return True


def remove_stale_temps(folder: str | Path, name_pattern: str = "*") -> list[Path]:
    """Remove the temp files in `folder` for final names matching `name_pattern` whose writer process is dead.

    Temps of live processes (this one included) are left alone: they may be mid-write. Returns what was removed.
    A missing or unreadable folder has nothing to clean.
    """
    removed = []
    try:
        candidates = list(Path(folder).glob(".*.tmp"))
    except OSError:
        return removed
    for temp in candidates:
        owner = temp_owner(temp)
        if owner is None or not fnmatch(owner[0], name_pattern):
            continue
        name, pid = owner
        if pid == os.getpid() or process_alive(pid):
            continue
        try:
            temp.unlink()
        except FileNotFoundError:  # another process cleaned it first
            continue
        except OSError:  # read-only folder: nothing we can do here, and the write itself will say so
            continue
        removed.append(temp)
    return removed


def describe_write_error(path: str | Path, exc: OSError) -> str:
    """One line for a failed write of `path`: what went wrong and what to do."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"cannot write {path}: no space left on the device (or quota exceeded); free some space or write " \
               "somewhere else"
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        reason = "read-only file system" if exc.errno == errno.EROFS else "permission denied"
        return f"cannot write {path}: {reason}; choose a folder you can write to"
    if isinstance(exc, IsADirectoryError):
        return f"cannot write {path}: a folder of that name is in the way; choose another file name"
    return f"cannot write {path}: {exc.strerror or exc}"


def is_disk_full(exc: BaseException) -> bool:
    """Whether `exc` (or what caused it) is a full disk or an exhausted quota: every later write would fail too."""
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        exc = exc.__cause__
    return False


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(path.anchor or ".")


def _check_can_create_in(folder: Path, flag: str, target: Path) -> None:
    """Create and remove a probe file in `folder`: the only test that sees read-only mounts, ACLs and root squash."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise OutputError(f"{flag} {target}: {describe_write_error(folder, exc).removeprefix('cannot write ')}") \
            from exc
    os.close(fd)
    Path(probe).unlink(missing_ok=True)


def check_output_file(path: str | Path, flag: str) -> None:
    """Refuse, before any work, an output file that could not be written: a folder in its place, a file where a
    parent folder should be, or a folder that cannot be written (checked by creating a probe file)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag} {path} is a folder; give a file name, e.g. {flag} {path / 'scene.rrd'}")
    existing = _nearest_existing(path.parent)
    if not existing.is_dir():
        raise OutputError(f"{flag} {path}: {existing} is a file, not a folder; choose another path")
    _check_can_create_in(existing, flag, path)


def check_output_folder(folder: str | Path, flag: str) -> None:
    """Refuse, before any work, an output folder that is a file or cannot be written (see `check_output_file`)."""
    folder = Path(folder)
    existing = _nearest_existing(folder)
    if not existing.is_dir():
        what = f"{flag} {folder} is" if existing == folder else f"{flag} {folder}: {existing} is"
        raise OutputError(f"{what} a file, not a folder; choose another folder")
    _check_can_create_in(existing, flag, folder)
