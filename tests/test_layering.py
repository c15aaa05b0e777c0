"""The floors of the architecture: goalflow_core never pulls in the viewer stack, whatever module is imported; the
viewer's packages import downwards only; no command module imports another; no import cycle in the data and model
layers."""

from __future__ import annotations

import ast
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


ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every module `path` imports, at module level, inside a function or for type checking only (a type-only
    import still ties the two modules together); `from package import name` counts as importing `package.name` too,
    since `name` may be a module."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _graph(package: str) -> dict[str, set[str]]:
    """Module -> the modules of the repository's packages it imports."""
    modules = {_module_name(p): p for p in sorted((ROOT / package).rglob("*.py"))}
    return {name: {m for m in _imports(path) if m in modules} for name, path in modules.items()}


def _reaches(graph: dict[str, set[str]], start: str, target: str) -> list[str] | None:
    """An import chain from `start` to `target`, or None."""
    paths, seen = [[start]], {start}
    while paths:
        chain = paths.pop(0)
        for nxt in sorted(graph.get(chain[-1], ())):
            if nxt == target:
                return [*chain, nxt]
            if nxt not in seen:
                seen.add(nxt)
                paths.append([*chain, nxt])
    return None


def test_no_cli_command_module_imports_another() -> None:
    graph = _graph("goalflow_viz")
    commands = sorted(name for name in graph if name.startswith("goalflow_viz.cli.cmd_"))
    assert "goalflow_viz.cli.cmd_scene" in commands and "goalflow_viz.cli.cmd_serve" in commands
    offenders = [(name, other) for name in commands for other in graph[name] if other in commands and other != name]
    assert offenders == []


VIZ_FLOORS: tuple[tuple[str, tuple[str, ...]], ...] = (
    # (modules, what they must not import)
    ("goalflow_viz.recording", ("goalflow_viz.interactive", "goalflow_viz.cli")),
    ("goalflow_viz.interactive", ("goalflow_viz.cli",)),
    ("goalflow_viz.planned_scene", ("goalflow_viz.recording", "goalflow_viz.interactive", "goalflow_viz.cli")),
    ("goalflow_viz.data_source", ("goalflow_viz.recording", "goalflow_viz.interactive", "goalflow_viz.cli")),
    ("goalflow_viz.model_source", ("goalflow_viz.recording", "goalflow_viz.interactive", "goalflow_viz.cli")),
    # the value every view gets, and what both viewers share, know no viewer
    ("goalflow_viz.replan", ("goalflow_viz.recording", "goalflow_viz.interactive", "goalflow_viz.cli")),
    ("goalflow_viz.palette", ("goalflow_viz.recording", "goalflow_viz.interactive", "goalflow_viz.cli")),
    ("goalflow_viz.geometry", ("goalflow_viz.recording", "goalflow_viz.interactive", "goalflow_viz.cli")),
    ("goalflow_viz.colourmaps", ("goalflow_viz.recording", "goalflow_viz.interactive", "goalflow_viz.cli")),
)


def test_goalflow_viz_floors_import_downwards_only() -> None:
    modules = {_module_name(p): p for p in sorted((ROOT / "goalflow_viz").rglob("*.py"))}
    assert "goalflow_viz.recording.log_replan" in modules and "goalflow_viz.interactive.session" in modules
    offenders = []
    for prefix, forbidden in VIZ_FLOORS:
        for name, path in modules.items():
            if name == prefix or name.startswith(prefix + "."):
                offenders += [(name, m) for m in _imports(path) if m.startswith(forbidden)]
    assert offenders == []
    below_viewer = ("goalflow_viz.planned_scene", "goalflow_viz.data_source", "goalflow_viz.model_source")
    for name in below_viewer:  # the shared scene is viewer-neutral: no Rerun, Viser or Typer
        assert not {m.split(".")[0] for m in _imports(modules[name])} & {"rerun", "viser", "typer"}, name


def test_scene_types_do_not_import_the_scene_index() -> None:
    """`data.types` -> `nuplan_map` -> `index` -> `types` was a cycle: `types` reaches `index` by no chain."""
    assert _reaches(_graph("goalflow_core"), "goalflow_core.data.types", "goalflow_core.data.index") is None


def test_the_official_models_do_not_import_the_planner() -> None:
    """`model.checkpoint` -> `model.goalflow` -> `model.planner` was a cycle through an unused re-export."""
    graph = _graph("goalflow_core")
    assert "goalflow_core.model.planner" not in graph["goalflow_core.model.goalflow"]
    assert _reaches(graph, "goalflow_core.model.checkpoint", "goalflow_core.model.planner") is None


def test_the_compute_layer_knows_no_model_data_or_viewer() -> None:
    """`goalflow_core.compute` (the thread rule, the pair runner) sits under the planner and the batch workers: it
    imports nothing of the project but itself, so every layer may use it."""
    graph = _graph("goalflow_core")
    compute = [name for name in graph if name.startswith("goalflow_core.compute")]
    assert "goalflow_core.compute.thread_policy" in compute and "goalflow_core.compute.cpu_share" in compute
    offenders = [(name, m) for name in compute for m in graph[name] if not m.startswith("goalflow_core.compute")]
    assert offenders == []
    assert "goalflow_core.compute.pair_runner" in graph["goalflow_core.model.planner"]
