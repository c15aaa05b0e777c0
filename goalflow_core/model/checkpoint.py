"""Checkpoints: the released Lightning files (strict key/shape report) and our own single-file format.

Released: `goalflow_traj_epoch=54-step=18260.ckpt` and `goalflow_navi_epoch=99-step=132500.ckpt`, Lightning dicts
whose `state_dict` keys start with `agent._goalflow_model.`. The release loads them with `strict=False`, so a
mismatch would pass unnoticed; here every missing, unexpected or mis-shaped key is reported and the load fails.

Ours: one `torch.save` file {format: "goalflow-viz", version: 1, config: GoalFlowConfig.to_dict(), traj: state
dict, navi: state dict or None, vocabulary: (N, 3) float32 tensor}, written to a temp file then renamed.
`load_checkpoint(path)` rebuilds everything from the file alone.
"""

from __future__ import annotations

import pickle
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from goalflow_core.data.fileio import atomic_write
from goalflow_core.errors import CheckpointMismatch, InvalidParameter, MissingFileError
from goalflow_core.model.config import GoalFlowConfig
from goalflow_core.model.goalflow import GoalFlowNaviModel, GoalFlowTrajModel
from goalflow_core.model.vocabulary import validate_vocabulary

OFFICIAL_PREFIX = "agent._goalflow_model."
FORMAT_NAME = "goalflow-viz"
FORMAT_VERSION = 1
OFFICIAL_TRAJ_CHECKPOINT = "goalflow_traj_epoch=54-step=18260.ckpt"
OFFICIAL_NAVI_CHECKPOINT = "goalflow_navi_epoch=99-step=132500.ckpt"


