"""The Typer app: parse, resolve the data source, call the library, map domain errors to exit codes.

Each command lives in its own module and registers itself here; this module owns error handling only.
"""

from __future__ import annotations

import sys

import typer

from goalflow_core.errors import GoalflowError

INTERRUPTED_EXIT_CODE = 130  # 128 + SIGINT, the shell's convention
# Every file is written whole (temp + rename) or not at all, so an interrupt leaves nothing half-written.
INTERRUPTED_MESSAGE = "interrupted (Ctrl-C): stopped; nothing half-written was left behind (finished files are kept)"

app = typer.Typer(
    name="goalflow-viz",
    help="Interactive visual debugger for the GoalFlow planner on NAVSIM/OpenScene scenes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Interactive visual debugger for the GoalFlow planner on NAVSIM/OpenScene scenes."""


def _register_commands() -> None:
    from goalflow_viz.cli import (
        cmd_demo_data,
        cmd_eval,
        cmd_list,
        cmd_record,
        cmd_scene,
        cmd_serve,
        cmd_train,
        cmd_triage,
    )

    for command in (cmd_list, cmd_scene, cmd_record, cmd_triage, cmd_serve, cmd_demo_data, cmd_train, cmd_eval):
        command.register(app)


_register_commands()


def main() -> None:
    """Console entry point: run the app; a GoalflowError becomes one line on stderr and its exit code."""
    try:
        result = app(standalone_mode=False)
    except GoalflowError as err:
        typer.echo(f"error: {err}", err=True)
        sys.exit(err.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo(INTERRUPTED_MESSAGE, err=True)
        sys.exit(INTERRUPTED_EXIT_CODE)
    except typer.Exit as exc:
        if exc.exit_code == INTERRUPTED_EXIT_CODE:  # typer turns KeyboardInterrupt into Exit(130)
            typer.echo(INTERRUPTED_MESSAGE, err=True)
        sys.exit(exc.exit_code)
    except Exception as exc:
        # Usage errors come from typer's bundled click; they know how to print themselves in one line.
        if callable(getattr(exc, "show", None)) and isinstance(getattr(exc, "exit_code", None), int):
            exc.show()
            sys.exit(exc.exit_code)
        raise
    if result == INTERRUPTED_EXIT_CODE:  # typer's Exit(130) for KeyboardInterrupt, returned by click's main
        typer.echo(INTERRUPTED_MESSAGE, err=True)
    sys.exit(result if isinstance(result, int) else 0)
