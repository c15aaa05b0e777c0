"""The interactive planner: `encode` a scene once, then `plan` it again for every slider move.

Dimension letters: M samples, N vocabulary, S steps, P = 12 tokens, D width.

encode: Scene | ModelInputs -> perception (traj model) + goal logits (navi model, or official per-token .npy
files) -> SceneEncoding. plan: goal from the chosen source -> M noises from a seeded CPU generator -> shifted
schedule -> S Euler steps of the denoiser -> decode -> trajectory scorer -> shadow pass from the SAME noise with the
goal token zeroed -> the shadow rule -> PlanResult. An optional `FlowCache` reuses either flow when its inputs did not
change since an earlier call (interactive re-plans); `plan_progressive` first yields the plan of a subset of the
samples when a plan would be slow (see `plan_cost`). Everything runs float32 on the CPU unless `bf16=True` (opt-in
bfloat16 autocast); on CUDA `fp16=True` runs the networks under fp16 autocast as the release did.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from goalflow_core.compute.cpu_share import allowed_cpus
from goalflow_core.compute.pair_runner import PairRunner
from goalflow_core.data.types import Scene
from goalflow_core.errors import InvalidParameter
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.features import build_model_inputs
from goalflow_core.model.flow.denoiser import ConditionDropout
from goalflow_core.model.flow.normalization import (
    GOAL_POSE_INDEX,
    NUM_TRAJECTORY_TOKENS,
    OUTPUT_POSES,
    TOKEN_DIM,
    denormalize_trajectory,
)
from goalflow_core.model.flow.path import source_noise
from goalflow_core.model.flow.schedule import shifted_time_grid
from goalflow_core.model.flow.solver import euler_solve
from goalflow_core.model.flow_cache import FlowCache, FlowKey, FlowRun
from goalflow_core.model.goal import dac_log_score, distance_log_score, final_goal_score, select_goal
from goalflow_core.model.goal_score_files import read_goal_score_files
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.plan_cost import PlanCostEstimate, PlanCostModel, denoiser_flops_per_row
from goalflow_core.model.plan_limits import check_plan_params
from goalflow_core.model.scorer import decide_shadow, select_trajectory, selection_scores
from goalflow_core.model.types import (
    EncodeProgress,
    EncodeProgressCallback,
    EncodeStage,
    GoalScores,
    GoalSource,
    ModelInputs,
    PlanParams,
    PlanResult,
    SceneEncoding,
)
from goalflow_core.model.vocabulary import validate_vocabulary
from goalflow_core.model.vocabulary_cache import VocabularyDecoderCache


def load_official_goal_logits(score_dir: str | Path, token: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    """The release's `goal_point_scores` files for `token` (see `goal_score_files.read_goal_score_files`)."""
    return read_goal_score_files(score_dir, token, size)


def goal_scores_from_logits(
    im_logits: np.ndarray, dac_logits: np.ndarray, vocabulary: np.ndarray, params: PlanParams
) -> GoalScores:
    """GoalScores with log-space components and the final score under `params`' weights."""
    im = torch.as_tensor(np.asarray(im_logits, np.float32))
    dac = torch.as_tensor(np.asarray(dac_logits, np.float32))
    vocab = torch.as_tensor(vocabulary)
    final = final_goal_score(im, dac, vocab, params.distance_weight, params.dac_weight, params.progress_weight)
    return GoalScores(
        vocabulary=vocabulary, distance_logits=im.numpy(), dac_logits=dac.numpy(),
        distance_score=distance_log_score(im).numpy(), dac_score=dac_log_score(dac).numpy(),
        final_score=final.numpy(),
    )


def validate_plan_params(params: PlanParams, vocabulary_size: int, d_model: int | None = None) -> None:
    """Raise InvalidParameter (one line) for any out-of-range, non-finite or mistyped value (see `plan_limits`)."""
    check_plan_params(params, vocabulary_size, d_model)


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


