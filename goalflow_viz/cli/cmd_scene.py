"""`goalflow-viz scene TOKEN`: stream everything GoalFlow saw and decided for one scene to Rerun.

Viewer flags follow Rerun's script conventions (Rerun's `script_add_args`): `--save FILE` alone writes the file and
exits; `--serve` hosts the web viewer and a gRPC stream on localhost and prints the URL; `--connect URL` streams to
a running viewer; `--spawn` starts the native viewer. With no viewer flag the native viewer is spawned only where a
display exists; otherwise the command serves (never hangs trying to spawn a viewer that cannot start).

`--edit KEY=VALUE` (repeatable) records a what-if: the scene with the edits applied (sensors re-made where the data
allows) is planned as plan A, and the logged scene with the same parameters is its reference, in one recording.

`--interactive` opens the Viser control page next to the served Rerun viewer instead (the `goalflow-viz serve`
session started on TOKEN, with the plan flags as the widgets' starting values); both URLs are printed and Ctrl-C
stops both servers.
"""

from __future__ import annotations

import os
import shlex
import socket
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated
from urllib.parse import urlparse

import typer

from goalflow_core.data.fileio import check_output_file
from goalflow_core.errors import InvalidParameter
from goalflow_core.model.plan_limits import check_goal_xy
from goalflow_core.model.types import GoalSource
from goalflow_viz.cli.options import (
    AnyScoringOptions,
    DataOptions,
    MetricsOption,
    ModelOptions,
    PlanOptions,
    ProvisionalSamplesOption,
    compare_flag_check,
    loud_warning,
    parse_compare_params,
    with_option_bundles,
)
from goalflow_viz.ports import DEFAULT_GRPC_PORT, DEFAULT_VISER_PORT, DEFAULT_WEB_PORT, check_port_free
from goalflow_viz.rerun_server import RerunServer, exposure_warning, rerun_executable, ssh_hint, start_rerun_server

if TYPE_CHECKING:  # the heavy modules load when a command runs, not when the CLI parses
    from goalflow_core.edits.types import SceneEdits
    from goalflow_core.model.types import PlanParams
    from goalflow_viz.data_source import DataSpec
    from goalflow_viz.model_source import LoadedPlanner, ModelSpec
    from goalflow_viz.planned_scene import LoadedScene, PlannedScene
    from goalflow_viz.recording.sinks import Recording
    from goalflow_viz.replan import Reference, Replan

DEFAULT_CONNECT_URL = f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"
FLUSH_TIMEOUT_S = 60.0  # a viewer that stops reading must not hang the command


class ViewerMode(StrEnum):
    SAVE = "save"  # --save alone: write the file, exit
    SERVE = "serve"
    CONNECT = "connect"
    SPAWN = "spawn"


class LidarColour(StrEnum):
    HEIGHT = "height"
    INTENSITY = "intensity"


# ---------------------------------------------------------------------------------------------------- pure helpers


def parse_goal(text: str | None) -> tuple[float, float] | None:
    """'X,Y' (metres, current ego frame) -> (x, y); InvalidParameter otherwise (also for inf/nan or a goal beyond
    the plan limits: float() accepts 'inf' and 'nan')."""
    if text is None:
        return None
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise InvalidParameter(f"--goal {text!r}: expected X,Y in metres, e.g. --goal 25,-3.5") from None
    return check_goal_xy((x, y), "--goal")


