"""``quadlink sweep --cluster ADDRESS``: the batches on a Dask distributed cluster.

Dask, not Ray (README, "quadlink sweep on a cluster", has the measurements): the extra
``quadlink[cluster]``. Every worker needs quadlink installed, as the client has it; a batch is
plain data (``task.Batch``) and its rows come back as plain data, so the cluster gives the rows a
local run gives. A worker lost in a batch is Dask's to retry (``allowed-failures``, 3 by default);
past that the batch's samples are reported failed with the reason, and ``--resume`` flies them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from quadlink.errors import QuadlinkError, one_line

from .backends import Finished
from .task import Batch, run_batch

CONNECT_TIMEOUT_S = 10.0


class Rows:
    """A batch's rows as one object on the wire: Dask sends a bare list or dict one frame per
    element (dask/distributed#6368), measured 4x the cost of this."""

    __slots__ = ("value",)

    def __init__(self, value: Any) -> None:
        self.value = value

    def __reduce__(self) -> tuple[Any, ...]:
        return (Rows, (self.value,))


def run_boxed(b: Batch) -> Rows:
    return Rows(run_batch(b))


def dask_backend(address: str) -> tuple[Callable[[list[Batch]], Finished], int, Callable[[], None]]:
    """(submit, worker threads, close) for the scheduler at address (``tcp://host:port``)."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise QuadlinkError("--cluster: Dask is not installed: pip install 'quadlink[cluster]'") from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise QuadlinkError(f"--cluster {address}: no Dask scheduler answers: {one_line(exc)}") from None
    threads = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
    if threads == 0:
        client.close()
        raise QuadlinkError(f"--cluster {address}: the scheduler has no workers")

    def submit(batches: list[Batch]) -> Iterator[tuple[Batch, Any, BaseException | None]]:
        from dask.distributed import as_completed

        futures = client.map(run_boxed, batches, pure=False)
        batch_of = {f.key: b for f, b in zip(futures, batches, strict=True)}
        finished = as_completed(futures, loop=client.loop)
        try:
            for f in finished:
                b = batch_of.pop(f.key)
                try:
                    yield b, f.result().value, None
                except Exception as exc:  # KilledWorker, or the batch's own error
                    yield b, None, exc
                finally:
                    f.release()  # a worker lost later cannot make Dask fly a finished batch again
        finally:
            client.cancel(futures)  # a Ctrl-C: the cluster stops what it was given

    return submit, threads, client.close
