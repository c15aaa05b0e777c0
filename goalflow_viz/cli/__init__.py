"""The command line: the Typer app (`app`), its entry point (`main`) and one module per command."""

from goalflow_viz.cli.app import app, main

__all__ = ["app", "main"]
