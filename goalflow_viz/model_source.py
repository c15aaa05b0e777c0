"""Which planner runs: `--checkpoint` / `--navi-checkpoint` / `--vocabulary` resolved into a `LoadedPlanner`.

`ModelSpec` is the model flags, built once by a command; `load_planner(spec)` gives the shipped demo checkpoint, one
of our checkpoint files or the official Lightning files, and a randomly initialised demo model (which says so
loudly) when the demo checkpoint is not installed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import torch

import goalflow_core
from goalflow_core.data.types import Scene
from goalflow_core.errors import CheckpointMismatch, MissingFileError
from goalflow_core.model.flow_cache import FlowCache
from goalflow_core.model.types import PlanParams, PlanResult, SceneEncoding

DEMO_CHECKPOINT = "demo"
DEMO_CHECKPOINT_FILE = Path(goalflow_core.__file__).resolve().parent / "assets" / "demo_checkpoint.pt"
RANDOM_WEIGHTS_WARNING = (
    "RANDOM WEIGHTS: no demo checkpoint is installed yet, so a randomly initialised demo-size GoalFlow is running. "
    "Goals, BEV predictions and trajectories below are noise, not a trained model's behaviour."
)


class ScenePlanner(Protocol):
    """What the viewer needs of a planner (`goalflow_core.model.planner.GoalFlowPlanner` has this shape)."""

    def encode(self, scene: Scene) -> SceneEncoding: ...

    def plan(self, encoding: SceneEncoding, params: PlanParams, cache: FlowCache | None = None) -> PlanResult: ...

    def with_defaults(self, **changes: object) -> PlanParams: ...


@dataclass(frozen=True)
class ModelSpec:
    """The model flags as given.

    Attributes:
        checkpoint: --checkpoint: "demo", one of our checkpoint files, or the official Lightning traj checkpoint.
        navi_checkpoint: --navi-checkpoint, the official goal-point (navi) checkpoint.
        vocabulary: --vocabulary, the goal vocabulary .npy (N, 3) the official files need.
        trust_pickle: --trust-checkpoint: official Lightning files may carry pickled objects (trusted files only).
        vocabulary_cache_dir: the folder of the navi model's exact vocabulary-decoder cache on disk
            (`--cache-dir`, default `default_cache_dir()`); None keeps it in memory only (`--no-cache`).
    """

    checkpoint: str = DEMO_CHECKPOINT
    navi_checkpoint: Path | None = None
    vocabulary: Path | None = None
    trust_pickle: bool = False
    vocabulary_cache_dir: Path | None = None


@dataclass(frozen=True)
class LoadedPlanner:
    """A planner and what it is.

    Attributes:
        planner: the planner (`GoalFlowPlanner`, or any `ScenePlanner`).
        checkpoint: what `--checkpoint` resolved to (a path, or "demo (random weights)").
        config_name: the model config's name ("demo", "official", ...).
        random_weights: True when no trained weights were loaded (the loud warning case).
        load_ms: time to build or load the models.
    """

    planner: ScenePlanner
    checkpoint: str
    config_name: str
    random_weights: bool
    load_ms: float

    @classmethod
    def in_process(cls, planner: ScenePlanner) -> LoadedPlanner:
        """A planner built in this process, described by what is known about it."""
        config = getattr(planner, "config", None)
        return cls(planner, f"in-process {type(planner).__name__}", getattr(config, "name", "unknown"), False, 0.0)


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1e3


def demo_checkpoint_path() -> Path | None:
    """The shipped demo checkpoint, or None when it is not installed."""
    return DEMO_CHECKPOINT_FILE if DEMO_CHECKPOINT_FILE.is_file() else None


def random_demo_planner(seed: int = 0) -> ScenePlanner:
    """A demo-config planner with seeded random weights and a synthetic vocabulary (no global RNG side effects)."""
    from goalflow_core.model.config import GoalFlowConfig
    from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
    from goalflow_core.model.planner import GoalFlowPlanner
    from goalflow_core.model.vocabulary import synthetic_vocabulary

    config = GoalFlowConfig.demo()
    vocabulary = synthetic_vocabulary(config.goal.vocabulary_size, seed=seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        traj = GoalFlowTrajModel(config).eval()
        navi = GoalFlowNaviModel(config, vocabulary).eval()
    return GoalFlowPlanner(config, traj, vocabulary, navi)


def load_planner(spec: ModelSpec | None = None) -> LoadedPlanner:
    """Resolve `spec.checkpoint`: "demo" (shipped demo checkpoint, else random demo weights), one of our checkpoint
    files, or the official Lightning traj checkpoint (with `vocabulary` and optionally `navi_checkpoint`)."""
    from goalflow_core.model.planner import GoalFlowPlanner

    spec = spec or ModelSpec()
    start = time.perf_counter()
    if str(spec.checkpoint) == DEMO_CHECKPOINT:
        path = demo_checkpoint_path()
        if path is None:
            planner = random_demo_planner()
            return LoadedPlanner(planner, "demo (random weights)", planner.config.name, True, _ms(start))
        planner = GoalFlowPlanner.from_checkpoint(path, vocabulary_cache_dir=spec.vocabulary_cache_dir)
        return LoadedPlanner(planner, str(path), planner.config.name, False, _ms(start))
    path = Path(spec.checkpoint)
    if not path.is_file():
        raise MissingFileError(f"checkpoint {path} does not exist; pass --checkpoint demo or a checkpoint file")
    for extra, flag in ((spec.navi_checkpoint, "--navi-checkpoint"), (spec.vocabulary, "--vocabulary")):
        if extra is not None and not Path(extra).is_file():
            raise MissingFileError(f"{flag} {extra} does not exist")
    if spec.vocabulary is not None or spec.navi_checkpoint is not None:
        if spec.vocabulary is None:
            raise CheckpointMismatch("official checkpoints need the goal vocabulary: pass --vocabulary FILE.npy")
        from goalflow_core.model.checkpoint import load_official_models

        loaded = load_official_models(path, spec.vocabulary, spec.navi_checkpoint, trust_pickle=spec.trust_pickle)
        planner = GoalFlowPlanner(loaded.config, loaded.traj_model, loaded.vocabulary, loaded.navi_model,
                                  vocabulary_cache_dir=spec.vocabulary_cache_dir)
    else:
        planner = GoalFlowPlanner.from_checkpoint(path, vocabulary_cache_dir=spec.vocabulary_cache_dir)
    return LoadedPlanner(planner, str(path), planner.config.name, False, _ms(start))


class GoalScoreWritingPlanner:
    """A planner whose every `encode` also writes the scene's navi logits as the release's per-token goal-score
    files in `score_dir` (`--write-goal-scores`); everything else is the wrapped planner's own."""

    def __init__(self, planner: ScenePlanner, score_dir: Path) -> None:
        self._planner, self._score_dir = planner, Path(score_dir)

    def encode(self, *args: object, **kwargs: object) -> SceneEncoding:
        from goalflow_core.model.goal_score_files import write_encoding_goal_scores

        encoding = self._planner.encode(*args, **kwargs)
        write_encoding_goal_scores(self._score_dir, encoding)
        return encoding

    def __getattr__(self, name: str) -> object:
        return getattr(self._planner, name)
