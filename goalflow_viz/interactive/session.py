"""The interactive session: a scene source, a planner, Rerun recordings and a Viser control page, wired together.

Data flow (one way): a widget changes -> `RequestGate` -> `ReplanWorker.submit(ReplanRequest)` (latest wins) ->
on the worker thread: load + `encode` only when the token changed (its stages shown on the page as they run), then
`plan`, Rerun logging on the `replan` timeline, and the Viser preview/status update. A slider move therefore
re-enters at `plan`, never at the reader.

Progressive re-plans: when a plan would be slow (`GoalFlowPlanner.estimate_plan(...).progressive`, e.g. the
official model on a CPU or a large M), `plan_progressive` first gives the plan of the first K samples. It is
scored, logged and shown at the re-plan's own index, labelled provisional ("provisional: 8 of 128 samples") on
the page, in `/plan_decision`, the summary and the Log view; the full plan follows at the same index, so it is the
latest row there and the timeline ends with final plans. A newer request waiting after the provisional stage drops
the full plan (the iterator is closed; that index keeps its labelled provisional). Only full plans become
`history`, the pin and the saved snapshot.

Each scene gets its own Rerun recording (one per token, one shared application id and blueprint), made by
`recording_for(token)`, so a scene switch never mixes static map data of two scenes and every scene keeps its own
`replan` history. `interactive.servers.serve_interactive` adds the servers (Viser and Rerun's gRPC + web viewer on
free ports, both URLs printed, Ctrl-C stops everything).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import rerun as rr
import viser

from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import Scene
from goalflow_core.errors import GoalflowError, SceneNotFound
from goalflow_core.metrics.scoring import PlanScores
from goalflow_core.model.flow_cache import FlowCache
from goalflow_core.model.types import PlanParams, PlanResult, SceneEncoding
from goalflow_viz.data_source import describe_dataset
from goalflow_viz.encode_progress import EncodeProgressDisplay
from goalflow_viz.interactive import replan_log
from goalflow_viz.interactive.controls import (
    ActionButtons,
    MessageBoard,
    PinControls,
    PlanControls,
    RequestGate,
    SceneNavigator,
    StatusPanel,
)
from goalflow_viz.interactive.preview import PreviewContext, PreviewLegend, PreviewManager
from goalflow_viz.interactive.worker import ReplanWorker
from goalflow_viz.model_source import LoadedPlanner, ScenePlanner
from goalflow_viz.planned_scene import (
    PlannedScene,
    SceneSession,
    comparison_markdown,
    metric_rows,
    named_scores,
    output_metrics,
    param_differences,
)
from goalflow_viz.recording import paths
from goalflow_viz.recording.scene_log import log_planned_scene, log_replanned_scene


class SceneSource(Protocol):
    """What the session needs of a dataset (`goalflow_core.data.openscene.NavsimDataset` has this shape)."""

    def tokens(self) -> list[str]: ...

    def load_scene(self, token: str) -> Scene: ...


RecordingFactory = Callable[[str], rr.RecordingStream]
MetricsFn = Callable[[SceneSession, PlanResult], "PlanScores | None"]
# A plan to install as each loaded scene's reference, and its label (e.g. "B (demo (sigma=0.3))"), or None.
SceneReferenceFn = Callable[[SceneSession], "tuple[PlanResult, str] | None"]
COMMAND_LINE = "goalflow-viz (interactive)"  # what the scene summary names as the command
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
        index: the value on the `replan` timeline (1-based, per scene); 0 for a plan made outside this page's
            re-plans (the reference plan B of `serve --triage`).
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


def shown_metrics(scores: PlanScores | None) -> dict[str, dict[str, float]] | None:
    """The output's and the scorer's chosen trajectory's metrics (the page shows both), or None."""
    if scores is None:
        return None
    shown = {name: scores.named[name] for name in ("output", "chosen") if name in scores.named}
    return metric_rows(scores.scores, shown)


@dataclass
class _LoadedScene:
    session: SceneSession
    recording: rr.RecordingStream
    last: ReplanRecord | None = None
    flows: FlowCache = field(default_factory=FlowCache)  # slider moves that leave a flow's inputs reuse it

    @property
    def token(self) -> str:
        return self.session.scene.token


