"""The one interface both backends offer, and the choice between them from the command-line flags."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Protocol

from goalflow_core.batch.local import LocalPool
from goalflow_core.batch.outcome import ItemOutcome, WorkerSetup
from goalflow_core.batch.ray_backend import RayBackend, require_ray
from goalflow_core.errors import InvalidParameter


class Backend(Protocol):
    """Runs a WorkerSetup's function over items in chunks and yields one ItemOutcome per item as they finish."""

    @property
    def name(self) -> str: ...

    def run(self, setup: WorkerSetup, items: Sequence[str],
            chunk_size: int | None = None) -> Iterator[ItemOutcome]: ...


def make_backend(workers: int | None = None, ray_address: str | None = None) -> Backend:
    """`--workers N` / `--ray auto|local|ADDRESS`: Ray when an address is given (workers = actors; None = one per
    CPU of the cluster), else the local pool (None = 1, in this process). Raises RayNotInstalled (one line, with the
    install command) when --ray is given without Ray, before any work starts."""
    if workers is not None and workers < 1:
        raise InvalidParameter(f"--workers must be at least 1, got {workers}")
    if ray_address is None:
        return LocalPool(workers or 1)
    if not ray_address.strip():
        raise InvalidParameter("--ray needs an address: auto, local or HOST:PORT")
    require_ray()
    return RayBackend(ray_address.strip(), workers)
