"""Exact reuse of the navi model's vocabulary self-decoding `_voc_decoder(E, E)`, E = pos2posemb2d(vocabulary).

That branch reads only the vocabulary and the `_voc_decoder` weights (the ego status is added after it, MN:140), so
its (1, N, D) output is the same for every scene. At D = 1024 and N = 8192 it is 3 layers of self- and
cross-attention over 8192 tokens: most of a navi forward on the CPU. It is kept:
- in memory, keyed by a cheap signature of the weights (each tensor's identity, storage and in-place version counter,
  which optimiser steps and `load_state_dict` bump) and everything else the numbers depend on (input dtype, device,
  autocast, attention path, thread count): a changed weight, vocabulary or setting misses;
- optionally on disk, one file per content digest (sha256 of the decoder's structure, every weight's bytes, the
  vocabulary's bytes, the torch version, CPU capability, device, dtype, autocast and thread count), so a second
  process with the same checkpoint and vocabulary reads it instead of recomputing. A damaged file is rebuilt with a
  warning; a folder that cannot be written only warns.

The cache is used only where no gradient is needed and the decoder is in eval mode; training recomputes it (and
keeps its gradients). A hit returns exactly the tensor a recomputation gives (same kernels, same inputs), so results
are bit-identical with the cache on or off.
"""

from __future__ import annotations

import hashlib
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from goalflow_core.data.fileio import atomic_write

CACHE_DIR_ENV = "GOALFLOW_VIZ_CACHE_DIR"
CACHE_SUBDIR = "vocabulary-decoder"
FILE_FORMAT = "goalflow-viz vocabulary-decoder v1"


def default_cache_dir() -> Path:
    """Where the on-disk caches live: $GOALFLOW_VIZ_CACHE_DIR, else $XDG_CACHE_HOME/goalflow-viz, else
    ~/.cache/goalflow-viz. Nothing is written there unless a caller passes this folder to a cache."""
    explicit = os.environ.get(CACHE_DIR_ENV)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "goalflow-viz"


@dataclass(frozen=True)
class ComputeContext:
    """What besides weights and vocabulary decides the decoder's bits.

    Attributes:
        dtype: the embedding's dtype (the BEV tokens' dtype).
        device: where it runs.
        autocast: the autocast dtype active for that device type, or None.
        attention: the self-attention path ("sdpa" or "native").
        threads: torch intra-op threads (CPU kernels may split sums by thread).
    """

    dtype: torch.dtype
    device: torch.device
    autocast: torch.dtype | None
    attention: str
    threads: int

    @classmethod
    def current(cls, dtype: torch.dtype, device: torch.device, attention: str) -> ComputeContext:
        autocast = torch.get_autocast_dtype(device.type) if torch.is_autocast_enabled(device.type) else None
        return cls(dtype, device, autocast, attention, torch.get_num_threads())


def weight_signature(module: nn.Module) -> tuple | None:
    """(name, id, storage pointer, version) of every parameter and buffer, or None when one has no version counter
    (a tensor made under inference mode): then only the content digest can tell whether it changed."""
    out = []
    for name, tensor in (*module.named_parameters(), *module.named_buffers()):
        try:
            version = tensor._version
        except RuntimeError:
            return None
        out.append((name, id(tensor), tensor.data_ptr(), version))
    return tuple(out)


def content_digest(module: nn.Module, vocabulary: torch.Tensor, context: ComputeContext) -> str:
    """sha256 over everything the decoder's output depends on (see the module docstring)."""
    h = hashlib.sha256()
    device = context.device
    capability = torch.backends.cpu.get_cpu_capability() if device.type == "cpu" else torch.cuda.get_device_name(device)
    for part in (FILE_FORMAT, torch.__version__, capability, device.type, str(context.dtype), str(context.autocast),
                 context.attention, str(context.threads), repr(module)):
        h.update(part.encode())
        h.update(b"\0")
    for name, tensor in (("vocabulary", vocabulary), *module.state_dict().items()):
        data = tensor.detach().cpu().contiguous()
        h.update(f"{name}:{data.dtype}:{tuple(data.shape)}".encode())
        h.update(data.view(torch.uint8).numpy().tobytes() if data.numel() else b"")
    return h.hexdigest()