def has_display(environ: dict[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a native viewer window could open (macOS/Windows always; elsewhere DISPLAY or WAYLAND_DISPLAY)."""
    environ = dict(os.environ) if environ is None else environ
    platform = sys.platform if platform is None else platform
    if platform in ("darwin", "win32"):
        return True
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def choose_mode(save: Path | None, serve: bool, connect: str | None, spawn: bool, display: bool) -> ViewerMode:
    """The viewer mode from the flags (at most one of serve/connect/spawn)."""
    chosen = [name for name, on in (("--serve", serve), ("--connect", connect is not None), ("--spawn", spawn)) if on]
    if len(chosen) > 1:
        raise InvalidParameter(f"{' and '.join(chosen)} are exclusive; pick one viewer flag")
    if serve:
        return ViewerMode.SERVE
    if connect is not None:
        return ViewerMode.CONNECT
    if spawn:
        return ViewerMode.SPAWN
    if save is not None:
        return ViewerMode.SAVE
    return ViewerMode.SPAWN if display and rerun_executable() else ViewerMode.SERVE


def check_viewer_reachable(url: str, timeout_s: float = 2.0) -> None:
    """InvalidParameter (one line) when nothing listens at a `rerun+http://host:port/...` URL (the stream would
    otherwise wait forever for a viewer)."""
    parsed = urlparse(url.removeprefix("rerun+"))
    if parsed.hostname is None or parsed.port is None:
        raise InvalidParameter(f"--connect {url}: expected rerun+http://HOST:PORT/proxy")
    try:
        with socket.create_connection((parsed.hostname, parsed.port), timeout=timeout_s):
            pass
    except OSError:
        raise InvalidParameter(f"no Rerun viewer listening at {url}; start one with `rerun`, or use --serve / "
                               "--save FILE.rrd") from None


# ---------------------------------------------------------------------------------------------------- command


@dataclass(frozen=True)
class SceneOptions:
    """The parsed command line of `scene`.

    Attributes:
        token: the scene (None: the split's first).
        data / model: the data and model flags.
        plan_changes: the plan flags given, as PlanParams field -> value (`plan_changes_from_flags`).
        save / mode / connect_url / web_port / grpc_port: where the recording goes; host: the interface the
            served viewer (and the interactive page) listens on.
        metrics: score the trajectories (needs a map).
        lidar_colour: "height" or "intensity".
        goal_scores: the release's goal_point_scores folder, instead of the navi model.
        interactive / viser_port: open the Viser control page instead, on this port.
        model_b / compare_changes: plan B's model (`--compare-checkpoint`) and its plan changes from plan A's
            (`--compare`); None each when not given.
        scoring: how both plans are scored (`--metrics-version` v1.1, v1.0 or v2.2, `--interpolated-states`);
            the interactive page starts with it (its dropdown switches the version).
        edits: the `--edit` texts, in order (checked when parsed); empty: the scene as logged.
        sensitivity: run the what-if sensitivity pass (`--sensitivity`): its table goes into the summary and
            stdout, the agents are coloured by it; sensitivity_range: the planning range agents are tried within (m).
        provisional_samples: `--interactive`'s `--provisional-samples` K (None: from the plan's cost; 0: off).
    """

    token: str | None
    data: DataSpec
    model: ModelSpec
    plan_changes: tuple[tuple[str, object], ...]
    save: Path | None
    mode: ViewerMode
    connect_url: str
    web_port: int
    grpc_port: int
    metrics: bool
    lidar_colour: str = "height"
    goal_scores: Path | None = None
    interactive: bool = False
    viser_port: int = DEFAULT_VISER_PORT
    host: str = "127.0.0.1"
    model_b: ModelSpec | None = None
    compare_changes: tuple[tuple[str, object], ...] | None = None
    scoring: AnyScoringOptions = AnyScoringOptions()
    edits: tuple[str, ...] = ()
    sensitivity: bool = False
    sensitivity_range: float = 32.0
    provisional_samples: int | None = None

    @property
    def scene_edits(self) -> SceneEdits:
        from goalflow_core.edits.types import SceneEdits

        return SceneEdits.parse(self.edits)


# ---------------------------------------------------------------------------------------------------- compare (A/B)


def plan_label(model: LoadedPlanner, params: PlanParams) -> str:
    """How a compared plan is named: its checkpoint and the parameters that matter most."""
    return (f"{model.checkpoint} sigma={params.sigma:g} steps={params.steps} M={params.samples} "
            f"seed={params.seed} goal={params.goal_source.value}")


def plan_b(options: SceneOptions, loaded_a: LoadedScene, planned_a: PlannedScene) -> Reference | None:
    """Plan B on the same scene, as the reference of plan A: another checkpoint (its own encoding) and/or plan A's
    parameters with the `--compare` changes. None when neither flag was given."""
    from goalflow_viz.model_source import load_planner
    from goalflow_viz.planned_scene import LoadedScene, plan_scene
    from goalflow_viz.replan import Reference

    if options.model_b is None and options.compare_changes is None:
        return None
    changes = dict(options.compare_changes or ())
    if options.model_b is not None:
        model_b = load_planner(options.model_b)
        loaded_b = LoadedScene(loaded_a.scene, model_b, loaded_a.data_description,
                               metrics_config=loaded_a.metrics_config, split=loaded_a.split)
        params_b = model_b.planner.with_defaults(**{**dict(options.plan_changes), **changes,
                                                    "keep_denoise_steps": False})
    else:
        loaded_b, params_b = loaded_a, replace(planned_a.params, keep_denoise_steps=False, **changes)
    planned_b = plan_scene(loaded_b, params_b, with_metrics=options.metrics)
    return Reference(planned_b.result, f"B: {plan_label(loaded_b.model, params_b)}", planned_b.scores,
                     token=loaded_a.scene.token, baseline=False)


# ---------------------------------------------------------------------------------------------------- what-if


WHATIF_LABEL, LOGGED_LABEL = "what-if", "logged scene"


def edit_flag_check(values: list[str] | None) -> list[str] | None:
    """The Typer callback of `--edit`: refuse an edit that does not parse while the command line is parsed
    (EditError, exit 9); whether it fits the scene is checked once the scene is loaded."""
    if values:
        from goalflow_core.edits.types import SceneEdits

        SceneEdits.parse(values)
    return values


def check_edit_flags(edits: list[str] | None, interactive: bool, comparing: bool, goal_scores: Path | None) -> None:
    """InvalidParameter for flags `--edit` cannot be recorded with."""
    if not edits:
        return
    if interactive:
        raise InvalidParameter("--edit records a what-if into a file or viewer; with --interactive make the edits "
                               "on the page instead (drop --edit)")
    if comparing:
        raise InvalidParameter("--edit already records two plans (the edited scene and the logged one); drop "
                               "--compare/--compare-checkpoint, or compare parameter sets without --edit")
    if goal_scores is not None:
        raise InvalidParameter("--goal-scores are the logged scene's goal scores, not the edited scene's; drop "
                               "--goal-scores or --edit")


def check_scene_edits(options: SceneOptions, loaded: LoadedScene) -> None:
    """EditError (exit 9) for an edit that does not fit the loaded scene (an unknown track, a connector without a
    light), before anything is encoded."""
    if options.edits:
        from goalflow_core.edits.apply import check_edits

        check_edits(loaded.scene, options.scene_edits)


def load_whatif(options: SceneOptions, loaded: LoadedScene) -> LoadedScene:
    """The what-if copy of `loaded`: the edits applied, its sensors re-made and encoded (with the progress bar)."""
    from goalflow_viz.encode_progress import TerminalEncodeProgress

    edited = loaded.with_edits(options.scene_edits)
    edited.timings_ms = {**loaded.timings_ms, **edited.timings_ms}
    with TerminalEncodeProgress(sys.stderr) as progress:
        edited.encode_progress = progress.callback
        edited.sensors  # noqa: B018 - read first: a camera fault is reported before the encoder runs
        edited.encoding  # noqa: B018
    return edited


def whatif_replan(options: SceneOptions, loaded: LoadedScene, params: PlanParams, command_line: str) -> Replan:
    """The edited scene planned as plan A, the logged scene planned with the same parameters as its reference (the
    comparison is what-if − logged, and lists the edits)."""
    from goalflow_viz.planned_scene import plan_scene
    from goalflow_viz.replan import Reference, Replan

    edited = load_whatif(options, loaded)
    planned = plan_scene(edited, params, with_metrics=options.metrics)
    logged = plan_scene(loaded, replace(params, keep_denoise_steps=False), with_metrics=options.metrics)
    x, y, heading = (float(v) for v in loaded.scene.current_frame.ego.pose_global)
    reference = Reference(logged.result, LOGGED_LABEL, logged.scores, token=loaded.scene.token, baseline=True,
                          ego_pose_global=(x, y, heading))
    return Replan(planned, reason="scene", reference=reference, label=WHATIF_LABEL, command_line=command_line,
                  lidar_colour=options.lidar_colour)


# ---------------------------------------------------------------------------------------------------- sensitivity


SENSITIVITY_ROWS_SHOWN = 5  # the table's top rows printed on stdout


def with_sensitivity(options: SceneOptions, replan: Replan, echo=typer.echo) -> Replan:
    """`--sensitivity`: every candidate what-if edit of the plan's scene planned and scored (with a progress
    bar), the ranked table's top rows printed, and the pass put on the re-plan (its summary and agent colours)."""
    if not options.sensitivity:
        return replan
    from goalflow_viz.whatif_sensitivity import run_sensitivity

    with ExitStack() as bars:
        bar = None

        def progress(done: int, total: int) -> None:
            nonlocal bar
            if bar is None:
                bar = bars.enter_context(typer.progressbar(length=total, label=f"sensitivity: {total} what-if "
                                                                              "edits", file=sys.stderr))
            elif done:
                bar.update(1)

        report = run_sensitivity(replan.planned.loaded, replan.params, progress, baseline=replan.planned,
                                 range_m=options.sensitivity_range)
    echo(report.markdown(top=SENSITIVITY_ROWS_SHOWN), nl=False)
    return replace(replan, sensitivity=report)


def scene_replan(options: SceneOptions, loaded: LoadedScene, params: PlanParams, command_line: str) -> Replan:
    """Plan A (and plan B beside it, as its reference) as the one value every sink logs; with `--edit`, the
    what-if plan and the logged scene's plan (`whatif_replan`)."""
    from goalflow_viz.planned_scene import plan_scene
    from goalflow_viz.replan import Replan

    if options.edits:
        return whatif_replan(options, loaded, params, command_line)

    planned = plan_scene(loaded, params, with_metrics=options.metrics)
    reference = plan_b(options, loaded, planned)
    label = "" if reference is None else f"A: {plan_label(loaded.model, planned.params)}"
    return Replan(planned, reason="scene", reference=reference, label=label, command_line=command_line,
                  lidar_colour=options.lidar_colour)


def check_interactive_flags(save: Path | None, connect: str | None, spawn: bool, goal_scores: Path | None) -> None:
    """InvalidParameter for viewer flags that contradict `--interactive` (it serves; `--serve` is implied)."""
    clashes = [flag for flag, on in (("--save", save is not None), ("--connect", connect is not None),
                                     ("--spawn", spawn), ("--goal-scores", goal_scores is not None)) if on]
    if clashes:
        raise InvalidParameter(f"--interactive serves its own viewer; drop {' and '.join(clashes)} (the page's "
                               "save button downloads the current state as an .rrd)")


def run_interactive(options: SceneOptions, echo=typer.echo) -> None:
    """`scene TOKEN --interactive`: the interactive session of `goalflow-viz serve`, started on TOKEN with the
    plan flags as the widgets' starting values; blocks until Ctrl-C."""
    from goalflow_viz.interactive.servers import ServeConfig, serve_split

    config = ServeConfig(host=options.host, viser_port=options.viser_port, grpc_port=options.grpc_port,
                         web_port=options.web_port)
    serve_split(options.data, options.model, config, token=options.token, metrics=options.metrics,
                initial_changes=dict(options.plan_changes), echo=echo, metrics_config=options.scoring.config(),
                provisional_samples=options.provisional_samples)


def check_viewer_ready(options: SceneOptions) -> None:
    """Fail before minutes of loading, not after: a busy port, no viewer at --connect, --spawn without a display."""
    if options.mode is ViewerMode.SERVE:
        check_port_free(options.grpc_port, "Rerun gRPC", "--grpc-port", options.host)
        check_port_free(options.web_port, "Rerun web viewer", "--web-port", options.host)
    if options.mode is ViewerMode.CONNECT:
        check_viewer_reachable(options.connect_url)
    if options.mode is ViewerMode.SPAWN and not has_display():
        raise InvalidParameter("--spawn needs a display (none found: DISPLAY/WAYLAND_DISPLAY unset); use --serve "
                               "and open the printed URL, or --save FILE.rrd")


def load_scene(options: SceneOptions, echo=typer.echo) -> LoadedScene:
    """Open the split, load the model, and read and encode the scene (a bad token fails before the model loads;
    a camera fault is reported before the encoder runs)."""
    from goalflow_viz.data_source import open_dataset
    from goalflow_viz.encode_progress import TerminalEncodeProgress
    from goalflow_viz.model_source import RANDOM_WEIGHTS_WARNING, load_planner
    from goalflow_viz.planned_scene import open_loaded_scene

    start = time.perf_counter()
    metrics_config = options.scoring.config()
    opened = open_dataset(options.data)
    index_ms = (time.perf_counter() - start) * 1e3
    if options.token is not None:
        opened.dataset.index_row(options.token)
    model = load_planner(options.model)
    if model.random_weights:
        echo(loud_warning(RANDOM_WEIGHTS_WARNING), err=True)
    loaded = open_loaded_scene(opened, options.token, model, metrics_config)
    loaded.timings_ms = {"model_load": model.load_ms, "index": index_ms, **loaded.timings_ms}
    loaded.goal_scores_dir = options.goal_scores
    check_scene_edits(options, loaded)
    with TerminalEncodeProgress(sys.stderr) as progress:  # the official model takes tens of seconds on a CPU
        loaded.encode_progress = progress.callback
        loaded.sensors  # noqa: B018 - read first: a camera fault is reported before the encoder runs
        loaded.encoding  # noqa: B018
    return loaded


def recording_params(options: SceneOptions, loaded: LoadedScene) -> PlanParams:
    """Plan A's parameters: the checkpoint's defaults with the plan flags."""
    changes = dict(options.plan_changes)
    changes.setdefault("keep_denoise_steps", True)  # a recording is scrubbed at leisure: keep every x_t
    return loaded.default_params(**changes)


def save_scene(options: SceneOptions, replan: Replan, start: float, echo=typer.echo) -> Path:
    """`--save FILE` alone: write the finished file."""
    from goalflow_viz.recording.sinks import write_replan

    assert options.save is not None
    path = write_replan(replan, options.save)
    echo(f"scene {replan.token}: wrote {path} ({path.stat().st_size / 1e6:.1f} MB) in "
         f"{time.perf_counter() - start:.1f} s; open it with `rerun {path}`")
    return path


def connect_viewer(options: SceneOptions, rec: Recording, echo=typer.echo) -> RerunServer | None:
    """Point `rec` at the viewer the mode asks for: a served one (returned, to stop later), a running one, or a
    spawned native one."""
    from goalflow_viz.recording.sinks import spawn_viewer

    if options.mode is ViewerMode.SERVE:
        warning = exposure_warning(options.host)
        if warning is not None:
            echo(f"WARNING: {warning}", err=True)
        server = start_rerun_server(options.host, options.grpc_port, options.web_port, exact_ports=True)
        rec.connect_grpc(server.grpc_uri)
        echo(f"Rerun web viewer: {server.web_url}")  # before logging: the page fills in as data streams
        echo(f"  {ssh_hint(server.web_port, server.grpc_port)}")
        return server
    if options.mode is ViewerMode.CONNECT:
        rec.connect_grpc(options.connect_url)
    else:
        spawn_viewer(rec, options.grpc_port, rerun_executable())
    return None


def serve_until_stopped(server: RerunServer, rec: Recording, echo=typer.echo) -> None:
    """Keep the served viewer up until Ctrl-C (or until Rerun's server stops), then stop it."""
    echo("serving; press Ctrl-C to stop", err=True)
    try:
        while server.process.poll() is None:
            time.sleep(0.5)
        echo("Rerun's server stopped", err=True)
    except KeyboardInterrupt:
        echo("stopped", err=True)
    finally:
        rec.disconnect()
        server.stop()


def stream_scene(options: SceneOptions, replan: Replan, start: float, echo=typer.echo) -> Path | None:
    """Stream the re-plan to the viewer (and `--save` the same recording); returns the saved file."""
    from goalflow_viz.recording.log_replan import log_replan
    from goalflow_viz.recording.sinks import new_recording, write_replan

    rec = new_recording()
    server = connect_viewer(options, rec, echo)
    log_replan(rec, replan)
    rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
    saved = None
    if options.save is not None:  # the same recording (id and plan) as the viewer got, written as a finished file
        saved = write_replan(replan, options.save, rec.get_recording_id())
        echo(f"wrote {saved}")
    echo(f"scene {replan.token}: logged in {time.perf_counter() - start:.1f} s")
    if server is None:
        rec.disconnect()
    else:
        serve_until_stopped(server, rec, echo)
    return saved


def run_scene(options: SceneOptions, command_line: str, echo=typer.echo) -> Path | None:
    """Load, encode, plan and stream one scene; returns the saved file (if any)."""
    if options.interactive:
        run_interactive(options, echo)
        return None
    check_viewer_ready(options)
    start = time.perf_counter()
    from goalflow_core.compute.thread_policy import ThreadPolicy

    ThreadPolicy().apply()  # the batch workers' thread rule: fewer threads where other work holds the cores
    loaded = load_scene(options, echo)
    replan = with_sensitivity(options, scene_replan(options, loaded, recording_params(options, loaded),
                                                    command_line), echo)
    if options.mode is ViewerMode.SAVE:
        return save_scene(options, replan, start, echo)
    return stream_scene(options, replan, start, echo)


def check_goal_flags(goal: str | None, goal_source: GoalSource | None) -> tuple[float, float] | None:
    """The --goal override point, checked against --goal-source."""
    goal_xy = parse_goal(goal)
    if goal_xy is not None and goal_source not in (None, GoalSource.OVERRIDE):
        raise InvalidParameter(f"--goal sets an override goal; it contradicts --goal-source {goal_source.value}")
    if goal_source is GoalSource.OVERRIDE and goal_xy is None:
        raise InvalidParameter("--goal-source override needs --goal X,Y")
    return goal_xy


def check_output_flags(save: Path | None, interactive: bool, connect: str | None, spawn: bool,
                       goal_scores: Path | None, comparing: bool) -> None:
    """A --save name that is no .rrd or cannot be written (said now, not after minutes of loading), and flags
    that contradict --interactive."""
    if save is not None and save.suffix != ".rrd":
        raise InvalidParameter(f"--save {save}: the file name must end in .rrd")
    if save is not None:
        check_output_file(save, "--save")
    if interactive:
        check_interactive_flags(save, connect, spawn, goal_scores)
        if comparing:
            raise InvalidParameter("--compare/--compare-checkpoint record two plans into one recording; with "
                                   "--interactive use the page's \"Pin as reference\" button instead")


@with_option_bundles
def scene_command(
    *,
    token: Annotated[str | None, typer.Argument(help="Scene token (current frame); default: the split's first.")]
    = None,
    data: DataOptions,
    model: ModelOptions,
    plan: PlanOptions,
    goal: Annotated[str | None, typer.Option(help="Goal override X,Y in metres (current ego frame).")] = None,
    goal_source: Annotated[GoalSource | None, typer.Option(help="Where the goal comes from.")] = None,
    save: Annotated[Path | None, typer.Option(help="Write the recording to FILE.rrd (alone: write and exit).")]
    = None,
    serve: Annotated[bool, typer.Option(help="Serve the web viewer + gRPC on localhost, print the URL.")] = False,
    connect: Annotated[str | None, typer.Option(help=f"Stream to a running viewer (e.g. {DEFAULT_CONNECT_URL}).")]
    = None,
    spawn: Annotated[bool, typer.Option(help="Start the native Rerun viewer (needs a display).")] = False,
    web_port: Annotated[int, typer.Option(help="Web viewer port for --serve (0 = any free port).")]
    = DEFAULT_WEB_PORT,
    grpc_port: Annotated[int, typer.Option(help="gRPC port for --serve / --spawn (0 = any free port).")]
    = DEFAULT_GRPC_PORT,
    host: Annotated[str, typer.Option(help="Interface the served viewer (and the --interactive page) listens "
                                           "on; anything but loopback is reachable from other machines.")]
    = "127.0.0.1",
    denoise_steps: Annotated[bool | None, typer.Option(
        help="Log every x_t on a denoise_step timeline (default: on; off with --interactive, where every "
             "re-plan would log them).")] = None,
    metrics: MetricsOption = True,
    scoring: AnyScoringOptions,
    lidar_colour: Annotated[LidarColour, typer.Option(help="Colour the LiDAR cloud by height or intensity.")]
    = LidarColour.HEIGHT,
    goal_scores: Annotated[Path | None, typer.Option(help="The release's goal_point_scores folder (im/, dac/ "
                                                          "per-token .npy) instead of the navi model.")] = None,
    interactive: Annotated[bool, typer.Option(help="Open the Viser control page (sliders re-plan live into "
                                                   "the served Rerun viewer); Ctrl-C stops.")] = False,
    viser_port: Annotated[int, typer.Option(help="Viser control page port for --interactive (next free one "
                                                 "if taken; 0 = any).")] = DEFAULT_VISER_PORT,
    compare_checkpoint: Annotated[str | None, typer.Option(
        help="Plan B's checkpoint ('demo' or a file): record it beside plan A on the same scene (B in magenta "
             "at /world/plan/reference, both plans' metrics under /metrics/a|b).")] = None,
    compare: Annotated[str | None, typer.Option(
        help="Plan B's parameter changes from plan A's, FIELD=VALUE,... (e.g. sigma=0.2,steps=1; shadow=off, "
             "goal_source=none, goal=X;Y): record both plans side by side.", callback=compare_flag_check)]
    = None,
    edit: Annotated[list[str] | None, typer.Option(
        "--edit", help="A what-if edit of the scene the model sees (repeatable, applied in order): remove=TRACK, "
                       "move=TRACK:DX,DY[,DYAW_DEG], shift=TRACK:SECONDS, add=X,Y,YAW_DEG,SPEED, "
                       "light=CONNECTOR:red|green, command=left|straight|right, ego_speed=M_S, "
                       "ego_start=DX,DY[,DYAW_DEG] (metres and degrees, current ego frame). Records the edited "
                       "plan beside the logged scene's plan.", callback=edit_flag_check)] = None,
    sensitivity: Annotated[bool, typer.Option(
        help="What the plan depends on: plan and score the scene with each agent within the planning range "
             "removed, each on-route light flipped and each other command; rank the edits by how much they change "
             "the plan, print the top rows, put the table in the summary and colour the agents by it.")] = False,
    sensitivity_range: Annotated[float, typer.Option(
        min=0.0, help="--sensitivity: try the agents within this many metres of the ego (a square, ego frame; "
                      "the model's BEV / LiDAR reach 32 m), and those within 8 m of the plan.")] = 32.0,
    provisional_samples: ProvisionalSamplesOption = None,
) -> None:
    """Stream everything GoalFlow saw and decided for one scene to Rerun (and/or save an .rrd)."""
    goal_xy = check_goal_flags(goal, goal_source)
    check_output_flags(save, interactive, connect, spawn, goal_scores,
                       comparing=compare_checkpoint is not None or compare is not None)
    check_edit_flags(edit, interactive, compare_checkpoint is not None or compare is not None, goal_scores)
    if sensitivity and interactive:
        raise InvalidParameter("--sensitivity records its table into a file or viewer; drop --interactive")
    if provisional_samples is not None and not interactive:
        raise InvalidParameter("--provisional-samples sets how the --interactive page shows a re-plan; add "
                               "--interactive or drop it")
    options = SceneOptions(
        token=token, data=data.spec(), model=model.spec(),
        plan_changes=tuple(plan.changes(goal_xy=goal_xy, goal_source=goal_source,
                                        keep_denoise_steps=denoise_steps).items()),
        save=save, mode=ViewerMode.SERVE if interactive else choose_mode(save, serve, connect, spawn, has_display()),
        connect_url=connect or DEFAULT_CONNECT_URL, web_port=web_port, grpc_port=grpc_port, metrics=metrics,
        lidar_colour=lidar_colour.value, goal_scores=goal_scores, interactive=interactive, viser_port=viser_port,
        host=host, model_b=None if compare_checkpoint is None else model.with_checkpoint(compare_checkpoint).spec(),
        compare_changes=None if compare is None else tuple(parse_compare_params(compare).items()), scoring=scoring,
        edits=tuple(edit or ()), sensitivity=sensitivity, sensitivity_range=sensitivity_range,
        provisional_samples=provisional_samples,
    )
    run_scene(options, "goalflow-viz " + shlex.join(sys.argv[1:]))


def register(app: typer.Typer) -> None:
    app.command("scene")(scene_command)
