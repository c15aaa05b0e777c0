"""The entity-path scheme lives in `goalflow_viz.recording.paths` only: no other module spells a Rerun/Viser path."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import goalflow_viz
from goalflow_viz.recording import paths

PACKAGE = Path(goalflow_viz.__file__).parent


def _leading_literals(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, text) of every string constant and f-string head that looks like an entity path."""
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef) and node.body
                  and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    fragments = {id(part) for node in ast.walk(tree) if isinstance(node, ast.JoinedStr) for part in node.values}
    found = []
    for node in ast.walk(tree):
        if id(node) in fragments:  # a piece of an f-string: only its head counts (a URL's "/proxy" does not)
            continue
        head = None
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            head = node.value
        elif isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
            head = str(node.values[0].value)
        if head is not None and (head.startswith(("world/", "/world", "/replan", "/preview", "/controls"))
                                 or (head.startswith("/") and len(head) > 1 and head[1].isalpha())):
            found.append((node.lineno, head))
    return found


def test_no_entity_path_literal_outside_paths_module():
    offenders = []
    modules = sorted(PACKAGE.rglob("*.py"))
    assert PACKAGE / "recording" / "paths.py" in modules and PACKAGE / "interactive" / "session.py" in modules
    for module in modules:
        if module == PACKAGE / "recording" / "paths.py":
            continue
        for line, text in _leading_literals(ast.parse(module.read_text())):
            offenders.append(f"{module.relative_to(PACKAGE)}:{line}: {text!r}")
    assert offenders == []


def test_the_scheme_is_rooted_and_documented():
    assert paths.replan_param("sigma") == "/replan/params/sigma"
    assert paths.replan_latency("plan") == "/replan/latency_ms/plan"
    assert paths.trajectory_metric("chosen", "nc") == "/metrics/chosen/nc"
    assert paths.preview_node("samples") == "/preview/samples"
    for documented in ("/replan/params/<field>", "/metrics/<trajectory>/<metric>", "/metrics/why_failed",
                       "/world/plan/by_outcome/<outcome>", "/controls/goal_handle", "/preview/<layer>"):
        assert documented in paths.__doc__
    with pytest.raises(ValueError, match="unknown trajectory"):
        paths.trajectory_metric("sample_3", "nc")
