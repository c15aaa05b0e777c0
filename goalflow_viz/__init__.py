"""goalflow_viz: the product face. The Typer CLI, Rerun logging, the blueprint and the Viser controls."""
