"""Rerun's gRPC stream and web viewer, served by the `rerun` binary that ships in the rerun-sdk wheel.

The SDK's own `serve_web_viewer` has no bind address (it listens on every interface) and its `serve_grpc` hangs the
server off one recording (which the viewer then lists as an empty source). `rerun --serve-web --bind HOST` serves
both on HOST, buffers at most `--server-memory-limit` for late viewers (oldest data dropped first, static data
kept), and every recording connects to it as a client.

The printed URL asks the bundled web viewer not to fetch Rerun's online examples manifest (an empty inline one) and
not to restore a layout saved by an earlier visit (so the designed blueprint is the one shown). What the page
still asks of the network, and Rerun offers no switch for, is listed in README "Interactive session".
"""

from __future__ import annotations

import atexit
import ctypes
import ipaddress
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO
from urllib.parse import quote

from goalflow_core.errors import GoalflowError, PortInUse
from goalflow_viz.ports import pick_port

# The newest data a late viewer can still replay: a re-plan is ~0.2 MB, so this holds thousands of them.
SERVER_MEMORY_LIMIT = "512MiB"
START_TIMEOUT_S = 30.0
# The welcome screen's examples come from Rerun's site; an empty inline manifest keeps the page offline.
_EMPTY_MANIFEST = "data:application/json,[]"


def rerun_executable() -> str | None:
    """The `rerun` viewer binary: on PATH, else next to this interpreter (an un-activated venv)."""
    found = shutil.which("rerun")
    if found:
        return found
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.is_file() else None


def rerun_binary() -> str | None:
    """The native `rerun` binary inside the rerun-sdk wheel. The `rerun` on PATH is a Python launcher that runs it
    as a child, which would outlive a terminated launcher."""
    import rerun_cli

    folder = Path(rerun_cli.__file__).parent
    for candidate in (folder / "Rerun.app" / "Contents" / "MacOS" / "Rerun", folder / "rerun", folder / "rerun.exe"):
        if candidate.is_file():
            return str(candidate)
    return None


def is_loopback(host: str) -> bool:
    """Whether `host` (an address or a name) only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host: str) -> str | None:
    """The warning to print when the servers listen beyond this machine (None for a loopback host)."""
    if is_loopback(host):
        return None
    return (f"--host {host} is not a loopback address: anyone who can reach this machine can open the viewer and "
            "drive the planner (nothing asks for a password)")


def url_host(host: str) -> str:
    """The host name to put in a printed URL: a wildcard bind is reached through this machine's name."""
    try:
        if ipaddress.ip_address(host).is_unspecified:
            return socket.gethostname()
    except ValueError:
        pass
    return host


def grpc_uri(host: str, port: int) -> str:
    return f"rerun+http://{url_host(host)}:{port}/proxy"


def web_viewer_url(web_port: int, grpc: str, host: str = "127.0.0.1") -> str:
    """The web viewer's page, connected to the gRPC stream `grpc`, offline-friendly (see the module doc)."""
    return (f"http://{url_host(host)}:{web_port}/?url={quote(grpc, safe='')}"
            f"&persist=0&manifest_url={quote(_EMPTY_MANIFEST, safe=':/,')}")


def ssh_hint(*ports: int) -> str:
    """How to reach the servers from another machine over SSH."""
    forwards = " ".join(f"-L {port}:localhost:{port}" for port in ports)
    return f"(remote machine: ssh {forwards} HOST, then open the URL locally)"


