"""Which planner and plan parameters a triage uses, as picklable specs, and the run's fingerprint.

A spec names files, not loaded models, so it can travel to worker processes and Ray actors; each worker loads its
planner once from it. The fingerprint hashes what decides a scene's scores (the model files' contents, the plan
parameter changes, the goal-score folder, the scene window and the scoring options), so a rerun with another
checkpoint or another seed never reuses rows scored before.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import goalflow_core
from goalflow_core.data.scene_filter import SceneFilter
from goalflow_core.errors import CheckpointMismatch, MissingFileError
from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.model.planner import GoalFlowPlanner
from goalflow_core.model.types import PlanParams

DEMO_CHECKPOINT = "demo"
DEMO_CHECKPOINT_PATH = Path(goalflow_core.__file__).resolve().parent / "assets" / "demo_checkpoint.pt"
RECORD_FORMAT_VERSION = 1  # part of the fingerprint: a new record layout rescoring everything
_DIGEST_CHUNK = 1 << 20


@dataclass(frozen=True)
class PlannerSpec:
    """One planner and the parameters of its plans.

    Attributes:
        checkpoint: "demo" (the shipped demo checkpoint), one of our checkpoint files, or the official Lightning
            traj checkpoint (then `vocabulary` is required and `navi_checkpoint` optional).
        navi_checkpoint / vocabulary: the official release's goal-scorer checkpoint and (N, 3) vocabulary .npy.
        trust_checkpoint: let official Lightning files carry pickled objects (trusted sources only).
        plan_changes: PlanParams fields changed from the checkpoint config's defaults, as (name, value) pairs.
        goal_scores_dir: the release's per-token goal logits (`im/`, `dac/`) instead of the navi model.
        label: how reports name this plan ("A", "B", or a checkpoint name).
        vocabulary_cache_dir: the navi model's exact vocabulary-decoder disk cache folder, or None (memory only);
            not part of the fingerprint: cached and computed logits are identical.
        write_goal_scores_dir: also write each encoded scene's navi logits there as the release's goal-score files.
    """

    checkpoint: str = DEMO_CHECKPOINT
    navi_checkpoint: str | None = None
    vocabulary: str | None = None
    trust_checkpoint: bool = False
    plan_changes: tuple[tuple[str, Any], ...] = ()
    goal_scores_dir: str | None = None
    label: str = "A"
    vocabulary_cache_dir: str | None = None
    write_goal_scores_dir: str | None = None

    def checkpoint_path(self) -> Path:
        """The checkpoint file ("demo" resolved to the shipped one)."""
        path = DEMO_CHECKPOINT_PATH if self.checkpoint == DEMO_CHECKPOINT else Path(self.checkpoint)
        if not path.is_file():
            hint = "the demo checkpoint is missing from this install" if self.checkpoint == DEMO_CHECKPOINT else \
                "pass --checkpoint demo or a checkpoint file"
            raise MissingFileError(f"checkpoint {path} does not exist; {hint}")
        return path

    def model_files(self) -> tuple[Path | None, Path | None, Path | None]:
        """(checkpoint, navi checkpoint, vocabulary) as paths; the optional ones None."""
        return (self.checkpoint_path(), None if self.navi_checkpoint is None else Path(self.navi_checkpoint),
                None if self.vocabulary is None else Path(self.vocabulary))

    def same_model(self, other: PlannerSpec) -> bool:
        """Whether both specs load the same model files (a B that only changes plan parameters reuses A's planner
        and A's encoding)."""
        fields = ("checkpoint", "navi_checkpoint", "vocabulary", "trust_checkpoint", "goal_scores_dir")
        return all(getattr(self, f) == getattr(other, f) for f in fields)


def load_planner(spec: PlannerSpec) -> GoalFlowPlanner:
    """Load the spec's planner on the CPU (our format, or the official release files with a vocabulary)."""
    checkpoint, navi, vocabulary = spec.model_files()
    for path, flag in ((navi, "--navi-checkpoint"), (vocabulary, "--vocabulary")):
        if path is not None and not path.is_file():
            raise MissingFileError(f"{flag} {path} does not exist")
    if navi is None and vocabulary is None:
        return GoalFlowPlanner.from_checkpoint(checkpoint, vocabulary_cache_dir=spec.vocabulary_cache_dir)
    if vocabulary is None:
        raise CheckpointMismatch("official checkpoints need the goal vocabulary: pass --vocabulary FILE.npy")
    from goalflow_core.model.checkpoint import load_official_models

    loaded = load_official_models(checkpoint, vocabulary, navi, trust_pickle=spec.trust_checkpoint)
    return GoalFlowPlanner(loaded.config, loaded.traj_model, loaded.vocabulary, loaded.navi_model,
                           vocabulary_cache_dir=spec.vocabulary_cache_dir)


def plan_params(planner: GoalFlowPlanner, spec: PlannerSpec) -> PlanParams:
    """The checkpoint config's PlanParams with the spec's changes, checked as `plan` checks them. Enum fields
    (goal_source, shadow_rule) also take their string values, as a JSON run description holds them."""
    defaults = planner.config.plan
    changes = {}
    for name, value in spec.plan_changes:
        default = getattr(defaults, name, None)
        changes[name] = type(default)(value) if isinstance(default, Enum) and isinstance(value, str) else value
    return planner.with_defaults(**changes)


def file_digest(path: Path) -> str:
    """sha256 of a file's contents (a copied or renamed checkpoint keeps its rows; a retrained one does not)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_DIGEST_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def spec_identity(spec: PlannerSpec) -> dict[str, Any]:
    """What of a spec decides its plans: file digests, the sorted plan changes, the goal-score folder."""
    return {
        "files": [None if path is None else file_digest(path) for path in spec.model_files()],
        "plan_changes": sorted([name, value] for name, value in spec.plan_changes),
        "goal_scores_dir": None if spec.goal_scores_dir is None else str(Path(spec.goal_scores_dir).resolve()),
    }


def _metrics_identity(metrics: MetricsConfig) -> dict[str, Any]:
    """The config's fields, without `traffic` when it is log replay (the field came later: earlier folders keep
    their fingerprint)."""
    identity = dataclasses.asdict(metrics)
    if identity.get("traffic") == "log_replay":
        del identity["traffic"]
    return identity


def run_fingerprint(plan: PlannerSpec, compare: PlannerSpec | None, metrics: MetricsConfig,
                    scene_filter: SceneFilter, progress_threshold: float,
                    other_metrics: MetricsConfig | None = None, previous_frame: bool = False) -> str:
    """16 hex digits naming everything a triage record depends on (see the module docstring): the scoring
    version among them, so a record scored under v1.1 is never reused by a v2.2 (or both-versions) run.

    Args:
        other_metrics: a both-versions triage's second scoring (its records hold both), else None.
        previous_frame: whether v2.2's EC was scored against the previous frame's plan (records without it hold
            EC = NaN, so they are not reused by a run with it, nor the other way round).
    """
    extra: dict[str, Any] = {}  # absent for a v1.x run: earlier triage folders keep their fingerprint
    if other_metrics is not None:
        extra["other_metrics"] = dataclasses.asdict(other_metrics)
    if previous_frame:
        extra["extended_comfort"] = "previous_frame"
    identity = {
        **extra,
        "format": RECORD_FORMAT_VERSION,
        "plan": spec_identity(plan),
        "compare": None if compare is None else spec_identity(compare),
        "metrics": _metrics_identity(metrics),
        "window": [scene_filter.num_history_frames, scene_filter.num_future_frames],
        "progress_threshold": progress_threshold,
    }
    text = json.dumps(identity, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
