"""`goalflow-viz serve`: the interactive debugger over a whole split.

One Viser control page (sliders, goal override by click or handle, scene previous/next and a token box) next to
the Rerun web viewer; every re-plan streams into the scene's Rerun recording on the `replan` timeline. Ports: the
given one or the next free one (0 = any free port); both URLs are printed. Ctrl-C stops both servers.

`goalflow-viz scene TOKEN --interactive` is the same session started on TOKEN: call `serve_split(token=TOKEN, ...)`
(or `interactive_serve.serve_interactive` with an already open dataset and planner).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated

import typer

from goalflow_viz.cli.options import (
    CheckpointOption,
    DataRootOption,
    MapsRootOption,
    NaviCheckpointOption,
    SplitOption,
    TrustCheckpointOption,
    VocabularyOption,
)

DEFAULT_VISER_PORT = 8080
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090


def serve_split(
    *, token: str | None, data_root: Path | None, maps_root: Path | None, split: str | None, checkpoint: str,
    navi_checkpoint: Path | None, vocabulary: Path | None, host: str, port: int, grpc_port: int, web_port: int,
    metrics: bool, initial_changes: Mapping[str, object] | None = None, echo: Callable[..., None] = typer.echo,
    trust_checkpoint: bool = False,
) -> None:
    """Load the planner and the split, then serve the interactive session until Ctrl-C.

    `initial_changes` (PlanParams field -> value, e.g. from `scene` flags) set where the widgets start; "reset to
    checkpoint defaults" still returns to the checkpoint's own parameters.
    """
    from goalflow_core.data.openscene import resolve_data_root
    from goalflow_viz import session
    from goalflow_viz.data_source import open_dataset
    from goalflow_viz.interactive.servers import ServeConfig, serve_interactive
    from goalflow_viz.interactive.threads import single_threaded_torch

    with single_threaded_torch():  # the re-plan worker is to be the only thread with an OpenMP team
        model = session.load_planner(checkpoint, navi_checkpoint, vocabulary, trust_checkpoint)
    if model.random_weights:
        echo(f"WARNING: {session.RANDOM_WEIGHTS_WARNING}", err=True)
    is_demo = resolve_data_root(data_root) is None
    dataset = open_dataset(data_root, split, maps_root, None)
    echo(f"{len(dataset)} scenes from {session.describe_dataset(dataset, is_demo)}; planner {model.checkpoint} "
         f"({model.config_name})")
    initial = model.planner.with_defaults(**initial_changes) if initial_changes else None
    serve_interactive(
        dataset, model, initial_token=token, initial_params=initial,
        config=ServeConfig(host=host, viser_port=port, grpc_port=grpc_port, web_port=web_port),
        metrics_fn=None if metrics else (lambda _session, _result: None),
        data_description=session.describe_dataset(dataset, is_demo), echo=echo,
    )


def register(app: typer.Typer) -> None:
    @app.command("serve")
    def serve_command(
        token: Annotated[str | None, typer.Option(help="The first scene (default: the split's first).")] = None,
        data_root: DataRootOption = None,
        maps_root: MapsRootOption = None,
        split: SplitOption = None,
        checkpoint: CheckpointOption = "demo",
        navi_checkpoint: NaviCheckpointOption = None,
        vocabulary: VocabularyOption = None,
        host: Annotated[str, typer.Option(help="Interface both servers listen on.")] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="Viser control page port (next free one if taken; 0 = any).")]
        = DEFAULT_VISER_PORT,
        grpc_port: Annotated[int, typer.Option(help="Rerun gRPC port (next free one if taken; 0 = any).")]
        = DEFAULT_GRPC_PORT,
        web_port: Annotated[int, typer.Option(help="Rerun web viewer port (next free one if taken; 0 = any).")]
        = DEFAULT_WEB_PORT,
        metrics: Annotated[bool, typer.Option(help="Score the output trajectory on every re-plan (needs a map).")]
        = True,
        trust_checkpoint: TrustCheckpointOption = False,
    ) -> None:
        """Serve the interactive debugger: Viser sliders re-plan live into the Rerun web viewer."""
        serve_split(token=token, data_root=data_root, maps_root=maps_root, split=split, checkpoint=checkpoint,
                    navi_checkpoint=navi_checkpoint, vocabulary=vocabulary, host=host, port=port,
                    grpc_port=grpc_port, web_port=web_port, metrics=metrics, trust_checkpoint=trust_checkpoint)
