"""The ports goalflow-viz listens on: the defaults, declared once, and how a taken port is handled."""

from __future__ import annotations

import socket
from collections.abc import Sequence

from goalflow_core.errors import PortInUse

DEFAULT_VISER_PORT = 8080  # the Viser control page
DEFAULT_GRPC_PORT = 9876  # Rerun's gRPC stream (Rerun's own default)
DEFAULT_WEB_PORT = 9090  # Rerun's web viewer (Rerun's own default)


def pick_port(preferred: int, host: str = "127.0.0.1", attempts: int = 100) -> int:
    """`preferred` if free, else the next free port above it; 0 asks the OS for any free port."""
    candidates: Sequence[int] = [0] if preferred == 0 else range(preferred, min(preferred + attempts, 65536))
    for port in candidates:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind((host, port))
            except OSError:
                continue
            return int(sock.getsockname()[1])
    raise PortInUse(f"no free port in {preferred}..{preferred + attempts - 1} on {host}; pass another --port")


def check_port_free(port: int, what: str, flag: str, host: str = "127.0.0.1") -> None:
    """PortInUse (one line) when something already listens on `host:port`."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError:
            message = f"port {port} ({what}) is already in use; pass {flag} N or stop the process on it"
            raise PortInUse(message) from None
