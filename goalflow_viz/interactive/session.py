"""The interactive session: a scene source, a planner, Rerun recordings and a Viser control page, wired together.

Data flow (one way, one pass): a widget changes -> `RequestGate` -> `ReplanWorker.submit(ReplanRequest)` (latest
wins) -> on the worker thread, `_handle`: load + `encode` only when the token changed (its stages shown on the page
as they run), then `plan` and score, into one `Replan` value -> every view's `on_replan(replan)`, in order: the
Viser preview, the goal handle, the pin table, the status panel, then the scene's Rerun recording
(`recording.sinks.RerunSink`), which logs the re-plan's latency as its last call. A slider move therefore
re-enters at `plan`, never at the reader.

Progressive re-plans: when a plan would be slow (`GoalFlowPlanner.estimate_plan(...).progressive`, e.g. the
official model on a CPU or a large M), `plan_progressive` first gives the plan of the first K samples. It is
scored, shown and logged at the re-plan's own index, labelled provisional ("provisional: 8 of 128 samples") on
the page, in `/plan_decision`, the summary and the Log view; the full plan follows at the same index, so it is the
latest row there and the timeline ends with final plans. A newer request waiting after the provisional stage drops
the full plan (the iterator is closed; that index keeps its labelled provisional). Only full plans become
`history`, the pin and the saved snapshot.

The "metrics version" dropdown re-scores the last plan (and its reference) under another NAVSIM version without
re-planning (`rescore`, reason "metrics version"); later re-plans score under it too.

Pin and Unpin change the reference of the last plan: the same plan is shown again to every view with its new
reference (reason "pin" / "unpin"), so the page, the recording and a saved snapshot agree.

What-if edits (issue 26, `interactive.whatif`): the "What if" folder keeps the desired `SceneEdits` of the logged
scene (remove or drag an agent picked by a click on its outline, flip a light, set the command or the ego speed, any
`--edit` text); they travel in the request like the parameters, and the worker plans on the scene's what-if copy
(`LoadedScene.with_edits`: re-encoded, its sensors re-made, one copy per distinct edit list) with the page's
parameters. The first edit pins the logged scene's last plan as the reference ("original #N"), so the comparison
reads original against what-if; Reset edits plans the logged scene again (its encoding and flow cache kept, so the
plan is the logged one bit for bit). The recording logs an edited re-plan's scene again at its own index
(`RerunSink`). "What does the plan depend on?" runs the sensitivity pass of the shown plan
(`whatif_sensitivity.run_sensitivity`) as a task and shows the plan again with its ranked table.

Each scene gets its own Rerun recording (one per token, one shared application id and blueprint), made by
`recording_for(token)`, so a scene switch never mixes static map data of two scenes and every scene keeps its own
`replan` history. `interactive.servers.serve_interactive` adds the servers (Viser and Rerun's gRPC + web viewer on
free ports, both URLs printed, Ctrl-C stops everything).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import viser

from goalflow_core.compute.thread_policy import ThreadPolicy
from goalflow_core.data.openscene import NavsimDataset
from goalflow_core.data.types import Scene
from goalflow_core.edits.types import EditError, SceneEdits
from goalflow_core.errors import GoalflowError, SceneNotFound
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.metrics.previous_frame import ScenesByToken
from goalflow_core.metrics.scoring import PlanScores
from goalflow_core.model.flow_cache import FlowCache
from goalflow_core.model.types import PlanParams, PlanResult, SceneEncoding
from goalflow_viz.data_source import describe_dataset
from goalflow_viz.encode_progress import EncodeProgressDisplay
from goalflow_viz.interactive.controls import (
    ORIGINAL_LABEL,
    RESCORE_REASON,
    ActionButtons,
    MessageBoard,
    PinControls,
    PlanControls,
    RequestGate,
    SceneNavigator,
    ScoringControls,
    StatusPanel,
)
from goalflow_viz.interactive.preview import PreviewContext, PreviewLegend, PreviewManager
from goalflow_viz.interactive.whatif import WhatIfControls
from goalflow_viz.interactive.worker import ReplanWorker
from goalflow_viz.model_source import LoadedPlanner, ScenePlanner
from goalflow_viz.planned_scene import LoadedScene, PlannedScene, named_scores
from goalflow_viz.recording.sinks import Recording, RecordingFactory, RerunSink, snapshot_rrd
from goalflow_viz.replan import RecordingKind, Reference, Replan, ReplanLatency, ReplanRecord
from goalflow_viz.whatif_sensitivity import run_sensitivity


class SceneSource(Protocol):
    """What the session needs of a dataset (`goalflow_core.data.openscene.NavsimDataset` has this shape)."""

    def tokens(self) -> list[str]: ...

    def load_scene(self, token: str) -> Scene: ...


class ReplanView(Protocol):
    """One part of the page (or the recording) that shows a re-plan. `latency_stage`: the stage its time counts
    into ("viser"), or None for a view that stamps its own (the Rerun sink)."""

    latency_stage: str | None

    def on_replan(self, replan: Replan) -> None: ...


ScoresFn = Callable[[LoadedScene, PlanResult], "PlanScores | None"]
# A plan to install as each loaded scene's reference, and its label (e.g. "B (demo (sigma=0.3))"), or None.
SceneReferenceFn = Callable[[LoadedScene], "tuple[PlanResult, str] | None"]
COMMAND_LINE = "goalflow-viz (interactive)"  # what the scene summary names as the command
HISTORY_LIMIT = 500
BEV_CAMERA_POSITION = (-22.0, 0.0, 38.0)
BEV_CAMERA_LOOK_AT = (18.0, 0.0, 0.0)
SENSITIVITY_REASON = "sensitivity"  # the shown plan again, with its sensitivity report


@dataclass(frozen=True)
class ReplanRequest:
    """The whole desired state (not a delta), so dropping an older request loses nothing.

    Attributes:
        token: the scene to plan on.
        params: the parameters to plan with.
        reason: which widget asked (for the summary).
        submitted_s: `time.perf_counter()` when the widget fired.
        edits: the what-if edits of the logged scene to plan on (empty: the scene as logged).
    """

    token: str
    params: PlanParams
    reason: str
    submitted_s: float
    edits: SceneEdits = SceneEdits()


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
class _SceneOnPage:
    """The scene the page shows: its loaded state, its recording, its last full re-plan and its flow cache, and
    the what-if copy of it the page plans on while it has edits (with a flow cache of its own: a cache is tied to
    one encoding, and going back to the logged scene must still find the logged scene's flows)."""

    loaded: LoadedScene
    sink: RerunSink
    last: Replan | None = None
    flows: FlowCache = field(default_factory=FlowCache)  # slider moves that leave a flow's inputs reuse it
    variant: LoadedScene | None = None
    variant_flows: FlowCache = field(default_factory=FlowCache)

    @property
    def token(self) -> str:
        return self.loaded.scene.token

    def planned_on(self, edits: SceneEdits) -> tuple[LoadedScene, FlowCache]:
        """The scene to plan on for `edits` (EditError when they do not fit) and its flow cache: the logged scene
        without edits; the what-if copy, made once per distinct edit list (re-encoded, sensors re-made)."""
        if not edits:
            return self.loaded, self.flows
        if self.variant is None or self.variant.edits != edits:
            self.variant = self.loaded.with_edits(edits)
            self.variant_flows = FlowCache()
        return self.variant, self.variant_flows


class History:
    """The newest HISTORY_LIMIT full re-plans, oldest first (plans and figures, not scenes)."""

    latency_stage = None

    def __init__(self) -> None:
        self.records: list[ReplanRecord] = []

    def add(self, replan: Replan) -> None:
        self.records.append(ReplanRecord.of(replan))
        del self.records[:-HISTORY_LIMIT]  # results can hold every x_t: keep memory bounded in long sessions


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
        scores_fn: the plan's scores (None while no scores exist for the scene); default: the named
            trajectories' rows of `score_plan`.
        data_description: where the scenes come from, for the summary (default: from the source).
        provisional_samples: K of a progressive re-plan's provisional stage: None lets the planner's
            `estimate_plan` decide (provisional only for slow plans), 0 never, K > 0 always (when K < M).
        reference_for_scene: makes each freshly loaded scene's reference plan (e.g. an A/B triage's plan B).
        metrics_config: how scores are made at the start (`--metrics-version`, `--interpolated-states`); the
            page's "metrics version" dropdown switches the version (`rescore`). Default: v1.1.
        split: the split the scenes come from (`load_previous_scene`), for v2.2's extended comfort; None: EC NaN.
        thread_policy: the intra-op threads of each re-plan (default: adaptive, `ThreadPolicy()`: one thread fewer
            for every core another process keeps busy; it reads the machine while the worker waits).
    """

    def __init__(
        self, server: viser.ViserServer, source: SceneSource, planner: ScenePlanner | LoadedPlanner,
        recording_for: RecordingFactory, *, initial_token: str | None = None, defaults: PlanParams | None = None,
        initial_params: PlanParams | None = None, scores_fn: ScoresFn | None = None,
        data_description: str | None = None, provisional_samples: int | None = None,
        reference_for_scene: SceneReferenceFn | None = None, metrics_config: MetricsConfig | None = None,
        split: ScenesByToken | None = None, thread_policy: ThreadPolicy | None = None,
    ) -> None:
        tokens = list(source.tokens())
        token = check_initial_token(tokens, initial_token)
        self.model = planner if isinstance(planner, LoadedPlanner) else LoadedPlanner.in_process(planner)
        self.server, self.source, self.planner = server, source, self.model.planner
        self._recording_for = recording_for
        self._scores_fn = scores_fn if scores_fn is not None else named_scores
        self._reference_for_scene = reference_for_scene
        if data_description is None:
            is_dataset = isinstance(source, NavsimDataset)
            data_description = describe_dataset(source, False) if is_dataset else type(source).__name__
        self._data_description = data_description
        self._provisional_samples = provisional_samples
        self.metrics_config = metrics_config or MetricsConfig()
        self._split = split
        self.defaults = defaults or getattr(getattr(self.planner, "config", None), "plan", None) or PlanParams()
        self._history = History()
        self._replan_counts: dict[str, int] = {}  # token -> last index on its `replan` timeline
        self.encode_count = 0
        self._shown: _SceneOnPage | None = None
        self._sinks: dict[str, RerunSink] = {}
        self._submit_lock = threading.Lock()
        self.last_saved: tuple[str, bytes] | None = None
        self.pinned: Reference | None = None  # the reference plan of the loaded scene (worker thread writes)
        self._build_page(server, tokens, token, initial_params or self.defaults)
        self.threads = thread_policy if thread_policy is not None else ThreadPolicy()
        self.worker: ReplanWorker[ReplanRequest] = ReplanWorker(self._handle, on_error=self._on_worker_error,
                                                                on_idle=lambda: self.threads.observe())

    def _build_page(self, server: viser.ViserServer, tokens: list[str], token: str, initial: PlanParams) -> None:
        """The page's controllers and views, what a re-plan did first and the widgets that start one after."""
        server.gui.configure_theme(titlebar_content=None, control_width="medium", show_share_button=False)
        server.scene.set_up_direction("+z")
        # A bird's-eye view from behind the ego over the 0..50 m the plans cover (ego frame = Viser world).
        server.initial_camera.position = BEV_CAMERA_POSITION
        server.initial_camera.look_at = BEV_CAMERA_LOOK_AT
        server.initial_camera.up = (0.0, 0.0, 1.0)
        self.gate = RequestGate(self._submit)
        self.status = StatusPanel(server)
        self.messages = MessageBoard(server)
        self.navigator = SceneNavigator(server, self.gate, self.messages, tokens, token, on_switch=self._on_switch)
        self.plan_controls = PlanControls(server, self.gate, self.messages, initial)
        self.actions = ActionButtons(server, self.gate, self.plan_controls, self.defaults, self._request_save)
        self.pin = PinControls(server, on_pin=lambda: self.worker.run_task(self._pin_current),
                               on_unpin=lambda: self.worker.run_task(self._unpin))
        self.whatif = WhatIfControls(server, self.gate, self.messages,
                                     on_sensitivity=lambda: self.worker.run_task(self.run_sensitivity))
        self.plan_controls.click_claims.append(self.whatif.pick_at)  # a click on an agent picks it
        self.scoring = ScoringControls(server, self.metrics_config.version,
                                       on_change=lambda version: self.worker.run_task(lambda: self.rescore(version)))
        self.preview = PreviewManager(server)
        self.legend = PreviewLegend(server)
        # the order a re-plan reaches them; the status panel last of the page, so its total covers the page
        self.page_views: tuple[ReplanView, ...] = (self.preview, self.plan_controls, self.pin, self.whatif,
                                                   self.scoring, self.status)

    # -- lifecycle ---------------------------------------------------------------------------------------------

    def start(self) -> InteractiveSession:
        """Start the worker and plan the initial scene once."""
        self.worker.start()
        self.gate.request("start")
        return self

    def close(self) -> None:
        """Stop the worker (a running plan finishes), then flush every recording."""
        self.worker.stop()
        for sink in self._sinks.values():
            sink.flush()

    def wait_idle(self, timeout: float = 30.0) -> bool:
        return self.worker.wait_idle(timeout)

    @property
    def history(self) -> list[ReplanRecord]:
        """The newest full re-plans, oldest first."""
        return self._history.records

    @property
    def loaded_token(self) -> str | None:
        return None if self._shown is None else self._shown.token

    @property
    def loaded_encoding(self) -> SceneEncoding | None:
        return None if self._shown is None else self._shown.loaded.encoding

    @property
    def last_replan(self) -> Replan | None:
        """The loaded scene's last full re-plan as every view got it."""
        return None if self._shown is None else self._shown.last

    def recording(self, token: str) -> Recording | None:
        sink = self._sinks.get(token)
        return None if sink is None else sink.rec

    # -- any thread: widgets -> one request ------------------------------------------------------------------

    def _submit(self, reason: str) -> None:
        # Read the widgets and submit under one lock: whichever callback submits last read the newest values.
        with self._submit_lock:
            request = ReplanRequest(self.navigator.token, self.plan_controls.params(), reason, time.perf_counter(),
                                    self.whatif.edits)
            self.worker.submit(request)

    def _on_switch(self, token: str) -> None:
        """A scene change (inside its one request): the goal override is of the old scene's ego frame, so it goes;
        the plan parameters stay; the pin goes with the scene (`_load`)."""
        what = self.plan_controls.reset_goal_override(self.defaults)
        pin = "; the pinned reference is cleared (it belongs to the previous scene)" if self.pinned else ""
        if self._reference_for_scene is not None:
            pin = "; the reference plan is made again for this scene"
        dropped = self.whatif.forget()  # edits name the old scene's agents and lights
        edits = f"; {dropped} (they belong to the previous scene)" if dropped else ""
        self.messages.show(f"scene changed to {token}: {what}{pin}{edits}")

    def _request_save(self, client: viser.ClientHandle | None) -> None:
        self.worker.run_task(lambda: self._save_current(client))

    # -- worker thread ---------------------------------------------------------------------------------------

    def _load(self, token: str) -> _SceneOnPage:
        self.status.show_loading(token, "reading the scene")
        scene = self.source.load_scene(token)
        # every stage on the page from the start: a page that says nothing for seconds looks broken
        with EncodeProgressDisplay(lambda line, _final: self.status.show_loading(token, line),
                                   show_after_s=0.0) as progress:
            loaded = LoadedScene(scene, self.model, self._data_description, encode_progress=progress.callback,
                                 metrics_config=self.metrics_config, split=self._split)
            loaded.encoding  # noqa: B018 - encode now, once per scene visit
        self.encode_count += 1
        if token not in self._sinks:
            self._sinks[token] = RerunSink(self._recording_for(token))
        if self.pinned is not None:
            self.pinned = None
            self.pin.show_unpinned("the last pin was cleared by the scene change")
        self.preview.set_scene(PreviewContext.of_scene(loaded))
        self.whatif.set_scene(scene)
        scores = loaded.encoding.goal_scores
        self.plan_controls.set_vocabulary(None if scores is None else scores.vocabulary)
        shown = _SceneOnPage(loaded, self._sinks[token])
        self._install_scene_reference(shown)
        return shown

    def _plan_stages(self, loaded: LoadedScene, flows: FlowCache, params: PlanParams) -> Iterator[PlanResult]:
        """The plan of `params`: a provisional result first when the planner splits it, then the full one."""
        progressive = getattr(self.planner, "plan_progressive", None)
        if progressive is None:  # a planner without stages: one full plan
            return iter([self.planner.plan(loaded.encoding, params, cache=flows)])
        return progressive(loaded.encoding, params, cache=flows, provisional_samples=self._provisional_samples)

    def _handle(self, request: ReplanRequest) -> None:
        """One request: (load,) plan each stage, make its `Replan` and show it; a full plan becomes the last."""
        started = time.perf_counter()
        threads = self.threads.apply()  # for the load, the encode and the plan alike
        if self._shown is None or self._shown.token != request.token:
            self._shown = self._load(request.token)
        shown = self._shown
        loaded, flows = self._planned_on(shown, request.edits)
        latency = ReplanLatency(request.submitted_s, {"queue": (started - request.submitted_s) * 1e3,
                                                      "load": (time.perf_counter() - started) * 1e3}, threads)
        stages = self._plan_stages(loaded, flows, request.params)
        index = self._replan_counts.get(request.token, 0) + 1  # a scene seen before continues its timeline
        try:
            t_plan = time.perf_counter()
            for result in stages:
                self._replan_counts[request.token] = index
                latency.add("plan", (time.perf_counter() - t_plan) * 1e3)
                replan = self._replan_of(loaded, request, index, result, latency)
                self._present(shown, replan)
                if not result.provisional:
                    shown.last = replan
                    self._history.add(replan)
                    return
                if self.worker.newer_request_waiting:  # a newer slider value: the full plan is not wanted
                    return
                latency = ReplanLatency(request.submitted_s, {"queue": latency.stages_ms["queue"], "load": 0.0,
                                                              "provisional_shown": latency.stages_ms["total"]},
                                        threads)
                t_plan = time.perf_counter()
        finally:
            close = getattr(stages, "close", None)
            if close is not None:
                close()

    def _planned_on(self, shown: _SceneOnPage, edits: SceneEdits) -> tuple[LoadedScene, FlowCache]:
        """The scene a request plans on (its what-if copy while it has edits). The first edit pins the logged
        scene's last plan as the reference, so the comparison reads "original vs what-if" from then on."""
        was_edited = shown.last is not None and bool(shown.last.planned.loaded.edits)
        if edits and not was_edited:
            self.status.show_loading(shown.token, "applying the what-if edits and encoding the edited scene")
        loaded, flows = shown.planned_on(edits)
        last = shown.last
        if edits and last is not None and not last.planned.loaded.edits:
            # no note: the Compare folder names it ("original #N, the logged scene's plan"), and a note would
            # hide the warning a clamped widget value may just have shown
            self.pinned = last.as_reference(f"{ORIGINAL_LABEL} #{last.index}")
        return loaded, flows

    def _replan_of(self, loaded: LoadedScene, request: ReplanRequest, index: int, result: PlanResult,
                   latency: ReplanLatency) -> Replan:
        """Score one plan stage and make the value every view gets."""
        t_scored = time.perf_counter()
        planned = PlannedScene(loaded, result, self._scores_fn(loaded, result))
        latency.add("metrics", (time.perf_counter() - t_scored) * 1e3)
        if (sel := selection_ms(result)) is not None:
            latency.add("selection", sel)
        return Replan(planned, RecordingKind.INTERACTIVE, index, request.reason, latency, self.pinned,
                      command_line=COMMAND_LINE)

    def _present(self, shown: _SceneOnPage, replan: Replan) -> None:
        """Hand `replan` to every view in order; each adds its time to the re-plan's latency."""
        for view in (*self.page_views, shown.sink):
            start = time.perf_counter()
            view.on_replan(replan)
            if view.latency_stage is not None:
                replan.latency.add(view.latency_stage, (time.perf_counter() - start) * 1e3)

    def _reshow(self, reference: Reference | None, reason: str, planned: PlannedScene | None = None,
                latency: ReplanLatency | None = None) -> Replan | None:
        """The loaded scene's last plan again, with another reference (Pin / Unpin / a reference of its own) or
        other scores (`planned`, a re-score); None when nothing is shown yet."""
        shown = self._shown
        if shown is None or shown.last is None:
            return None
        replan = dataclasses.replace(shown.last, planned=planned or shown.last.planned, reference=reference,
                                     reason=reason, latency=latency or ReplanLatency(time.perf_counter()))
        self._present(shown, replan)
        shown.last = replan
        return replan

    def rescore(self, version: str) -> None:
        """Score everything from now on under `version`, and the shown plan (and its reference) again at once,
        without re-planning; its latency is the re-score's (worker thread)."""
        self.metrics_config = dataclasses.replace(self.metrics_config, version=version)
        shown = self._shown
        if shown is None:
            return
        for loaded in (shown.loaded, shown.variant):
            if loaded is not None:
                loaded.metrics_config = self.metrics_config
        last = shown.last
        if last is None:
            return
        latency = ReplanLatency(time.perf_counter())
        planned = dataclasses.replace(last.planned, scores=self._scores_fn(last.planned.loaded, last.result))
        reference = last.reference
        if reference is not None:
            # a reference is scored on the scene it was planned on: the logged one, or the what-if copy it names
            scene_of = {SceneEdits(): shown.loaded, last.planned.loaded.edits: last.planned.loaded}
            on = scene_of.get(reference.edits)
            if on is not None:
                reference = dataclasses.replace(reference, scores=self._scores_fn(on, reference.result))
            self.pinned = reference
        latency.add("metrics", latency.since_submitted_ms())
        replan = self._reshow(reference, RESCORE_REASON, planned, latency)
        if replan is not None:
            self._history.add(replan)

    def set_reference(self, reference: Reference) -> None:
        """Make `reference` the loaded scene's reference plan: drawn in magenta in both viewers and compared with
        every later re-plan until Unpin, another pin or a scene change (worker thread)."""
        self.pinned = reference
        if self._shown is None or self._shown.last is None:  # the scene's first plan shows it
            self.pin.show_pending(reference.label)
            return
        self._reshow(reference, "pin")

    def _install_scene_reference(self, shown: _SceneOnPage) -> None:
        """The reference plan `reference_for_scene` makes for a freshly loaded scene, scored as the page scores."""
        if self._reference_for_scene is None:
            return
        self.status.show_loading(shown.token, "planning the reference plan")
        try:
            made = self._reference_for_scene(shown.loaded)
        except GoalflowError as exc:  # the page's own plan still follows
            self.messages.show(f"the reference plan failed: {exc}")
            return
        if made is not None:
            result, label = made
            self.set_reference(Reference(result, label, self._scores_fn(shown.loaded, result), 0, shown.token))

    def run_sensitivity(self) -> None:
        """"What does the plan depend on?": the sensitivity pass of the shown plan (its scene, edits and
        parameters), its progress in the status panel, its ranked table in the What-if folder; the plan is then
        shown again with the report, so the recording's summary and a saved snapshot carry the table (worker
        thread: the pass plans, so it is serialised with re-plans)."""
        shown = self._shown
        last = None if shown is None else shown.last
        if shown is None or last is None:
            self.messages.show("nothing to analyse yet: wait for the first plan")
            return
        token = shown.token

        def progress(done: int, total: int) -> None:
            self.status.show_loading(token, f"what does the plan depend on? {done} of {total} what-if edits planned")
            self.whatif.show_sensitivity(f"*running: {done} of {total} what-if edits planned ...*")

        report = run_sensitivity(last.planned.loaded, last.params, progress, baseline=last.planned)
        shown.last = dataclasses.replace(last, sensitivity=report)
        self._reshow(last.reference, SENSITIVITY_REASON)

    def _pin_current(self) -> None:
        """Keep the loaded scene's last plan as the reference (worker thread: serialised with re-plans)."""
        last = self.last_replan
        if last is None:
            self.messages.show("nothing to pin yet: wait for the first plan")
            return
        self.set_reference(last.as_reference(f"pinned #{last.index}"))
        self.messages.show(f"pinned re-plan #{last.index} as the reference; later re-plans are compared "
                           "with it until Unpin (a scene change unpins)")

    def _unpin(self) -> None:
        if self.pinned is None:
            return
        self.pinned = None
        self._reshow(None, "unpin")

    def _save_current(self, client: viser.ClientHandle | None) -> None:
        """The loaded scene and its last re-plan, as every view got it, as an in-memory recording sent to the
        browser."""
        last = self.last_replan
        if last is None:
            self.messages.show("nothing to save yet: wait for the first plan")
            return
        data = snapshot_rrd(last)
        filename = f"goalflow_{last.token}_replan{last.index}.rrd"
        target = client if client is not None else self.server
        target.send_file_download(filename, data)
        self.last_saved = (filename, data)
        self.messages.show(f"saved {filename} ({len(data) / 1e6:.1f} MB)")

    def _on_worker_error(self, request: ReplanRequest | None, exc: BaseException) -> None:
        what = "re-plan" if request is not None else "task"
        detail = str(exc) if isinstance(exc, GoalflowError) else f"{type(exc).__name__}: {exc}"
        self.messages.show(f"{what} failed: {detail}")
        switched = request is not None and self._shown is not None and self._shown.token != request.token
        if (isinstance(exc, EditError) or switched) and self._shown is not None:
            last = self._shown.last  # the page shows the edits still planned on (a failed switch forgot them)
            self.whatif.revert_to(SceneEdits() if last is None else last.planned.loaded.edits)
        if switched and self._shown is not None:
            self.navigator.revert_to(self._shown.token)  # a failed scene switch: stay on the loaded scene
