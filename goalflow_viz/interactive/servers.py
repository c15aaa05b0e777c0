"""The servers of an interactive session: Viser and Rerun's gRPC + web viewer (`rerun_server`) on free ports, all
bound to `--host` (127.0.0.1 unless told otherwise), and the blocking `serve_interactive` loop that
`goalflow-viz serve` and `goalflow-viz scene TOKEN --interactive` run.

Ports: the given one or the next free one (0 = any free port); the URLs printed carry the real ports; Ctrl-C (or
`stop`) stops the worker, flushes the recordings, then stops the Viser and Rerun servers.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.errors import GoalflowError
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.previous_frame import ScenesByToken
from goalflow_core.model.types import PlanParams
from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.interactive.session import (
    InteractiveSession,
    SceneReferenceFn,
    SceneSource,
    ScoresFn,
    check_initial_token,
)
from goalflow_viz.interactive.threads import single_threaded_torch
from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING, LoadedPlanner, ModelSpec, ScenePlanner, load_planner
from goalflow_viz.ports import DEFAULT_GRPC_PORT, DEFAULT_VISER_PORT, DEFAULT_WEB_PORT, pick_port
from goalflow_viz.recording.sinks import Recording, RecordingFactory, grpc_recording_factory
from goalflow_viz.rerun_server import RerunServer, exposure_warning, is_loopback, ssh_hint, start_rerun_server, url_host


@dataclass(frozen=True)
class ServeConfig:
    """Where the two servers listen. Ports: 0 = any free port; otherwise that port or the next free one."""

    host: str = "127.0.0.1"
    viser_port: int = DEFAULT_VISER_PORT
    grpc_port: int = DEFAULT_GRPC_PORT
    web_port: int = DEFAULT_WEB_PORT
    serve_rerun: bool = True  # False: only Viser (the caller already streams Rerun somewhere)


@dataclass
class RunningServers:
    """The live servers and their URLs."""

    viser_server: viser.ViserServer
    viser_url: str
    rerun: RerunServer | None = None

    @property
    def grpc_uri(self) -> str | None:
        return None if self.rerun is None else self.rerun.grpc_uri

    @property
    def rerun_url(self) -> str | None:
        return None if self.rerun is None else self.rerun.web_url

    def stop(self) -> None:
        self.viser_server.stop()
        if self.rerun is not None:
            self.rerun.stop()


def start_servers(config: ServeConfig) -> RunningServers:
    """Viser on a free port and, when asked, Rerun's gRPC stream and web viewer, all on `config.host`."""
    viser_port = pick_port(config.viser_port, config.host)
    server = viser.ViserServer(host=config.host, port=viser_port, verbose=False)
    running = RunningServers(server, f"http://{url_host(config.host)}:{server.get_port()}")
    if config.serve_rerun:
        try:
            running.rerun = start_rerun_server(config.host, config.grpc_port, config.web_port)
        except BaseException:
            server.stop()
            raise
    return running


def _tracked(factory: RecordingFactory, made: list[Recording]) -> RecordingFactory:
    def make(token: str) -> Recording:
        rec = factory(token)
        made.append(rec)
        return rec

    return make


