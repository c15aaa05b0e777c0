"""`goalflow-viz serve`: the interactive debugger over a whole split.

One Viser control page (sliders, goal override by click or handle, scene previous/next and a token box) next to
the Rerun web viewer; every re-plan streams into the scene's Rerun recording on the `replan` timeline. Ports: the
given one or the next free one (0 = any free port); both URLs are printed. Ctrl-C stops both servers.

`goalflow-viz scene TOKEN --interactive` is the same session started on TOKEN (`interactive.servers.serve_split`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from goalflow_viz.cli.options import (
    CacheDirOption,
    CheckpointOption,
    DataRootOption,
    MapsRootOption,
    NaviCheckpointOption,
    NoCacheOption,
    SplitOption,
    TrustCheckpointOption,
    VocabularyOption,
    vocabulary_cache_dir,
)
from goalflow_viz.ports import DEFAULT_GRPC_PORT, DEFAULT_VISER_PORT, DEFAULT_WEB_PORT


def register(app: typer.Typer) -> None:
    @app.command("serve")
    def serve_command(
        ctx: typer.Context,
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
        cache_dir: CacheDirOption = None,
        no_cache: NoCacheOption = False,
        triage: Annotated[Path | None, typer.Option(
            help="A `goalflow-viz triage` output folder: walk only its scenes, worst first, with the cause on the "
                 "page and filters by cause and command; data, checkpoint and plan default to the triage's. An A/B "
                 "triage's plan B is each scene's pinned reference.")]
        = None,
    ) -> None:
        """Serve the interactive debugger: Viser sliders re-plan live into the Rerun web viewer."""
        from goalflow_viz.data_source import DataSpec
        from goalflow_viz.interactive.servers import ServeConfig, serve_split
        from goalflow_viz.model_source import ModelSpec

        walk = None
        changes = None
        cache = vocabulary_cache_dir(cache_dir, no_cache)
        if triage is not None:
            from goalflow_core.triage import load_triage
            from goalflow_viz.interactive.triage_walk import TriageRun, TriageWalk, plan_b_of

            results = load_triage(triage)  # a missing or foreign folder: one line, before anything loads
            run = TriageRun.of(results)

            def given(name: str) -> bool:
                source = ctx.get_parameter_source(name)  # typer bundles click privately: compare the enum by name
                return source is not None and source.name != "DEFAULT"

            data_root = data_root if given("data_root") or run.data_root is None else Path(run.data_root)
            maps_root = maps_root if given("maps_root") or run.maps_root is None else Path(run.maps_root)
            split = split if given("split") else run.split or split
            checkpoint = checkpoint if given("checkpoint") else run.checkpoint or checkpoint
            plan_b = plan_b_of(run, ModelSpec(checkpoint, navi_checkpoint, vocabulary, trust_checkpoint, cache))
            walk, changes = TriageWalk(results, plan_b), run.plan_changes or None
            beside = "" if plan_b is None else f", {plan_b.label} pinned beside each"
            typer.echo(f"walking {len(results.records)} triaged scenes of {triage}, worst first{beside}", err=True)
        serve_split(DataSpec(data_root, maps_root, split),
                    ModelSpec(checkpoint, navi_checkpoint, vocabulary, trust_checkpoint, cache),
                    ServeConfig(host=host, viser_port=port, grpc_port=grpc_port, web_port=web_port),
                    token=token, metrics=metrics, initial_changes=changes, echo=typer.echo, walk=walk)