class InteractiveSession:
    """One Viser page driving one planner over a list of scenes; all heavy work on one worker thread.

    Args:
        server: a started Viser server (the session adds its GUI and scene nodes).
        source: the scenes (`tokens()`, `load_scene(token)`).
        planner: a `model_source.LoadedPlanner` (or a bare planner): `encode(scene)` once per scene,
            `plan(encoding, params)` per re-plan.
        recording_for: the Rerun recording of a token (called once per token, on the worker thread).
        initial_token: the first scene (default: the source's first token).
        defaults: the checkpoint's plan parameters (the reset target); default: the planner config's `plan`.
        initial_params: what the widgets start at (e.g. from command-line flags); default `defaults`.
        metrics_fn: the plan's scores (None while no metrics exist for the scene); default: the named
            trajectories' rows of `score_plan`.
        data_description: where the scenes come from, for the summary (default: from the source).
        provisional_samples: K of a progressive re-plan's provisional stage: None lets the planner's
            `estimate_plan` decide (provisional only for slow plans), 0 never, K > 0 always (when K < M).
    """

    def __init__(
        self, server: viser.ViserServer, source: SceneSource, planner: ScenePlanner | LoadedPlanner,
        recording_for: RecordingFactory, *, initial_token: str | None = None, defaults: PlanParams | None = None,
        initial_params: PlanParams | None = None, metrics_fn: MetricsFn | None = None,
        data_description: str | None = None, provisional_samples: int | None = None,
    ) -> None:
        tokens = list(source.tokens())
        token = check_initial_token(tokens, initial_token)
        self.model = planner if isinstance(planner, LoadedPlanner) else LoadedPlanner.in_process(planner)
        self.server, self.source, self.planner = server, source, self.model.planner
        self._recording_for = recording_for
        self._metrics_fn = metrics_fn if metrics_fn is not None else named_scores
        if data_description is None:
            is_dataset = isinstance(source, NavsimDataset)
            data_description = describe_dataset(source, False) if is_dataset else type(source).__name__
        self._data_description = data_description
        self._provisional_samples = provisional_samples
        self.defaults = defaults or getattr(getattr(self.planner, "config", None), "plan", None) or PlanParams()
        self.history: list[ReplanRecord] = []  # the newest HISTORY_LIMIT re-plans, oldest first
        self._replan_counts: dict[str, int] = {}  # token -> last index on its `replan` timeline
        self.encode_count = 0
        self._loaded: _LoadedScene | None = None
        self._recordings: dict[str, rr.RecordingStream] = {}
        self._logged_scenes: set[str] = set()  # tokens whose recording holds the scene's streams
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
        self.navigator = SceneNavigator(server, self.gate, self.messages, tokens, token, on_switch=self._on_switch)
        self.plan_controls = PlanControls(server, self.gate, self.messages, initial_params or self.defaults)
        self.actions = ActionButtons(server, self.gate, self.plan_controls, self.defaults, self._request_save)
        self.pin = PinControls(server, on_pin=lambda: self.worker.run_task(self._pin_current),
                               on_unpin=lambda: self.worker.run_task(self._unpin))
        self.pinned: ReplanRecord | None = None  # the reference plan of the loaded scene (worker thread writes)
        self.pinned_label = ""  # how the views and the comparison table name it ("pinned #3", "B (...)")
        # set before `start`: made on the worker thread right after each scene load (`set_reference`)
        self.reference_for_scene: SceneReferenceFn | None = None
        self.preview = PreviewManager(server)
        self.legend = PreviewLegend(server)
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
        return None if self._loaded is None else self._loaded.token

    @property
    def loaded_encoding(self) -> SceneEncoding | None:
        return None if self._loaded is None else self._loaded.session.encoding

    def recording(self, token: str) -> rr.RecordingStream | None:
        return self._recordings.get(token)

    # -- any thread: widgets -> one request ------------------------------------------------------------------

    def _submit(self, reason: str) -> None:
        # Read the widgets and submit under one lock: whichever callback submits last read the newest values.
        with self._submit_lock:
            request = ReplanRequest(self.navigator.token, self.plan_controls.params(), reason, time.perf_counter())
            self.worker.submit(request)

    def _on_switch(self, token: str) -> None:
        """A scene change (inside its one request): the goal override is of the old scene's ego frame, so it goes;
        the plan parameters stay; the pin goes with the scene (`_load`)."""
        what = self.plan_controls.reset_goal_override(self.defaults)
        pin = "; the pinned reference is cleared (it belongs to the previous scene)" if self.pinned else ""
        if self.reference_for_scene is not None:
            pin = "; the reference plan is made again for this scene"
        self.messages.show(f"scene changed to {token}: {what}{pin}")

    def _request_save(self, client: viser.ClientHandle | None) -> None:
        self.worker.run_task(lambda: self._save_current(client))

    # -- worker thread ---------------------------------------------------------------------------------------

    def _load(self, token: str) -> _LoadedScene:
        self.status.show_loading(token, "reading the scene")
        scene = self.source.load_scene(token)
        # every stage on the page from the start: a page that says nothing for seconds looks broken
        with EncodeProgressDisplay(lambda line, _final: self.status.show_loading(token, line),
                                   show_after_s=0.0) as progress:
            scene_session = SceneSession(scene, self.model, self._data_description,
                                         encode_progress=progress.callback)
            scene_session.encoding  # noqa: B018 - encode now, once per scene visit
        self.encode_count += 1
        if token not in self._recordings:
            self._recordings[token] = self._recording_for(token)
        loaded = _LoadedScene(scene_session, self._recordings[token])
        if self.pinned is not None:
            self.pinned = None
            self.pin.show_unpinned("the last pin was cleared by the scene change")
        self.preview.set_scene(PreviewContext.of_scene(scene_session))
        scores = scene_session.encoding.goal_scores
        self.plan_controls.set_vocabulary(None if scores is None else scores.vocabulary)
        return loaded

    def _log(self, loaded: _LoadedScene, planned: PlannedScene, index: int) -> None:
        """The plan into the scene's recording at `index`; the first plan of a scene brings the scene with it."""
        token = loaded.token
        if token in self._logged_scenes:
            log_replanned_scene(loaded.recording, planned, replan=index, command_line=COMMAND_LINE)
        else:
            log_planned_scene(loaded.recording, planned, replan=index, command_line=COMMAND_LINE)
            self._logged_scenes.add(token)

    def _plan_stages(self, loaded: _LoadedScene, params: PlanParams) -> Iterator[PlanResult]:
        """The plan of `params`: a provisional result first when the planner splits it, then the full one."""
        progressive = getattr(self.planner, "plan_progressive", None)
        if progressive is None:  # a planner without stages: one full plan
            return iter([self.planner.plan(loaded.session.encoding, params, cache=loaded.flows)])
        return progressive(loaded.session.encoding, params, cache=loaded.flows,
                           provisional_samples=self._provisional_samples)

    def _handle(self, request: ReplanRequest) -> None:
        started = time.perf_counter()
        if self._loaded is None or self._loaded.token != request.token:
            self._loaded = self._load(request.token)
            self._install_scene_reference(self._loaded)
        loaded = self._loaded
        load_ms = (time.perf_counter() - started) * 1e3
        t_plan = time.perf_counter()
        stages = self._plan_stages(loaded, request.params)
        index: int | None = None
        first_shown_ms: float | None = None
        try:
            while True:
                result = next(stages, None)
                if result is None:
                    return
                if index is None:  # a scene seen before continues its timeline; one index per request
                    index = self._replan_counts.get(request.token, 0) + 1
                    self._replan_counts[request.token] = index
                latency = {"queue": (started - request.submitted_s) * 1e3, "load": load_ms,
                           "plan": (time.perf_counter() - t_plan) * 1e3}
                if first_shown_ms is not None:
                    latency["provisional_shown"] = first_shown_ms
                self._show(loaded, request, index, result, latency)
                if not result.provisional:
                    return
                first_shown_ms = latency["total"]
                if self.worker.newer_request_waiting:  # a newer slider value: the full plan is not wanted
                    return
                load_ms, t_plan = 0.0, time.perf_counter()
        finally:
            close = getattr(stages, "close", None)
            if close is not None:
                close()

    def _show(self, loaded: _LoadedScene, request: ReplanRequest, index: int, result: PlanResult,
              latency: dict[str, float]) -> None:
        """Score one plan stage, log it at `index` and update the page; a full plan becomes the scene's last."""
        t_planned = time.perf_counter()
        planned = PlannedScene(loaded.session, result, self._metrics_fn(loaded.session, result))
        t_scored = time.perf_counter()
        latency["metrics"] = (t_scored - t_planned) * 1e3
        if (sel := selection_ms(result)) is not None:
            latency["selection"] = sel
        row = output_metrics(planned.scores)
        self._log(loaded, planned, index)
        if self.pinned is not None:
            replan_log.log_reference(loaded.recording, planned.scene, self.pinned.result, self.pinned_label, index)
        replan_log.log_replan(loaded.recording, planned, index, request.reason, latency, metrics=row)
        t_logged = time.perf_counter()
        latency["rerun"] = (t_logged - t_scored) * 1e3

        self.preview.update(result, request.params)
        self.plan_controls.show_goal(result.goal_xy)
        self.status.show_plan(index, result, latency)
        self.status.show_metrics(shown_metrics(planned.scores))
        t_shown = time.perf_counter()
        latency["viser"] = (t_shown - t_logged) * 1e3
        latency["total"] = (t_shown - request.submitted_s) * 1e3
        self.status.show_plan(index, result, latency)
        replan_log.log_latency(loaded.recording, planned, index, latency)
        if result.provisional:
            return
        loaded.last = ReplanRecord(index, request.token, request.reason, request.params, result, latency, row)
        if self.pinned is not None:
            self.pin.show_comparison(self.comparison_text(loaded.last))
        self.history.append(loaded.last)
        del self.history[:-HISTORY_LIMIT]  # results can hold every x_t: keep memory bounded in long sessions

    def comparison_text(self, current: ReplanRecord) -> str:
        """The pinned plan against `current`: Δ PDMS, what changed, and a metrics table with deltas (markdown)."""
        assert self.pinned is not None
        pinned = self.pinned
        what = f"re-plan **#{pinned.index}**" if pinned.index else f"**{self.pinned_label}**"
        return (f"reference: {what} (magenta in both viewers)\n\n"
                + comparison_markdown(self.pinned_label, pinned.metrics, f"current #{current.index}",
                                      current.metrics, param_differences(pinned.params, current.params)))

    def set_reference(self, reference: ReplanRecord, label: str) -> None:
        """Make `reference` the loaded scene's reference plan, named `label`: drawn in magenta in both viewers and
        compared with every later re-plan until Unpin, another pin or a scene change (worker thread)."""
        loaded = self._loaded
        self.pinned, self.pinned_label = reference, label
        self.preview.show_reference(reference.result)
        if loaded is None or loaded.last is None:  # the scene's first plan logs it and fills the table
            self.pin.show_comparison(f"reference: **{label}**; compared with the first plan once it is made")
            return
        replan_log.log_reference(loaded.recording, loaded.session.scene, reference.result, label, loaded.last.index)
        self.pin.show_comparison(self.comparison_text(loaded.last))

    def _install_scene_reference(self, loaded: _LoadedScene) -> None:
        """The reference plan `reference_for_scene` makes for a freshly loaded scene, scored as the page scores."""
        if self.reference_for_scene is None:
            return
        self.status.show_loading(loaded.token, "planning the reference plan")
        try:
            made = self.reference_for_scene(loaded.session)
        except GoalflowError as exc:  # the page's own plan still follows
            self.messages.show(f"the reference plan failed: {exc}")
            return
        if made is None:
            return
        result, label = made
        metrics = output_metrics(self._metrics_fn(loaded.session, result))
        self.set_reference(ReplanRecord(0, loaded.token, label, result.params, result, {}, metrics), label)

    def _pin_current(self) -> None:
        """Keep the loaded scene's last plan as the reference (worker thread: serialised with re-plans)."""
        loaded = self._loaded
        if loaded is None or loaded.last is None:
            self.messages.show("nothing to pin yet: wait for the first plan")
            return
        self.set_reference(loaded.last, f"pinned #{loaded.last.index}")
        self.messages.show(f"pinned re-plan #{loaded.last.index} as the reference; later re-plans are compared "
                           "with it until Unpin (a scene change unpins)")

    def _unpin(self) -> None:
        loaded = self._loaded
        if self.pinned is None:
            return
        self.pinned = None
        if loaded is not None and loaded.last is not None:
            replan_log.log_reference(loaded.recording, loaded.session.scene, None, "", loaded.last.index)
        self.preview.show_reference(None)
        self.pin.show_unpinned()

    def _save_current(self, client: viser.ClientHandle | None) -> None:
        """Log the loaded scene and its last plan into a fresh in-memory recording and send it to the browser."""
        loaded = self._loaded
        if loaded is None or loaded.last is None:
            self.messages.show("nothing to save yet: wait for the first plan")
            return
        last = loaded.last
        data = snapshot_rrd(PlannedScene(loaded.session, last.result), last)
        filename = f"goalflow_{loaded.token}_replan{last.index}.rrd"
        target = client if client is not None else self.server
        target.send_file_download(filename, data)
        self.last_saved = (filename, data)
        self.messages.show(f"saved {filename} ({len(data) / 1e6:.1f} MB)")

    def _on_worker_error(self, request: ReplanRequest | None, exc: BaseException) -> None:
        what = "re-plan" if request is not None else "task"
        detail = str(exc) if isinstance(exc, GoalflowError) else f"{type(exc).__name__}: {exc}"
        self.messages.show(f"{what} failed: {detail}")
        if request is not None and self._loaded is not None and self._loaded.token != request.token:
            self.navigator.revert_to(self._loaded.token)  # a failed scene switch: stay on the loaded scene


def snapshot_rrd(planned: PlannedScene, record: ReplanRecord) -> bytes:
    """The .rrd bytes of one scene plus one re-plan (a self-contained snapshot of the page's state)."""
    rec = rr.RecordingStream(paths.APPLICATION_ID, recording_id=f"{planned.scene.token}-replan{record.index}",
                             send_properties=False)
    stream = rec.binary_stream()
    log_planned_scene(rec, planned, replan=record.index, command_line=COMMAND_LINE)
    replan_log.log_replan(rec, planned, record.index, record.reason, record.latency_ms)
    data = stream.read(flush=True) or b""
    rec.disconnect()
    return data
