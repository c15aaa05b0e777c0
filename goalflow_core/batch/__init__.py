"""Run one function over many scenes in chunks: in this process, in local worker processes, or on Ray.

A batch is described by a `WorkerSetup`: a picklable callable that each worker runs once (load the model, open the
data) and that returns the per-scene function. A backend hands chunks of scene tokens to its workers and streams one
`ItemOutcome` per token back to the caller as chunks finish; the caller alone writes any report. Both backends give
the same guarantees:
- a scene whose function raises is reported (`ItemOutcome.error`) and the batch goes on;
- an error that every later scene would hit too (a full disk, a worker whose setup failed) is `fatal`: the batch
  stops and the scenes it did not attempt are reported as such;
- a worker that dies loses only its chunk, which is retried once on a fresh worker;
- every token is reported exactly once.

Modules: `outcome` (the data and the per-item wrapper), `local` (the process pool), `ray_backend` (Ray actors;
Ray is the optional `cluster` extra and is imported only when used), `backends` (choose one from the flags).
"""

from goalflow_core.batch.backends import Backend, make_backend
from goalflow_core.batch.local import LocalPool
from goalflow_core.batch.outcome import ItemOutcome, WorkerSetup, default_chunk_size
from goalflow_core.batch.ray_backend import RayBackend, RayNotInstalled

__all__ = ["Backend", "ItemOutcome", "LocalPool", "RayBackend", "RayNotInstalled", "WorkerSetup",
           "default_chunk_size", "make_backend"]