def _vocabulary_fingerprint(vocabulary: torch.Tensor) -> tuple:
    """The vocabulary's own bytes (N x 3 floats: cheap), so an in-place edit can never reuse a stale entry."""
    data = vocabulary.detach().cpu().contiguous()
    return str(data.dtype), tuple(data.shape), hashlib.sha256(np.ascontiguousarray(data.numpy()).tobytes()).hexdigest()


class VocabularyDecoderCache:
    """The last `_voc_decoder(E, E)` output per weight state, in memory and (optionally) in `folder`.

    Args:
        folder: where digest-named files are read and written; None keeps the cache in memory only.

    Attributes:
        last_source: how the latest `lookup`/`store` got its tensor: "memory", "disk", "computed" or None.
    """

    def __init__(self, folder: str | Path | None = None) -> None:
        self.folder = None if folder is None else Path(folder)
        self._memory_key: tuple | None = None
        self._memory_value: torch.Tensor | None = None
        self._digest_for: tuple[tuple, str] | None = None  # (memory key, content digest): digest once per state
        self.last_source: str | None = None

    def clear(self) -> None:
        self._memory_key = self._memory_value = self._digest_for = None

    def _memory_key_for(self, module: nn.Module, vocabulary: torch.Tensor, context: ComputeContext) -> tuple | None:
        signature = weight_signature(module)
        if signature is None:
            return None
        return signature, _vocabulary_fingerprint(vocabulary), context

    def _digest(self, module: nn.Module, vocabulary: torch.Tensor, context: ComputeContext, key: tuple | None) -> str:
        if key is not None and self._digest_for is not None and self._digest_for[0] == key:
            return self._digest_for[1]
        digest = content_digest(module, vocabulary, context)
        if key is not None:
            self._digest_for = (key, digest)
        return digest

    def _path(self, digest: str) -> Path:
        assert self.folder is not None
        return self.folder / CACHE_SUBDIR / f"{digest}.pt"

    def lookup(self, module: nn.Module, vocabulary: torch.Tensor, context: ComputeContext) -> torch.Tensor | None:
        """The stored output for this weight state, vocabulary and context, or None (then `store` what you compute).
        """
        key = self._memory_key_for(module, vocabulary, context)
        if key is not None and key == self._memory_key and self._memory_value is not None:
            self.last_source = "memory"
            return self._memory_value
        if self.folder is None:
            return None
        digest = self._digest(module, vocabulary, context, key)
        value = self._read(self._path(digest), digest, vocabulary.shape[0], context)
        if value is None:
            return None
        self._memory_key, self._memory_value = key, value
        self.last_source = "disk"
        return value

    def store(self, module: nn.Module, vocabulary: torch.Tensor, context: ComputeContext, value: torch.Tensor) -> None:
        """Keep `value` (1, N, D) in memory and, with a folder, on disk."""
        key = self._memory_key_for(module, vocabulary, context)
        self._memory_key, self._memory_value = key, value
        self.last_source = "computed"
        if self.folder is None:
            return
        digest = self._digest(module, vocabulary, context, key)
        path = self._path(digest)
        blob = {"format": FILE_FORMAT, "digest": digest, "output": value.detach().cpu().clone()}
        try:
            atomic_write(path, lambda handle: torch.save(blob, handle))
        except OSError as exc:
            warnings.warn(f"vocabulary decoder cache {path} could not be written ({exc.strerror or exc}); "
                          f"it will be recomputed next time (set {CACHE_DIR_ENV} to a writable folder)",
                          stacklevel=2)

    def _read(self, path: Path, digest: str, size: int, context: ComputeContext) -> torch.Tensor | None:
        if not path.is_file():
            return None
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
            value = blob["output"]
            if blob.get("format") != FILE_FORMAT or blob.get("digest") != digest:
                raise ValueError("its header does not match its name")
            if not isinstance(value, torch.Tensor) or value.dim() != 3 or value.shape[:2] != (1, size):
                raise ValueError(f"unexpected tensor {getattr(value, 'shape', type(value).__name__)}")
        except Exception as exc:  # noqa: BLE001 - any damage (truncation, junk, wrong content) means: rebuild
            detail = str(exc).splitlines()[0][:120] if str(exc) else type(exc).__name__
            warnings.warn(f"vocabulary decoder cache {path} is damaged ({detail}); rebuilding it", stacklevel=3)
            return None
        return value.to(context.device)
