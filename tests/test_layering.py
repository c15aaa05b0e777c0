"""The floors of the architecture: goalflow_core never pulls in the viewer stack, whatever module is imported."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import goalflow_core

VIEWER_PACKAGES = ("rerun", "viser", "typer", "goalflow_viz")


def test_importing_all_of_goalflow_core_loads_no_viewer_package() -> None:
    modules = sorted(m.name for m in pkgutil.walk_packages(goalflow_core.__path__, "goalflow_core."))
    assert "goalflow_core.model.planner" in modules and "goalflow_core.world.generate" in modules
    code = (
        "import importlib, sys\n"
        f"for name in {modules!r}:\n"
        "    importlib.import_module(name)\n"
        f"print(sorted(p for p in {VIEWER_PACKAGES!r} if p in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