def serve_interactive(
    source: SceneSource, planner: ScenePlanner | LoadedPlanner, *, initial_token: str | None = None,
    config: ServeConfig | None = None, defaults: PlanParams | None = None, initial_params: PlanParams | None = None,
    recording_for: RecordingFactory | None = None, scores_fn: ScoresFn | None = None,
    data_description: str | None = None, reference_for_scene: SceneReferenceFn | None = None,
    echo: Callable[[str], None] = print, stop: threading.Event | None = None,
    on_page: Callable[[InteractiveSession], object] | None = None, metrics_config: MetricsConfig | None = None,
    split: ScenesByToken | None = None, provisional_samples: int | None = None,
) -> None:
    """Serve the control page (and Rerun) until Ctrl-C or `stop` is set; then shut everything down cleanly.

    `on_page(session)` adds to the page before the first plan (e.g. the triage panel of `serve --triage`);
    `reference_for_scene` makes each scene's reference plan (an A/B triage's plan B). `provisional_samples`: K of
    each re-plan's provisional stage (`InteractiveSession`: None = from the plan's cost, 0 = never).

    `goalflow-viz serve` and `scene TOKEN --interactive` (both through `serve_split`) serve Rerun here too. An
    embedding caller that streams Rerun elsewhere passes its own `recording_for` and `config.serve_rerun=False`.
    """
    config = config or ServeConfig()
    check_initial_token(list(source.tokens()), initial_token)  # fail before any port is opened
    if recording_for is None and not config.serve_rerun:
        raise GoalflowError("serve_interactive needs `recording_for` when it does not serve Rerun itself")
    warning = exposure_warning(config.host)
    if warning is not None:
        echo(f"WARNING: {warning}")
    running = start_servers(config)
    session: InteractiveSession | None = None
    streaming: list[Recording] = []  # the recordings connected to our own Rerun server
    try:
        if recording_for is None:
            assert running.grpc_uri is not None
            recording_for = _tracked(grpc_recording_factory(running.grpc_uri), streaming)
        session = InteractiveSession(
            running.viser_server, source, planner, recording_for, initial_token=initial_token, defaults=defaults,
            initial_params=initial_params, scores_fn=scores_fn, data_description=data_description,
            reference_for_scene=reference_for_scene, metrics_config=metrics_config, split=split,
            provisional_samples=provisional_samples,
        )
        if on_page is not None:
            on_page(session)
        session.start()
        echo(f"Viser controls: {running.viser_url}")
        if running.rerun is not None:
            echo(f"Rerun viewer:   {running.rerun.web_url}")
        if not is_loopback(config.host) or running.rerun is not None:
            ports = [int(running.viser_url.rsplit(":", 1)[1])]
            if running.rerun is not None:
                ports += [running.rerun.web_port, running.rerun.grpc_port]
            echo(f"  {ssh_hint(*ports)}")
        echo("Press Ctrl-C to stop.")
        stop = stop or threading.Event()
        while not stop.wait(0.25):
            pass
    except KeyboardInterrupt:
        echo("stopping ...")
    finally:
        if session is not None:
            session.close()  # flushes the recordings while the Rerun server still reads them
        for rec in streaming:
            rec.disconnect()
        running.stop()


class SceneWalk(Protocol):
    """Which scenes of the split a session walks, from which one, and what it adds to the page (e.g.
    `interactive.triage_walk.TriageWalk`: the triaged scenes, worst first)."""

    def source(self, dataset: NavsimDataset) -> SceneSource: ...

    def first_token(self, dataset: NavsimDataset) -> str: ...

    def add_to_page(self, session: InteractiveSession) -> object: ...

    @property
    def reference_for_scene(self) -> SceneReferenceFn | None: ...


def serve_split(
    data: DataSpec, model_spec: ModelSpec, config: ServeConfig, *, token: str | None = None, metrics: bool = True,
    initial_changes: Mapping[str, object] | None = None, echo: Callable[..., None], walk: SceneWalk | None = None,
    metrics_config: MetricsConfig | None = None, provisional_samples: int | None = None,
) -> None:
    """Load the planner and the split, then serve the interactive session until Ctrl-C.

    `initial_changes` (PlanParams field -> value, e.g. from `scene` flags) set where the widgets start; "reset to
    checkpoint defaults" still returns to the checkpoint's own parameters. `walk`: walk only some scenes (default:
    every scene of the split). `metrics_config`: how the page scores at the start (default v1.1).
    `provisional_samples`: `--provisional-samples` (None: from the plan's cost; 0: never).
    """
    with single_threaded_torch():  # the re-plan worker is to be the only thread with an OpenMP team
        model = load_planner(model_spec)
    if model.random_weights:
        echo(f"WARNING: {RANDOM_WEIGHTS_WARNING}", err=True)
    opened = open_dataset(data)
    echo(f"{len(opened.dataset)} scenes from {opened.description}; planner {model.checkpoint} "
         f"({model.config_name})")
    initial = model.planner.with_defaults(**initial_changes) if initial_changes else None
    source = opened.dataset if walk is None else walk.source(opened.dataset)
    if walk is not None and token is None:
        token = walk.first_token(opened.dataset)
    serve_interactive(
        source, model, initial_token=token, initial_params=initial, config=config,
        scores_fn=None if metrics else (lambda _loaded, _result: None), data_description=opened.description,
        echo=echo, on_page=None if walk is None else walk.add_to_page,
        reference_for_scene=None if walk is None else walk.reference_for_scene, metrics_config=metrics_config,
        split=opened.dataset, provisional_samples=provisional_samples,
    )