@dataclass
class RerunServer:
    """A running `rerun --serve-web`: `grpc_uri` for recordings to connect to, `web_url` for the browser."""

    process: subprocess.Popen[bytes]
    host: str
    grpc_port: int
    web_port: int

    @property
    def grpc_uri(self) -> str:
        return grpc_uri(self.host, self.grpc_port)

    @property
    def web_url(self) -> str:
        return web_viewer_url(self.web_port, self.grpc_uri, self.host)

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the server process (terminate, then kill if it lingers)."""
        if self.process.poll() is not None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=timeout_s)


def _accepts(host: str, port: int) -> bool:
    connect_host = "127.0.0.1" if host in ("0.0.0.0", "") else ("::1" if host == "::" else host)
    try:
        with socket.create_connection((connect_host, port), timeout=0.5):
            return True
    except OSError:
        return False


def start_rerun_server(
    host: str = "127.0.0.1", grpc_port: int = 0, web_port: int = 0, *,
    memory_limit: str = SERVER_MEMORY_LIMIT, exact_ports: bool = False,
) -> RerunServer:
    """Start `rerun --serve-web` on `host` and wait until both ports accept connections.

    Ports: 0 = any free port; otherwise that port, or (unless `exact_ports`) the next free one. The returned
    server knows the real ports. PortInUse / GoalflowError (one line) when it cannot start.
    """
    executable = rerun_binary()
    if executable is None:
        raise GoalflowError("the `rerun` binary of rerun-sdk (rerun_cli/rerun) was not found; reinstall rerun-sdk")
    chosen_grpc = pick_port(grpc_port, host, attempts=1 if exact_ports else 100)
    chosen_web = pick_port(web_port, host, attempts=1 if exact_ports else 100)
    if chosen_web == chosen_grpc:  # two "any free port" picks can coincide once the first socket is closed
        chosen_web = pick_port(0, host)
    command = [executable, "--serve-web", "--bind", host, "--port", str(chosen_grpc),
               "--web-viewer-port", str(chosen_web), "--server-memory-limit", memory_limit]
    # The server's log goes to a file, not a pipe: nothing reads it once the server runs, and a full pipe would
    # block it. The file is only read back to explain a failed start.
    with tempfile.TemporaryFile() as log:
        # Its own session: a Ctrl-C in the terminal reaches only this process, which flushes the recordings into
        # the server before it stops it (`RerunServer.stop`), instead of the server dying under them.
        process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log,
                                   start_new_session=True, preexec_fn=_die_with_parent())
        server = RerunServer(process, host, chosen_grpc, chosen_web)
        _wait_until_listening(server, log)
    atexit.register(server.stop)  # also when the caller never reaches its own clean-up
    return server


def _die_with_parent() -> Callable[[], None] | None:
    """On Linux, a child set-up that ends the server when this process dies, however it dies (a killed process
    runs no clean-up). The signal fires when the thread that started the server ends: start it from a thread that
    lives as long as the servers do."""
    if not sys.platform.startswith("linux"):
        return None
    libc = ctypes.CDLL(None, use_errno=True)  # looked up before the fork: the child only makes one call
    set_parent_death_signal = 1  # PR_SET_PDEATHSIG

    def arm() -> None:
        libc.prctl(set_parent_death_signal, signal.SIGTERM)

    return arm


def _last_line(log: IO[bytes]) -> str:
    log.seek(0)
    lines = [line for line in log.read().decode(errors="replace").splitlines() if line.strip()]
    return lines[-1].strip() if lines else ""


def _wait_until_listening(server: RerunServer, log: IO[bytes]) -> None:
    process, host, chosen_grpc, chosen_web = server.process, server.host, server.grpc_port, server.web_port
    deadline = time.monotonic() + START_TIMEOUT_S
    while not (_accepts(host, chosen_grpc) and _accepts(host, chosen_web)):
        if process.poll() is not None:
            last = _last_line(log) or f"exit code {process.returncode}"
            if "in use" in last.lower():
                raise PortInUse(f"Rerun's server could not take port {chosen_grpc} or {chosen_web} on {host}: "
                                f"{last}; pass other --grpc-port / --web-port")
            raise GoalflowError(f"Rerun's server did not start on {host}: {last}")
        if time.monotonic() > deadline:
            server.stop()
            raise GoalflowError(f"Rerun's server did not listen on {host}:{chosen_grpc} / {chosen_web} within "
                                f"{START_TIMEOUT_S:.0f} s")
        time.sleep(0.1)
