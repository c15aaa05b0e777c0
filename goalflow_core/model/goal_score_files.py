"""The release's per-token goal-score files (`goal_point_scores`): `{dir}/im/{token}.npy`, `{dir}/dac/{token}.npy`.

Each is a 1-D array of the N raw logits of one scene (the navi model's `im_scores` / `dac_scores`, squeezed), as
`AgentLightningModule.test_step` writes them and the traj model reads them (MT:207-221). Both logits are a pure
function of the scene, so a split's files are written once (`write_goal_score_files`) and later runs read them
instead of running the navi model. Writes are atomic (temp file, then rename); float32 logits round-trip exactly.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from goalflow_core.data.fileio import atomic_write_bytes
from goalflow_core.errors import InvalidParameter, MissingFileError
from goalflow_core.model.types import SceneEncoding

SCORE_KINDS = ("im", "dac")


def goal_score_paths(score_dir: str | Path, token: str) -> tuple[Path, Path]:
    """(im path, dac path) of `token` under `score_dir`. A token must be a plain file name."""
    if not token or token in (".", "..") or "/" in token or "\\" in token or "\0" in token:
        raise InvalidParameter(f"scene token {token!r} cannot name a goal-score file; tokens are plain names")
    root = Path(score_dir)
    return root / "im" / f"{token}.npy", root / "dac" / f"{token}.npy"


def has_goal_score_files(score_dir: str | Path, token: str) -> bool:
    """Whether both files of `token` exist (a run over a split skips the scenes already written)."""
    return all(path.is_file() for path in goal_score_paths(score_dir, token))


def read_goal_score_files(score_dir: str | Path, token: str, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(im, dac) float32 (N,) raw logits of `token`.

    The release silently uses zeros for a missing file (MT:210-217); we raise instead, so a wrong folder shows.
    """
    out = []
    for path in goal_score_paths(score_dir, token):
        if not path.is_file():
            raise MissingFileError(f"goal score file {path} does not exist; check the goal_point_scores folder")
        try:
            arr = np.asarray(np.load(path, allow_pickle=False), dtype=np.float32).reshape(-1)
        except (ValueError, OSError, EOFError) as exc:
            raise InvalidParameter(f"{path} is not a readable .npy array ({exc}); re-write the goal score files") \
                from None
        if arr.shape != (size,):
            raise InvalidParameter(f"{path}: expected {size} logits, got shape {arr.shape}; wrong vocabulary size?")
        out.append(arr)
    return out[0], out[1]


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def write_goal_score_files(
    score_dir: str | Path, token: str, im_logits: np.ndarray, dac_logits: np.ndarray
) -> tuple[Path, Path]:
    """Write `token`'s (N,) raw logits as `{dir}/im/{token}.npy` and `{dir}/dac/{token}.npy` (float32, atomic).

    The dac file is written first: a reader looks for im first, so an interrupted pair reads as missing.
    """
    im = np.asarray(im_logits, dtype=np.float32).reshape(-1)
    dac = np.asarray(dac_logits, dtype=np.float32).reshape(-1)
    if im.shape != dac.shape or im.size == 0:
        raise InvalidParameter(f"goal logits of {token}: im {im.shape} and dac {dac.shape} must be equal, non-empty")
    im_path, dac_path = goal_score_paths(score_dir, token)
    atomic_write_bytes(dac_path, _npy_bytes(dac))
    atomic_write_bytes(im_path, _npy_bytes(im))
    return im_path, dac_path


def write_encoding_goal_scores(score_dir: str | Path, encoding: SceneEncoding) -> tuple[Path, Path]:
    """`write_goal_score_files` for an encoded scene's navi logits (its `goal_scores`)."""
    scores = encoding.goal_scores
    if scores is None:
        raise InvalidParameter(f"scene {encoding.token} has no goal scores to write; load a navi checkpoint")
    return write_goal_score_files(score_dir, encoding.token, scores.distance_logits, scores.dac_logits)