def autocast_dtype(device_type: str, fp16: bool = False, bf16: bool = False) -> torch.dtype | None:
    """The autocast dtype the networks run under, or None for plain float32.

    fp16: float16 on CUDA, as the release's `16-mixed` inference (ignored on the CPU, where float16 matmuls are
    slow and the release never ran). bf16: bfloat16 on any device (opt-in; not the release's numerics).
    """
    if fp16 and bf16:
        raise InvalidParameter("choose fp16 or bf16 autocast, not both")
    if fp16:
        return torch.float16 if device_type == "cuda" else None
    return torch.bfloat16 if bf16 else None


class _EncodeReporter:
    """Calls the progress callback at the start of each stage (nothing at all when there is none)."""

    def __init__(self, callback: EncodeProgressCallback | None, stages: list[EncodeStage], start: float) -> None:
        self.callback, self.stages, self.start = callback, stages, start

    def __call__(self, stage: EncodeStage, detail: str = "") -> None:
        if self.callback is None:
            return
        index = len(self.stages) if stage is EncodeStage.DONE else self.stages.index(stage)
        self.callback(EncodeProgress(stage, index, len(self.stages), detail, _ms(self.start)))


_CACHE_DETAIL = {"memory": "cached in memory", "disk": "read from the disk cache"}


