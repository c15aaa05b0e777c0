"""`goalflow-viz serve`: the interactive debugger over a whole split.

One Viser control page (sliders, goal override by click or handle, scene previous/next and a token box) next to
the Rerun web viewer; every re-plan streams into the scene's Rerun recording on the `replan` timeline. Ports: the
given one or the next free one (0 = any free port); both URLs are printed. Ctrl-C stops both servers.

`goalflow-viz scene TOKEN --interactive` is the same session started on TOKEN (`interactive.servers.serve_split`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from goalflow_viz.cli.options import (
    AnyScoringOptions,
    DataOptions,
    ModelOptions,
    ProvisionalSamplesOption,
    with_option_bundles,
)
from goalflow_viz.ports import DEFAULT_GRPC_PORT, DEFAULT_VISER_PORT, DEFAULT_WEB_PORT

if TYPE_CHECKING:  # the interactive layer loads when the command runs
    from goalflow_viz.interactive.servers import ServeConfig
    from goalflow_viz.interactive.triage_walk import TriageWalk


@dataclass(frozen=True)
class ServeOptions:
    """The parsed command line of `serve`.

    Attributes:
        token: the first scene (None: the split's, or the triage's worst).
        data / model: the data and model flags.
        config: where the servers listen.
        metrics: score the output trajectory on every re-plan.
        triage: a `goalflow-viz triage` output folder to walk instead of the whole split.
        scoring: the version the page starts scoring with (`--metrics-version`; the page's dropdown switches it)
            and `--interpolated-states`.
        provisional_samples: `--provisional-samples` K (None: from the plan's cost; 0: one stage).
    """

    token: str | None
    data: DataOptions
    model: ModelOptions
    config: ServeConfig
    metrics: bool = True
    triage: Path | None = None
    scoring: AnyScoringOptions = AnyScoringOptions()
    provisional_samples: int | None = None


@dataclass(frozen=True)
class TriageStart:
    """What `--triage` changes: the options (data and checkpoint default to the triage's), the walk, plan A's
    changes."""

    options: ServeOptions
    walk: TriageWalk
    changes: dict[str, object] | None


def triage_start(options: ServeOptions, given: Callable[[str], bool]) -> TriageStart:
    """Read the triage folder (a missing or foreign one: one line, before anything loads); the data, checkpoint and
    metrics-version flags not given on the command line (`given(name)` false) default to the triage's."""
    from goalflow_core.triage import load_triage
    from goalflow_viz.interactive.triage_walk import TriageRun, TriageWalk, plan_b_of

    assert options.triage is not None
    results = load_triage(options.triage)
    run = TriageRun.of(results)
    data = options.data.with_defaults(given, data_root=run.data_root and Path(run.data_root),
                                      maps_root=run.maps_root and Path(run.maps_root), split=run.split or None)
    model = options.model.with_defaults(given, checkpoint=run.checkpoint or None)
    plan_b = plan_b_of(run, model.spec())
    beside = "" if plan_b is None else f", {plan_b.label} pinned beside each"
    typer.echo(f"walking {len(results.records)} triaged scenes of {options.triage}, worst first{beside}", err=True)
    scoring = options.scoring
    versions = {record.plan.version for record in results.records}
    if len(versions) == 1 and not given("metrics_version"):  # the page scores as the triage did
        scoring = replace(scoring, metrics_version=versions.pop())
    return TriageStart(replace(options, data=data, model=model, scoring=scoring), TriageWalk(results, plan_b),
                       run.plan_changes or None)


def run_serve(options: ServeOptions, given: Callable[[str], bool]) -> None:
    """Serve the split (or walk the triage) until Ctrl-C."""
    from goalflow_viz.interactive.servers import serve_split

    walk, changes = None, None
    options.model.spec()  # contradicting cache flags: one line, before the triage is read
    if options.triage is not None:
        start = triage_start(options, given)
        options, walk, changes = start.options, start.walk, start.changes
    serve_split(options.data.spec(), options.model.spec(), options.config, token=options.token,
                metrics=options.metrics, initial_changes=changes, echo=typer.echo, walk=walk,
                metrics_config=options.scoring.config(), provisional_samples=options.provisional_samples)


@with_option_bundles
def serve_command(
    *,
    ctx: typer.Context,
    token: Annotated[str | None, typer.Option(help="The first scene (default: the split's first).")] = None,
    data: DataOptions,
    model: ModelOptions,
    scoring: AnyScoringOptions,
    host: Annotated[str, typer.Option(help="Interface both servers listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Viser control page port (next free one if taken; 0 = any).")]
    = DEFAULT_VISER_PORT,
    grpc_port: Annotated[int, typer.Option(help="Rerun gRPC port (next free one if taken; 0 = any).")]
    = DEFAULT_GRPC_PORT,
    web_port: Annotated[int, typer.Option(help="Rerun web viewer port (next free one if taken; 0 = any).")]
    = DEFAULT_WEB_PORT,
    metrics: Annotated[bool, typer.Option(help="Score the output trajectory on every re-plan (needs a map).")]
    = True,
    triage: Annotated[Path | None, typer.Option(
        help="A `goalflow-viz triage` output folder: walk only its scenes, worst first, with the cause on the page "
             "and filters by cause and command; data, checkpoint and plan default to the triage's. An A/B triage's "
             "plan B is each scene's pinned reference.")] = None,
    provisional_samples: ProvisionalSamplesOption = None,
) -> None:
    """Serve the interactive debugger: Viser sliders re-plan live into the Rerun web viewer."""
    from goalflow_viz.interactive.servers import ServeConfig

    def given(name: str) -> bool:
        source = ctx.get_parameter_source(name)  # typer bundles click privately: compare the enum by name
        return source is not None and source.name != "DEFAULT"

    config = ServeConfig(host=host, viser_port=port, grpc_port=grpc_port, web_port=web_port)
    run_serve(ServeOptions(token, data, model, config, metrics, triage, scoring, provisional_samples), given)


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_command)
