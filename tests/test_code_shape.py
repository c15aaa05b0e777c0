"""The shape the viewer package keeps (issue 24): short functions, and Rerun called from the recording layer only.

A new stream is one `streams` function and one call in `recording.log_replan`; a module elsewhere that logs to Rerun
itself, or a function that grows past a screen, is how the middle layer came apart before.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

VIZ = Path(__file__).resolve().parents[1] / "goalflow_viz"
MAX_BODY_LINES = 60
# Rerun's API is called where streams are logged, layouts built and sinks set up; everything else hands them data.
RERUN_MODULES = frozenset({"recording/streams.py", "recording/blueprint.py", "recording/sinks.py",
                           "rerun_server.py"})


def _modules() -> list[Path]:
    return sorted(VIZ.rglob("*.py"))


def long_functions(path: Path, limit: int = MAX_BODY_LINES) -> list[str]:
    """'module:function (N lines)' for every function of `path` whose body, its signature aside, is longer."""
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            lines = node.end_lineno - node.body[0].lineno + 1
            if lines > limit:
                out.append(f"{path.relative_to(VIZ)}:{node.name} ({lines} lines)")
    return out


def test_no_function_body_in_the_viewer_package_is_longer_than_60_lines() -> None:
    found = [entry for path in _modules() for entry in long_functions(path)]
    assert found == []


def test_long_function_check_sees_a_long_body(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_BODY_LINES + 1))
    path = VIZ / "__probe_long__.py"
    try:
        path.write_text(f"def long(\n    a: int,\n) -> None:\n{body}\n\n\ndef short() -> None:\n    pass\n")
        assert long_functions(path) == [f"__probe_long__.py:long ({MAX_BODY_LINES + 1} lines)"]
    finally:
        path.unlink()


def test_rerun_is_called_only_by_streams_blueprint_and_the_sinks() -> None:
    uses = re.compile(r"^(?!\s*#).*(\brr\.\w|\bimport rerun\b|\bfrom rerun\b)")
    offenders = []
    for path in _modules():
        rel = path.relative_to(VIZ).as_posix()
        if rel in RERUN_MODULES:
            continue
        in_docstring = False
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if line.count('"""') % 2 == 1:
                in_docstring = not in_docstring
                continue
            if not in_docstring and uses.search(line):
                offenders.append(f"{rel}:{number}: {line.strip()}")
    # the recorded-pose reader and the size measure read files with Rerun's reader: reading, not logging
    readers = ("recording/trajectory_poses.py", "recording/rrd_size.py")
    assert [o for o in offenders if not o.startswith(readers)] == []