class GoalFlowPlanner:
    """encode/plan facade over a traj model, an optional navi model and the vocabulary.

    Args:
        config: the models' configuration (its `plan` field gives the default PlanParams).
        traj_model: perception + denoiser.
        vocabulary: (N, 3) float32 goal points.
        navi_model: goal scorer; None when goal scores come from files or the goal is given otherwise.
        device: where the networks run.
        fp16: run the networks under fp16 autocast (CUDA only; ignored on the CPU).
        concurrent_flows: on a CPU with two or more cores, integrate a re-plan's two flows at once as two
            single-threaded tasks (`pair_runner`; same results); False runs them one after the other.
    """

    def __init__(
        self,
        config: GoalFlowConfig,
        traj_model: GoalFlowTrajModel,
        vocabulary: np.ndarray,
        navi_model: GoalFlowNaviModel | None = None,
        device: str | torch.device = "cpu",
        fp16: bool = False,
        bf16: bool = False,
        vocabulary_cache_dir: str | Path | None = None,
        concurrent_flows: bool = True,
    ) -> None:
        self.config = config
        self.device = torch.device(device)
        self.vocabulary = validate_vocabulary(vocabulary, "planner", config.goal.vocabulary_size)
        self.traj_model = traj_model.to(self.device).eval()
        self.navi_model = None if navi_model is None else navi_model.to(self.device).eval()
        if self.navi_model is not None:
            self.navi_model.set_vocabulary(self.vocabulary)
            if vocabulary_cache_dir is not None:
                self.navi_model.head.vocabulary_cache = VocabularyDecoderCache(vocabulary_cache_dir)
        self.autocast_dtype = autocast_dtype(self.device.type, fp16, bf16)
        self.fp16 = self.autocast_dtype == torch.float16
        pairs = concurrent_flows and self.device.type == "cpu" and allowed_cpus() >= 2
        self.pair_runner: PairRunner | None = PairRunner() if pairs else None
        dc = config.denoiser
        self.cost_model = PlanCostModel.for_device(
            denoiser_flops_per_row(config.d_model, dc.num_layers, dc.ffn_dim), self.device.type,
            torch.get_num_threads(),
        )

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str | torch.device = "cpu", fp16: bool = False, bf16: bool = False,
        vocabulary_cache_dir: str | Path | None = None,
    ) -> GoalFlowPlanner:
        """A planner from one of our checkpoint files (see `checkpoint.load_checkpoint`)."""
        from goalflow_core.model.checkpoint import load_checkpoint

        loaded = load_checkpoint(path)
        return cls(loaded.config, loaded.traj_model, loaded.vocabulary, loaded.navi_model, device, fp16, bf16,
                   vocabulary_cache_dir)

    def _autocast(self) -> AbstractContextManager:
        if self.autocast_dtype is None:
            return nullcontext()
        return torch.autocast(self.device.type, dtype=self.autocast_dtype)

    # ------------------------------------------------------------------ encode
    @torch.inference_mode()
    def encode(
        self,
        source: Scene | ModelInputs,
        token: str | None = None,
        goal_scores_dir: str | Path | None = None,
        ground_truth_goal: np.ndarray | None = None,
        progress: EncodeProgressCallback | None = None,
    ) -> SceneEncoding:
        """Run perception once and the goal scorer once (or read the official score files).

        Args:
            source: a Scene (features are built with `config.features`) or ready ModelInputs.
            token: scene token (taken from the Scene when one is given; required with goal_scores_dir).
            goal_scores_dir: folder with the release's `im/` and `dac/` per-token .npy logits; overrides the
                navi model.
            ground_truth_goal: (3,) human pose at 4 s; taken from the Scene's future when it has 8 poses.
            progress: called with an `EncodeProgress` as each stage starts, and once with `EncodeStage.DONE`.
        """
        start = time.perf_counter()
        timings: dict[str, float] = {}
        stages = [EncodeStage.FEATURES] if isinstance(source, Scene) else []
        stages.append(EncodeStage.PERCEPTION)
        if goal_scores_dir is not None:
            stages.append(EncodeStage.GOAL_SCORE_FILES)
        elif self.navi_model is not None:
            stages += [EncodeStage.NAVI_PERCEPTION, EncodeStage.VOCABULARY_DECODER, EncodeStage.SCENE_DECODER]
        report = _EncodeReporter(progress, stages, start)

        if isinstance(source, Scene):
            report(EncodeStage.FEATURES)
            token = source.token
            if ground_truth_goal is None and source.metadata.num_future_frames > GOAL_POSE_INDEX:
                ground_truth_goal = source.future_trajectory(GOAL_POSE_INDEX + 1)[GOAL_POSE_INDEX]
            inputs = build_model_inputs(source, self.config.features)
            timings["features"] = _ms(start)
        else:
            inputs = source
        token = token or "unknown"
        camera, lidar, status = (x.to(self.device, torch.float32) for x in (inputs.camera, inputs.lidar, inputs.status))

        report(EncodeStage.PERCEPTION)
        t0 = time.perf_counter()
        with self._autocast():
            perception = self.traj_model.perceive(camera, lidar, status)
        timings["perception"] = _ms(t0)

        t0 = time.perf_counter()
        logits: tuple[np.ndarray, np.ndarray] | None = None
        if goal_scores_dir is not None:
            report(EncodeStage.GOAL_SCORE_FILES)
            logits = load_official_goal_logits(goal_scores_dir, token, self.config.goal.vocabulary_size)
        elif self.navi_model is not None:
            logits = self._navi_logits(camera, lidar, status, report, timings)
        goal_scores = None
        if logits is not None:
            goal_scores = goal_scores_from_logits(logits[0], logits[1], self.vocabulary, self.config.plan)
            timings["goal_scores"] = _ms(t0)

        timings["total"] = _ms(start)
        encoding = SceneEncoding(
            token=token,
            bev_feature=perception.bev_feature[0].float().cpu().numpy(),
            bev_tokens=perception.bev_tokens[0].float(),
            bev_semantic_logits=perception.bev_semantic_logits[0].float().cpu().numpy(),
            agent_states=perception.agent_states[0].float().cpu().numpy(),
            agent_logits=perception.agent_logits[0].float().cpu().numpy(),
            env_token=perception.env_token[0].float(),
            goal_scores=goal_scores,
            ground_truth_goal=None if ground_truth_goal is None else np.asarray(ground_truth_goal, np.float32),
            timings_ms=timings,
        )
        report(EncodeStage.DONE)
        return encoding

    def _navi_logits(
        self, camera: torch.Tensor, lidar: torch.Tensor, status: torch.Tensor, report: _EncodeReporter,
        timings: dict[str, float],
    ) -> tuple[np.ndarray, np.ndarray]:
        """The navi model's forward in its three stages (the same operations as `GoalFlowNaviModel.forward`)."""
        navi = self.navi_model
        assert navi is not None
        head = navi.head
        report(EncodeStage.NAVI_PERCEPTION)
        t0 = time.perf_counter()
        with self._autocast():
            bev_tokens, _ = navi.perceive(camera, lidar)
            status_encoding = navi._status_encoding(status)
        timings["navi_perception"] = _ms(t0)

        t0 = time.perf_counter()
        with self._autocast():
            query = head.cached_vocabulary_query(navi.vocabulary, bev_tokens.dtype)
            source = head.vocabulary_cache.last_source if query is not None else None
            report(EncodeStage.VOCABULARY_DECODER, _CACHE_DETAIL.get(source or "", "computing"))
            if query is None:
                query = head.vocabulary_query(navi.vocabulary, bev_tokens.dtype)
        timings["vocabulary_decoder"] = _ms(t0)

        report(EncodeStage.SCENE_DECODER)
        t0 = time.perf_counter()
        with self._autocast():
            im, dac = head.score(query, bev_tokens, status_encoding)
        timings["scene_decoder"] = _ms(t0)
        return im[0].float().cpu().numpy(), dac[0].float().cpu().numpy()

    # ------------------------------------------------------------------ plan
    @staticmethod
    def _goal_final_score(encoding: SceneEncoding, params: PlanParams) -> np.ndarray | None:
        """(N,) float32 final goal score under the params' weights, or None without goal scores."""
        scores = encoding.goal_scores
        if scores is None:
            return None
        final = final_goal_score(
            torch.as_tensor(scores.distance_logits), torch.as_tensor(scores.dac_logits),
            torch.as_tensor(scores.vocabulary), params.distance_weight, params.dac_weight, params.progress_weight,
        )
        return final.numpy().astype(np.float32)

    def _goal(
        self, encoding: SceneEncoding, params: PlanParams, final: np.ndarray | None
    ) -> tuple[np.ndarray | None, np.ndarray]:
        """(goal xy (2,) or None, top-k indices) for the params' goal source; `final` from `_goal_final_score`."""
        empty = np.zeros(0, np.int64)
        source = params.goal_source
        if source is GoalSource.NONE:
            return None, empty
        if source is GoalSource.OVERRIDE:
            if params.goal_override_xy is None:
                raise InvalidParameter("goal source 'override' needs goal_override_xy = (x, y) in metres")
            return np.asarray(params.goal_override_xy, np.float32), empty
        if source is GoalSource.GROUND_TRUTH:
            if encoding.ground_truth_goal is None:
                raise InvalidParameter(f"scene {encoding.token} has no 4-s future pose; pick another goal source")
            return np.asarray(encoding.ground_truth_goal[:2], np.float32), empty
        if encoding.goal_scores is None or final is None:
            raise InvalidParameter(
                "goal source 'predicted' needs goal scores: load a navi checkpoint or pass goal_scores_dir"
            )
        vocabulary = torch.as_tensor(encoding.goal_scores.vocabulary)
        goal, indices = select_goal(torch.as_tensor(final), vocabulary, params.top_k)
        return goal.numpy().astype(np.float32), indices.numpy().astype(np.int64)

    @staticmethod
    def _flow_key(params: PlanParams, goal_xy: np.ndarray | None) -> FlowKey:
        goal_key = None if goal_xy is None else (float(goal_xy[0]), float(goal_xy[1]))
        return FlowKey(params.samples, params.sigma, params.seed, params.steps, params.alpha, goal_key)

    def _flow(
        self, encoding: SceneEncoding, params: PlanParams, goal_xy: np.ndarray | None, keep_path: bool,
        cache: FlowCache | None, rows: int | None = None, observe: bool = True,
    ) -> tuple[FlowRun, bool]:
        """(the flow conditioned on `goal_xy`, whether it came from `cache`).

        goal_xy None is the goal-free flow: the goal token dropped, as the release's shadow pass does. Both flows
        start from the same seeded noise. rows K: integrate only the first K rows of that (params.samples-row)
        noise, or take them from a cached full run; such partial runs are never stored. observe: time this flow into
        the cost model (False when it runs beside another: the pair is timed as one).
        """
        key = self._flow_key(params, goal_xy)
        if cache is not None and (cached := cache.get(encoding, key, keep_path)) is not None:
            if rows is None:
                return cached, True
            steps = None if cached.steps is None else cached.steps[:, :rows]
            return FlowRun(decoded=cached.decoded[:rows], steps=steps), True
        generator = torch.Generator().manual_seed(params.seed)
        shape = (params.samples, NUM_TRAJECTORY_TOKENS, TOKEN_DIM)
        x_0 = source_noise(shape, params.sigma, generator)
        if rows is not None:
            x_0 = x_0[:rows].contiguous()
        x_0 = x_0.to(self.device)
        time_grid = shifted_time_grid(params.steps, params.alpha).to(self.device)
        env = encoding.env_token.to(self.device, torch.float32)[None]  # (1, D)
        goal_t = None if goal_xy is None else torch.as_tensor(goal_xy, device=self.device)[None]  # (1, 2)
        conditions = self.traj_model.conditions(env, goal_t)  # (1, 2, D): shared by the M rows
        dropout = ConditionDropout.GOAL if goal_xy is None else ConditionDropout.NONE
        denoiser = self.traj_model.denoiser

        def velocity(x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            with self._autocast():
                return denoiser(x_t, t, conditions, dropout).float()

        t0 = time.perf_counter()
        solved = euler_solve(velocity, x_0, time_grid, keep_path=keep_path)
        steps = None
        if keep_path:
            path = torch.stack(solved.path)  # (S + 1, M, 12, 30)
            steps = denormalize_trajectory(path)[:, :, OUTPUT_POSES].cpu().numpy()  # (S + 1, M, 8, 3)
        decoded = denormalize_trajectory(solved.x_1).cpu().numpy()  # (M, 12, 3)
        if rows is None and observe:  # the model estimates full plans; a few-row run pays the per-call overhead
            self.cost_model.observe(x_0.shape[0], params.steps, _ms(t0))
        for array in (decoded, steps):
            if array is not None:
                array.flags.writeable = False  # shared with the cache and later results
        run = FlowRun(decoded=decoded, steps=steps)
        if cache is not None and rows is None:
            cache.put(encoding, key, run)
        return run, False

    def estimate_plan(
        self, encoding: SceneEncoding, params: PlanParams | None = None, cache: FlowCache | None = None
    ) -> PlanCostEstimate:
        """How long `plan(encoding, params, cache)` will take, and the K of a provisional stage (see `plan_cost`).

        Cheap (it chooses the goal, ~1 ms at N = 8192, and looks into the cache); raises like `plan` for bad params.
        """
        params = self.config.plan if params is None else params
        validate_plan_params(params, self.vocabulary.shape[0], self.config.d_model)
        goal_xy, _ = self._goal(encoding, params, self._goal_final_score(encoding, params))
        needed = [(goal_xy, params.keep_denoise_steps)]
        if goal_xy is not None and params.shadow:
            needed.append((None, False))
        to_run = sum(
            1 for goal, steps in needed
            if cache is None or not cache.contains(encoding, self._flow_key(params, goal), steps)
        )
        return self.cost_model.estimate(params.samples, params.steps, to_run)

    def plan_progressive(
        self, encoding: SceneEncoding, params: PlanParams | None = None, cache: FlowCache | None = None,
        provisional_samples: int | None = None,
    ) -> Iterator[PlanResult]:
        """Yield a provisional PlanResult from the first K samples of the seeded noise (`provisional=True`), then
        the full one, which equals `plan(encoding, params, cache)` exactly.

        provisional_samples: K; None decides from `estimate_plan` (no provisional stage when the plan is fast
        enough, e.g. every flow it needs is cached); 0 never yields one. Work is done lazily as the caller asks
        for the next result, so a caller that drops the iterator after the provisional stage (a newer slider value
        arrived) never pays for the full plan. Bad params raise here, before anything is yielded.
        """
        params = self.config.plan if params is None else params
        validate_plan_params(params, self.vocabulary.shape[0], self.config.d_model)
        if provisional_samples is None:
            provisional_samples = self.estimate_plan(encoding, params, cache).provisional_samples or 0
        if provisional_samples < 0:
            raise InvalidParameter(f"provisional_samples must be >= 0, got {provisional_samples}")
        rows = provisional_samples if 0 < provisional_samples < params.samples else None
        return self._progressive(encoding, params, cache, rows)

    def _progressive(
        self, encoding: SceneEncoding, params: PlanParams, cache: FlowCache | None, rows: int | None
    ) -> Iterator[PlanResult]:
        if rows is not None:
            yield self._plan(encoding, params, cache, rows)
        yield self.plan(encoding, params, cache)

    def _flows(
        self, encoding: SceneEncoding, params: PlanParams, goal_xy: np.ndarray | None, with_shadow: bool,
        cache: FlowCache | None, rows: int | None, timings: dict[str, float],
    ) -> tuple[tuple[FlowRun, bool], tuple[FlowRun, bool] | None]:
        """The conditioned flow and, `with_shadow`, the goal-free one, each with whether it came from `cache`;
        their milliseconds go into `timings` ("flow", "shadow_flow").

        When both must be integrated on the CPU and a `pair_runner` is set, they run at once as two single-threaded
        tasks (see `goalflow_core.compute.pair_runner`); the results are the same bits either way.
        """
        keep = params.keep_denoise_steps

        def timed(goal: np.ndarray | None, keep_path: bool, name: str, use_cache: FlowCache | None,
                  observe: bool = True) -> tuple[FlowRun, bool]:
            with torch.inference_mode():  # thread-local: the pair's helper thread needs its own
                t0 = time.perf_counter()
                run = self._flow(encoding, params, goal, keep_path, use_cache, rows, observe)
                timings[name] = _ms(t0)
                return run

        def missing(goal: np.ndarray | None, keep_path: bool) -> bool:
            return cache is None or not cache.contains(encoding, self._flow_key(params, goal), keep_path)

        if not (with_shadow and self.pair_runner is not None and missing(goal_xy, keep) and missing(None, False)):
            main = timed(goal_xy, keep, "flow", cache)
            return main, (timed(None, False, "shadow_flow", cache) if with_shadow else None)
        t0 = time.perf_counter()
        main, shadow = self.pair_runner.run_pair(lambda: timed(goal_xy, keep, "flow", None, observe=False),
                                                 lambda: timed(None, False, "shadow_flow", None, observe=False))
        if rows is None:
            self.cost_model.observe(2 * params.samples, params.steps, _ms(t0))  # the pair as one timed flow
            if cache is not None:  # stored here, on the calling thread: the cache is not shared across threads
                cache.put(encoding, self._flow_key(params, goal_xy), main[0])
                cache.put(encoding, self._flow_key(params, None), shadow[0])
        return main, shadow

    @torch.inference_mode()
    def plan(
        self, encoding: SceneEncoding, params: PlanParams | None = None, cache: FlowCache | None = None
    ) -> PlanResult:
        """Sample, score and choose a trajectory for an encoded scene (see the module docstring).

        cache: reuse flows from earlier calls on this encoding whose inputs are unchanged (see `flow_cache`);
        the result is the same as without it.
        """
        params = self.config.plan if params is None else params
        validate_plan_params(params, self.vocabulary.shape[0], self.config.d_model)
        return self._plan(encoding, params, cache, None)

    @torch.inference_mode()
    def _plan(
        self, encoding: SceneEncoding, params: PlanParams, cache: FlowCache | None, rows: int | None
    ) -> PlanResult:
        """`plan` over all samples (rows None) or a provisional plan over the first `rows` of them."""
        start = time.perf_counter()
        timings: dict[str, float] = {}
        reused: list[str] = []

        goal_final = self._goal_final_score(encoding, params)
        goal_xy, top_k = self._goal(encoding, params, goal_final)
        timings["goal"] = _ms(start)

        M = params.samples if rows is None else rows
        time_grid = shifted_time_grid(params.steps, params.alpha)
        with_shadow = goal_xy is not None and params.shadow
        (main, main_reused), shadow_pair = self._flows(encoding, params, goal_xy, with_shadow, cache, rows, timings)
        decoded, steps = main.decoded, main.steps
        if main_reused:
            reused.append("flow")

        t0 = time.perf_counter()
        if goal_xy is None:
            scores = np.zeros(M, np.float32)
            chosen_index = None
            chosen_full = decoded.mean(0)  # (12, 3)
        else:
            scores = selection_scores(decoded, goal_xy, params.scorer_lambda).astype(np.float32)
            chosen_index = select_trajectory(scores)
            chosen_full = decoded[chosen_index]
        timings["score"] = _ms(t0)

        shadow_full = shadow_samples = deviation = None
        output_full, used_shadow = chosen_full, False
        if goal_xy is None:
            reason = f"mean of {M} goal-free samples (goal source none)"
        elif not params.shadow:
            reason = f"scorer pick #{chosen_index} (shadow off)"
        else:
            assert shadow_pair is not None
            shadow_run, shadow_reused = shadow_pair
            shadow_decoded = shadow_run.decoded  # (M, 12, 3)
            if shadow_reused:
                reused.append("shadow_flow")
            shadow_full = shadow_decoded.mean(0)  # (12, 3)
            shadow_samples = shadow_decoded[:, OUTPUT_POSES]
            decision = decide_shadow(
                chosen_full, shadow_full, goal_xy, params.shadow_threshold, params.shadow_rule,
                params.shadow_blend_beta,
            )
            output_full, used_shadow, deviation, reason = (
                decision.output, decision.used_shadow, decision.deviation, decision.reason
            )
        timings["total"] = _ms(start)

        return PlanResult(
            samples=decoded[:, OUTPUT_POSES].astype(np.float32),
            chosen_index=chosen_index,
            chosen=chosen_full[OUTPUT_POSES].astype(np.float32),
            shadow=None if shadow_full is None else shadow_full[OUTPUT_POSES].astype(np.float32),
            shadow_samples=None if shadow_samples is None else shadow_samples.astype(np.float32),
            used_shadow=used_shadow,
            shadow_deviation=deviation,
            output=np.array(output_full[OUTPUT_POSES], np.float32),
            output_reason=reason,
            goal_xy=goal_xy,
            goal_source=params.goal_source,
            top_k_indices=top_k,
            selection_scores=scores,
            denoise_steps=steps,
            time_grid=time_grid.cpu().numpy(),
            params=params,
            timings_ms=timings,
            reused_flows=tuple(reused),
            goal_final_score=goal_final,
            provisional=rows is not None,
        )

    def with_defaults(self, **changes: object) -> PlanParams:
        """The config's default PlanParams with `changes` applied, checked as `plan` checks them (so a bad flag or
        checkpoint default fails here, before any scene is encoded)."""
        params = replace(self.config.plan, **changes)
        validate_plan_params(params, self.vocabulary.shape[0], self.config.d_model)
        return params
