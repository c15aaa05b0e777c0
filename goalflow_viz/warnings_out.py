"""Warnings a user must see on stderr: what degrades a scene but still lets it load (a missing or undecodable
camera, a missing map and why, frame tokens shared by two logs).

Library code (goalflow_core) never prints; it returns or records the reason. The CLI side calls `warn` with that
reason, so the same line reaches the terminal and, where a recording is written, the recording's log.
"""

from __future__ import annotations

import sys
from typing import TextIO

PREFIX = "warning: "


def warning_line(message: str) -> str:
    """The one line printed for `message` (its first line only, so a multi-line reason cannot flood stderr)."""
    first = str(message).strip().splitlines()[0] if str(message).strip() else "(no details)"
    return PREFIX + first


def warn(message: str, stream: TextIO | None = None) -> None:
    """Print `warning: <message>` as one line on stderr (or `stream`)."""
    out = sys.stderr if stream is None else stream
    out.write(warning_line(message) + "\n")
    out.flush()
