"""Where a sweep's batches run: this machine's cores, or a cluster (``quadlink[cluster]``).

A backend is a function from the batches to an iterator of (batch, rows, error) in the order
they finish; an error is what made that batch fail (a worker lost, an exception), and the
sweep records it against each of the batch's samples.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections import deque
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from .task import Batch, run_batch

Finished = Iterator[tuple[Batch, Any, BaseException | None]]


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def _worker_init() -> None:
    # Ctrl-C is the parent's to handle: it stops the pool and keeps the rows written.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class WorkerLostError(RuntimeError):
    pass


def local(workers: int) -> Any:
    """Batches over ``workers`` processes of this machine (one: in this process)."""

    def serial(batches: list[Batch]) -> Finished:
        for b in batches:
            try:
                got = run_batch(b)
            except Exception as exc:  # a sample that cannot be flown is a result, not a crash
                yield b, None, exc
                continue
            yield b, got, None

    def new_pool() -> ProcessPoolExecutor:
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        return ProcessPoolExecutor(
            workers, mp_context=multiprocessing.get_context(method), initializer=_worker_init
        )

    def stop(pool: ProcessPoolExecutor) -> None:
        for p in list(getattr(pool, "_processes", {}).values()):
            p.terminate()  # a Ctrl-C, an error or a broken pool: do not wait for the batches in flight
        pool.shutdown(wait=True, cancel_futures=True)

    def pooled(batches: list[Batch]) -> Finished:
        # At most one batch a worker in flight: when a worker dies, the pool breaks and every
        # future it holds fails, so only the batches that were flying are blamed; the rest go
        # to a new pool.
        todo = deque(batches)
        flying: dict[Future[Any], Batch] = {}
        pool = new_pool()
        try:
            while todo or flying:
                while todo and len(flying) < workers:
                    b = todo.popleft()
                    flying[pool.submit(run_batch, b)] = b
                finished, _ = wait(flying, return_when=FIRST_COMPLETED)
                broken = False
                for f in finished:
                    b = flying.pop(f)
                    try:
                        yield b, f.result(), None
                    except BrokenProcessPool:
                        broken = True
                        yield b, None, WorkerLostError("a worker process died (killed, or out of memory)")
                    except Exception as exc:
                        yield b, None, exc
                if broken:
                    for b in flying.values():
                        yield b, None, WorkerLostError("a worker process died (killed, or out of memory)")
                    flying.clear()
                    stop(pool)
                    pool = new_pool()
        finally:
            stop(pool)

    return serial if workers <= 1 else pooled