@dataclass(frozen=True)
class StateDictReport:
    """How a state dict fits a model.

    Attributes:
        missing: keys the model has and the file lacks.
        unexpected: keys the file has and the model lacks (full names, prefix included when it was not stripped).
        mismatched: (key, model shape, file shape).
    """

    missing: tuple[str, ...]
    unexpected: tuple[str, ...]
    mismatched: tuple[tuple[str, tuple[int, ...], tuple[int, ...]], ...]

    @property
    def ok(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def summary(self, source: str) -> str:
        """One line naming the first offending key of each kind."""
        parts = []
        if self.missing:
            parts.append(f"{len(self.missing)} missing (e.g. {self.missing[0]})")
        if self.unexpected:
            parts.append(f"{len(self.unexpected)} unexpected (e.g. {self.unexpected[0]})")
        if self.mismatched:
            key, want, got = self.mismatched[0]
            parts.append(f"{len(self.mismatched)} mis-shaped (e.g. {key}: model {want}, file {got})")
        return f"{source} does not fit the model: " + "; ".join(parts) + "; check the config (d_model, vocabulary)"


class CheckpointMismatchError(CheckpointMismatch):
    """CheckpointMismatch carrying the full report (`.report`)."""

    def __init__(self, message: str, report: StateDictReport) -> None:
        super().__init__(message)
        self.report = report


def compare_state_dict(model: nn.Module, state_dict: Mapping[str, torch.Tensor]) -> StateDictReport:
    """Compare keys and shapes of `state_dict` with `model.state_dict()`."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    got = {k: tuple(v.shape) for k, v in state_dict.items() if isinstance(v, torch.Tensor)}
    return StateDictReport(
        missing=tuple(k for k in expected if k not in got),
        unexpected=tuple(k for k in state_dict if k not in expected),
        mismatched=tuple((k, expected[k], got[k]) for k in expected if k in got and expected[k] != got[k]),
    )


def strip_prefix(state_dict: Mapping[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    """Remove `prefix` from keys that have it; keys without it are kept whole (they will show as unexpected)."""
    return {k.removeprefix(prefix): v for k, v in state_dict.items()}


def load_state_dict_strict(model: nn.Module, state_dict: Mapping[str, torch.Tensor], source: str) -> StateDictReport:
    """Load when every key and shape fits, else raise CheckpointMismatchError with the report."""
    report = compare_state_dict(model, state_dict)
    if not report.ok:
        raise CheckpointMismatchError(report.summary(source), report)
    model.load_state_dict(state_dict, strict=True)
    return report


TRUST_FLAG = "--trust-checkpoint"  # the CLI flag behind `trust_pickle`; messages name what a user can type


def looks_like_torch_file(head: bytes) -> bool:
    """True when `head` (a file's first bytes) opens a torch.save file: a zip archive (torch >= 1.6, Lightning) or
    a legacy pickle (protocol 2+ starts with 0x80). Anything else is not a checkpoint at all, whatever the unpickler
    would say about it."""
    return head[:4] == b"PK\x03\x04" or head[:1] == b"\x80"


def _unsupported_global(exc: BaseException) -> str | None:
    """The class a weights-only load refused ("argparse.Namespace"), or None when it failed for another reason."""
    text = str(exc)
    marker = "Unsupported global: GLOBAL "
    if marker not in text:
        return None
    return text.split(marker, 1)[1].split()[0]


def _torch_load(path: Path, trust_pickle: bool, objects_hint: str | None = None) -> object:
    """torch.load on the CPU; every failure is a CheckpointMismatch that names the cause.

    `objects_hint`: what to tell a user whose file holds pickled objects beyond tensors (default: the trust flag).
    """
    if not path.is_file():
        raise MissingFileError(f"checkpoint {path} does not exist")
    try:
        with path.open("rb") as handle:
            head = handle.read(8)
    except OSError as exc:
        raise CheckpointMismatch(f"checkpoint {path} could not be read ({exc.strerror or exc})") from None
    if not looks_like_torch_file(head):
        raise CheckpointMismatch(f"{path} is not a torch checkpoint (neither a zip archive nor a pickle); pass the "
                                 ".pt/.ckpt file that training or the GoalFlow release wrote")
    try:
        with warnings.catch_warnings():  # torch warns about odd pickle protocols in junk before failing on it
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(path, map_location="cpu", weights_only=not trust_pickle)
    except pickle.UnpicklingError as exc:
        refused = _unsupported_global(exc)
        if refused is None:
            raise CheckpointMismatch(f"{path} is not a readable torch checkpoint (damaged or truncated); "
                                     "re-download or re-save it") from None
        hint = objects_hint or f"pass {TRUST_FLAG} to load it, only if you trust its source"
        raise CheckpointMismatch(f"{path} holds pickled Python objects beyond tensors ({refused}); {hint}") from None
    except Exception as exc:  # noqa: BLE001 - junk bytes fail inside the unpickler with any error type at all
        detail = str(exc).splitlines()[0][:120] if str(exc) else ""
        raise CheckpointMismatch(f"{path} is not a readable torch checkpoint ({type(exc).__name__}"
                                 f"{': ' + detail if detail else ''}); re-download or re-save it") from None


def load_official_checkpoint(
    model: nn.Module, path: str | Path, prefix: str = OFFICIAL_PREFIX, trust_pickle: bool = False
) -> StateDictReport:
    """Load a released Lightning checkpoint into `model` strictly (after stripping `prefix`)."""
    path = Path(path)
    blob = _torch_load(path, trust_pickle)
    if not isinstance(blob, Mapping) or not isinstance(blob.get("state_dict"), Mapping):
        raise CheckpointMismatch(f"{path}: no 'state_dict' entry; is this a Lightning checkpoint?")
    state = blob["state_dict"]
    if not all(isinstance(k, str) for k in state):
        raise CheckpointMismatch(f"{path}: its state_dict has keys that are not names; is this a Lightning checkpoint?")
    return load_state_dict_strict(model, strip_prefix(state, prefix), str(path))


@dataclass(frozen=True)
class LoadedCheckpoint:
    """Attributes:
    config: the configuration saved with the weights.
    traj_model: in eval mode, on the CPU.
    navi_model: or None when the file has no goal module.
    vocabulary: (N, 3) float32.
    """

    config: GoalFlowConfig
    traj_model: GoalFlowTrajModel
    navi_model: GoalFlowNaviModel | None
    vocabulary: np.ndarray


def save_checkpoint(
    path: str | Path,
    config: GoalFlowConfig,
    traj_model: GoalFlowTrajModel,
    vocabulary: np.ndarray,
    navi_model: GoalFlowNaviModel | None = None,
) -> Path:
    """Write our single-file checkpoint atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    points = validate_vocabulary(vocabulary, "save_checkpoint", config.goal.vocabulary_size)
    blob = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "config": config.to_dict(),
        "traj": {k: v.detach().cpu() for k, v in traj_model.state_dict().items()},
        "navi": None if navi_model is None else {k: v.detach().cpu() for k, v in navi_model.state_dict().items()},
        "vocabulary": torch.from_numpy(points),
    }
    return atomic_write(path, lambda handle: torch.save(blob, handle))


def load_checkpoint(path: str | Path) -> LoadedCheckpoint:
    """Rebuild the config, both models and the vocabulary from one of our checkpoint files."""
    path = Path(path)
    official_hint = ("it is not a goalflow-viz checkpoint; an official Lightning checkpoint also needs "
                     f"--vocabulary FILE.npy (and {TRUST_FLAG}, only if you trust its source)")
    blob = _torch_load(path, trust_pickle=False, objects_hint=official_hint)
    if not isinstance(blob, Mapping) or blob.get("format") != FORMAT_NAME:
        raise CheckpointMismatch(
            f"{path}: not a {FORMAT_NAME} checkpoint; an official Lightning checkpoint loads with --vocabulary "
            "FILE.npy (load_official_checkpoint)"
        )
    if blob.get("version") != FORMAT_VERSION:
        raise CheckpointMismatch(f"{path}: format version {blob.get('version')}, this code reads {FORMAT_VERSION}")
    try:
        config = GoalFlowConfig.from_dict(blob["config"])
        points = blob["vocabulary"].numpy()
        if not isinstance(blob["traj"], Mapping) or not isinstance(blob.get("navi") or {}, Mapping):
            raise TypeError("traj / navi are not state dicts")
    except (KeyError, TypeError, ValueError, AttributeError, InvalidParameter) as exc:
        detail = str(exc).splitlines()[0][:160] if str(exc) else ""
        raise CheckpointMismatch(f"{path}: a damaged {FORMAT_NAME} checkpoint ({type(exc).__name__}: {detail}); "
                                 "re-save it") from None
    vocabulary = validate_vocabulary(points, str(path), config.goal.vocabulary_size)
    traj = GoalFlowTrajModel(config)
    load_state_dict_strict(traj, blob["traj"], f"{path} [traj]")
    navi = None
    if blob.get("navi") is not None:
        navi = GoalFlowNaviModel(config, vocabulary)
        load_state_dict_strict(navi, blob["navi"], f"{path} [navi]")
        navi.eval()
    return LoadedCheckpoint(config=config, traj_model=traj.eval(), navi_model=navi, vocabulary=vocabulary)


def load_official_models(
    traj_checkpoint: str | Path,
    vocabulary_path: str | Path,
    navi_checkpoint: str | Path | None = None,
    config: GoalFlowConfig | None = None,
    trust_pickle: bool = False,
) -> LoadedCheckpoint:
    """Build the official models and fill them from the released files (strictly)."""
    from goalflow_core.model.vocabulary import load_vocabulary

    config = GoalFlowConfig.official() if config is None else config
    vocabulary = load_vocabulary(vocabulary_path, config.goal.vocabulary_size)
    traj = GoalFlowTrajModel(config)
    load_official_checkpoint(traj, traj_checkpoint, trust_pickle=trust_pickle)
    navi = None
    if navi_checkpoint is not None:
        navi = GoalFlowNaviModel(config, vocabulary)
        load_official_checkpoint(navi, navi_checkpoint, trust_pickle=trust_pickle)
        navi.eval()
    return LoadedCheckpoint(config=config, traj_model=traj.eval(), navi_model=navi, vocabulary=vocabulary)
