"""The interactive session: a scene source, a planner, Rerun recordings and a Viser control page, wired together.

Data flow (one way): a widget changes -> `RequestGate` -> `ReplanWorker.submit(ReplanRequest)` (latest wins) ->
on the worker thread: load + `encode` only when the token changed, then `plan`, Rerun logging on the `replan`
timeline, and the Viser preview/status update. A slider move therefore re-enters at `plan`, never at the reader.

Each scene gets its own Rerun recording (one per token, one shared application id and blueprint), made by
`recording_for(token)`, so a scene switch never mixes static map data of two scenes and every scene keeps its own
`replan` history. `interactive_serve.serve_interactive` adds the servers (Viser and Rerun's gRPC + web viewer on free
ports, both URLs printed, Ctrl-C stops everything).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import rerun as rr
import viser

from goalflow_core.data.types import Scene
from goalflow_core.errors import GoalflowError, SceneNotFound
from goalflow_core.model.flow_cache import FlowCache
from goalflow_core.model.types import PlanParams, PlanResult, SceneEncoding
from goalflow_viz.interactive import replan_log
from goalflow_viz.interactive.controls import (
    ActionButtons,
    MessageBoard,
    PlanControls,
    RequestGate,
    SceneNavigator,
    StatusPanel,
)
from goalflow_viz.interactive.preview import PreviewManager, goal_final_score
from goalflow_viz.interactive.scene import (
    MetricsFn,
    SceneLogger,
    as_loaded_planner,
    log_output_metrics,
    log_scene_context,
    log_scene_summary,
    metrics_line,
    metrics_table,
    preview_context,
    score_named_trajectories,
)
from goalflow_viz.interactive.worker import ReplanWorker
from goalflow_viz.recording import paths, streams
from goalflow_viz.session import LoadedPlanner, SceneSession, describe_dataset


class ScenePlanner(Protocol):
    """What the session needs of a planner (`goalflow_core.model.goalflow.GoalFlowPlanner` has this shape)."""

    def encode(self, scene: Scene) -> SceneEncoding: ...

    def plan(self, encoding: SceneEncoding, params: PlanParams, cache: FlowCache | None = None) -> PlanResult: ...


class SceneSource(Protocol):
    """What the session needs of a dataset (`goalflow_core.data.openscene.NavsimDataset` has this shape)."""

    def tokens(self) -> list[str]: ...

    def load_scene(self, token: str) -> Scene: ...


RecordingFactory = Callable[[str], rr.RecordingStream]
HISTORY_LIMIT = 500
BEV_CAMERA_POSITION = (-22.0, 0.0, 38.0)
BEV_CAMERA_LOOK_AT = (18.0, 0.0, 0.0)


@dataclass(frozen=True)
class ReplanRequest:
    """The whole desired state (not a delta), so dropping an older request loses nothing.

    Attributes:
        token: the scene to plan on.
        params: the parameters to plan with.
        reason: which widget asked (for the summary).
        submitted_s: `time.perf_counter()` when the widget fired.
    """

    token: str
    params: PlanParams
    reason: str
    submitted_s: float


@dataclass(frozen=True)
class ReplanRecord:
    """One finished re-plan, as the session remembers it.

    Attributes:
        index: the value on the `replan` timeline (1-based, per scene).
        token / reason / params: from the request.
        result: the planner's output.
        latency_ms: queue, load (+ encode on a scene change), plan, selection (the planner's own scorer timing),
            metrics, rerun, viser and total (widget event -> page updated), milliseconds.
        metrics: the output trajectory's nc, dac, ttc, ep, comfort, pdms, or None without a map.
    """

    index: int
    token: str
    reason: str
    params: PlanParams
    result: PlanResult
    latency_ms: dict[str, float]
    metrics: dict[str, float] | None = None


def check_initial_token(tokens: Sequence[str], initial_token: str | None) -> str:
    """The first scene to show; SceneNotFound (one line) for an empty split or an unknown token."""
    if not tokens:
        raise SceneNotFound("the scene source has no scenes; check the data root and split")
    token = initial_token if initial_token is not None else tokens[0]
    if token not in tokens:
        raise SceneNotFound(f"token {token} is not a scene of this split; run `goalflow-viz list` to see tokens")
    return token


def selection_ms(result: PlanResult) -> float | None:
    """The planner's own selection timing, whatever its stage is called (`select*`/`scor*`), else None."""
    hits = [ms for name, ms in result.timings_ms.items() if name.startswith(("select", "scor"))]
    return float(sum(hits)) if hits else None


@dataclass
class _LoadedScene:
    session: SceneSession
    recording: rr.RecordingStream
    last: ReplanRecord | None = None
    flows: FlowCache = field(default_factory=FlowCache)  # slider moves that leave a flow's inputs reuse it

    @property
    def scene(self) -> Scene:
        return self.session.scene

    @property
    def encoding(self) -> SceneEncoding:
        return self.session.encoding


class InteractiveSession:
    """One Viser page driving one planner over a list of scenes; all heavy work on one worker thread.

    Args:
        server: a started Viser server (the session adds its GUI and scene nodes).
        source: the scenes (`tokens()`, `load_scene(token)`).
        planner: a `session.LoadedPlanner` (or a bare planner): `encode(scene)` once per scene,
            `plan(encoding, params)` per re-plan.
        recording_for: the Rerun recording of a token (called once per token, on the worker thread).
        initial_token: the first scene (default: the source's first token).
        defaults: the checkpoint's plan parameters (the reset target); default: the planner config's `plan`.
        initial_params: what the widgets start at (e.g. from command-line flags); default `defaults`.
        scene_logger: logs a newly encoded scene's context into its recording (once per token).
        metrics_fn: the output trajectory's metrics (None while no metrics exist for the scene); None: off.
        data_description: where the scenes come from, for the summary (default: from the source).
    """

    def __init__(
        self, server: viser.ViserServer, source: SceneSource, planner: ScenePlanner | LoadedPlanner,
        recording_for: RecordingFactory, *, initial_token: str | None = None, defaults: PlanParams | None = None,
        initial_params: PlanParams | None = None,
        scene_logger: SceneLogger = log_scene_context, metrics_fn: MetricsFn | None = None,
        data_description: str | None = None,
    ) -> None:
        tokens = list(source.tokens())
        token = check_initial_token(tokens, initial_token)
        self.model = as_loaded_planner(planner)
        self.server, self.source, self.planner = server, source, self.model.planner
        self._recording_for = recording_for
        self._scene_logger = scene_logger
        self._metrics_fn = metrics_fn if metrics_fn is not None else score_named_trajectories
        if data_description is None:
            is_dataset = hasattr(source, "data_root") and hasattr(source, "split")
            data_description = describe_dataset(source, False) if is_dataset else type(source).__name__
        self._data_description = data_description
        self.defaults = defaults or getattr(getattr(self.planner, "config", None), "plan", None) or PlanParams()
        self.history: list[ReplanRecord] = []  # the newest HISTORY_LIMIT re-plans, oldest first
        self._replan_counts: dict[str, int] = {}  # token -> last index on its `replan` timeline
        self.encode_count = 0
        self._loaded: _LoadedScene | None = None
        self._recordings: dict[str, rr.RecordingStream] = {}
        self._submit_lock = threading.Lock()
        self.last_saved: tuple[str, bytes] | None = None

        server.gui.configure_theme(titlebar_content=None, control_width="medium", show_share_button=False)
        server.scene.set_up_direction("+z")
        # A bird's-eye view from behind the ego over the 0..50 m the plans cover (ego frame = Viser world).
        server.initial_camera.position = BEV_CAMERA_POSITION
        server.initial_camera.look_at = BEV_CAMERA_LOOK_AT
        server.initial_camera.up = (0.0, 0.0, 1.0)
        self.gate = RequestGate(self._submit)
        # What a re-plan did comes first on the page; the widgets that start one follow.
        self.status = StatusPanel(server)
        self.messages = MessageBoard(server)
        self.navigator = SceneNavigator(server, self.gate, self.messages, tokens, token)
        self.plan_controls = PlanControls(server, self.gate, self.messages, initial_params or self.defaults)
        self.actions = ActionButtons(server, self.gate, self.plan_controls, self.defaults, self._request_save)
        self.preview = PreviewManager(server)
        self.worker: ReplanWorker[ReplanRequest] = ReplanWorker(self._handle, on_error=self._on_worker_error)

    # -- lifecycle ---------------------------------------------------------------------------------------------

    def start(self) -> InteractiveSession:
        """Start the worker and plan the initial scene once."""
        self.worker.start()
        self.gate.request("start")
        return self

    def close(self) -> None:
        """Stop the worker (a running plan finishes), then flush every recording."""
        self.worker.stop()
        for rec in self._recordings.values():
            rec.flush(timeout_sec=5.0)

    def wait_idle(self, timeout: float = 30.0) -> bool:
        return self.worker.wait_idle(timeout)

    @property
    def loaded_token(self) -> str | None:
        return None if self._loaded is None else self._loaded.scene.token

    @property
    def loaded_encoding(self) -> SceneEncoding | None:
        return None if self._loaded is None else self._loaded.encoding

    def recording(self, token: str) -> rr.RecordingStream | None:
        return self._recordings.get(token)

    # -- any thread: widgets -> one request ------------------------------------------------------------------

    def _submit(self, reason: str) -> None:
        # Read the widgets and submit under one lock: whichever callback submits last read the newest values.
        with self._submit_lock:
            request = ReplanRequest(self.navigator.token, self.plan_controls.params(), reason, time.perf_counter())
            self.worker.submit(request)

    def _request_save(self, client: viser.ClientHandle | None) -> None:
        self.worker.run_task(lambda: self._save_current(client))

    # -- worker thread ---------------------------------------------------------------------------------------

    def _load(self, token: str, params: PlanParams) -> _LoadedScene:
        scene_session = SceneSession(self.source.load_scene(token), self.model, self._data_description)
        scene_session.encoding  # noqa: B018 - encode now, once per scene visit
        self.encode_count += 1
        rec = self._recordings.get(token)
        loaded = _LoadedScene(scene_session, rec if rec is not None else self._recording_for(token))
        if rec is None:
            self._recordings[token] = loaded.recording
            self._scene_logger(loaded.recording, scene_session, params)
        self.preview.set_scene(preview_context(scene_session))
        scores = scene_session.encoding.goal_scores
        self.plan_controls.set_vocabulary(None if scores is None else scores.vocabulary)
        return loaded

    def _handle(self, request: ReplanRequest) -> None:
        started = time.perf_counter()
        if self._loaded is None or self._loaded.scene.token != request.token:
            self._loaded = self._load(request.token, request.params)
        loaded = self._loaded
        t_plan = time.perf_counter()
        result = self.planner.plan(loaded.encoding, request.params, cache=loaded.flows)
        t_planned = time.perf_counter()
        metrics = self._metrics_fn(loaded.session, result)
        t_scored = time.perf_counter()

        index = self._replan_counts.get(request.token, 0) + 1  # a scene seen before continues its timeline
        self._replan_counts[request.token] = index
        frame_index, timestamp_us = streams.snapshot_time(loaded.scene)
        latency = {"queue": (started - request.submitted_s) * 1e3, "load": (t_plan - started) * 1e3,
                   "plan": (t_planned - t_plan) * 1e3, "metrics": (t_scored - t_planned) * 1e3}
        if (sel := selection_ms(result)) is not None:
            latency["selection"] = sel
        replan_log.log_replan(
            loaded.recording, index, request.token, request.reason, result, latency, frame_index, timestamp_us,
            vocabulary=None if loaded.encoding.goal_scores is None else loaded.encoding.goal_scores.vocabulary,
            ground_truth_goal=loaded.encoding.ground_truth_goal, metrics=metrics_line(metrics),
        )
        if metrics is not None:
            log_output_metrics(loaded.recording, metrics, result, frame_index, timestamp_us, index)
        log_scene_summary(loaded.recording, loaded.session, result, metrics)
        scores = loaded.encoding.goal_scores
        if scores is not None and _weights_changed(request.params, self.defaults):
            replan_log.log_final_score_cloud(loaded.recording, scores, goal_final_score(scores, request.params),
                                             frame_index, timestamp_us, index)
        t_logged = time.perf_counter()
        latency["rerun"] = (t_logged - t_scored) * 1e3

        self.preview.update(result, request.params)
        self.plan_controls.show_goal(result.goal_xy)
        self.status.show_plan(index, result, latency)
        self.status.show_metrics(metrics_table(metrics))
        t_shown = time.perf_counter()
        latency["viser"] = (t_shown - t_logged) * 1e3
        latency["total"] = (t_shown - request.submitted_s) * 1e3
        self.status.show_plan(index, result, latency)
        replan_log.log_latency(loaded.recording, index, latency, frame_index, timestamp_us)
        row = metrics_line(metrics)
        loaded.last = ReplanRecord(index, request.token, request.reason, request.params, result, latency,
                                   None if row is None else dict(row))
        self.history.append(loaded.last)
        del self.history[:-HISTORY_LIMIT]  # results can hold every x_t: keep memory bounded in long sessions

    def _save_current(self, client: viser.ClientHandle | None) -> None:
        """Log the loaded scene and its last plan into a fresh in-memory recording and send it to the browser."""
        loaded = self._loaded
        if loaded is None or loaded.last is None:
            self.messages.show("nothing to save yet: wait for the first plan")
            return
        last = loaded.last
        data = snapshot_rrd(loaded.session, last, self._scene_logger)
        filename = f"goalflow_{loaded.scene.token}_replan{last.index}.rrd"
        target = client if client is not None else self.server
        target.send_file_download(filename, data)
        self.last_saved = (filename, data)
        self.messages.show(f"saved {filename} ({len(data) / 1e6:.1f} MB)")

    def _on_worker_error(self, request: ReplanRequest | None, exc: BaseException) -> None:
        what = "re-plan" if request is not None else "task"
        detail = str(exc) if isinstance(exc, GoalflowError) else f"{type(exc).__name__}: {exc}"
        self.messages.show(f"{what} failed: {detail}")
        if request is not None and self._loaded is not None and self._loaded.scene.token != request.token:
            self.navigator.revert_to(self._loaded.scene.token)  # a failed scene switch: stay on the loaded scene


def _weights_changed(params: PlanParams, defaults: PlanParams) -> bool:
    keys = ("distance_weight", "dac_weight", "progress_weight")
    return any(getattr(params, k) != getattr(defaults, k) for k in keys)


def snapshot_rrd(scene_session: SceneSession, record: ReplanRecord, scene_logger: SceneLogger) -> bytes:
    """The .rrd bytes of one scene's context plus one re-plan (a self-contained snapshot of the page's state)."""
    scene, encoding = scene_session.scene, scene_session.encoding
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=f"{scene.token}-replan{record.index}",
                             send_properties=False)
    stream = rec.binary_stream()
    scene_logger(rec, scene_session, record.params)
    frame_index, timestamp_us = streams.snapshot_time(scene)
    scores = encoding.goal_scores
    replan_log.log_replan(rec, record.index, scene.token, record.reason, record.result, record.latency_ms,
                          frame_index, timestamp_us, vocabulary=None if scores is None else scores.vocabulary,
                          ground_truth_goal=encoding.ground_truth_goal)
    log_scene_summary(rec, scene_session, record.result, None)
    data = stream.read(flush=True) or b""
    rec.disconnect()
    return data
