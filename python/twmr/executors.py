"""Where a sweep's work runs: any :class:`concurrent.futures.Executor`.

A sweep is cut into tasks (:func:`map_tasks`); each task is a plain picklable function call, so
the same sweep runs in this process, in a local process pool (the default), or on a Dask
cluster (:func:`dask_executor`: ``distributed.Client(address).get_executor()``). Results are
put back in task order, so they do not depend on which executor ran them or in what order the
tasks finished.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any, TypeVar

from .errors import TwmrError

__all__ = ["ExecutorError", "InlineExecutor", "dask_executor", "local_pool", "map_tasks"]

T = TypeVar("T")


class ExecutorError(TwmrError, RuntimeError):
    """An executor could not be had (e.g. Dask is not installed, or its scheduler does not
    answer)."""


class InlineExecutor(Executor):
    """Runs each task at once, in this process (for small sweeps and for tests)."""

    def submit(self, fn: Callable[..., T], /, *args: Any, **kwargs: Any) -> Future[T]:
        """Run ``fn(*args, **kwargs)`` now; the future holds its result or its exception."""
        fut: Future[T] = Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller through the future
            fut.set_exception(exc)
        return fut


def local_pool(workers: int | None = None) -> ProcessPoolExecutor:
    """A process pool of ``workers`` processes (default: one per CPU this process may use)."""
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ExecutorError(f"workers must be >= 1, got {workers}")
    return ProcessPoolExecutor(max_workers=workers)


@contextmanager
def dask_executor(address: str, timeout_s: float = 10.0) -> Iterator[Executor]:
    """An executor on the Dask cluster whose scheduler is at ``address``
    (``tcp://host:8786``); the client is closed on exit.

    Raises
    ------
    ExecutorError
        When ``distributed`` is not installed (``pip install "twmr[dask]"``) or the
        scheduler does not answer within ``timeout_s`` [s].
    """
    try:
        import distributed
    except ImportError:
        raise ExecutorError(
            '--dask needs the "distributed" package: pip install "twmr[dask]"'
        ) from None
    try:
        client = distributed.Client(address, timeout=timeout_s)
    except (OSError, TimeoutError) as exc:
        raise ExecutorError(f"no Dask scheduler answered at {address!r}: {exc}") from None
    try:
        yield client.get_executor()
    finally:
        client.close()


def map_tasks(
    executor: Executor,
    fn: Callable[..., T],
    tasks: Sequence[tuple[Any, ...]],
    progress: Callable[[int], object] | None = None,
) -> list[T]:
    """``[fn(*t) for t in tasks]`` on ``executor``, in task order.

    Parameters
    ----------
    executor : Executor
        Where to run (any ``concurrent.futures.Executor``).
    fn : callable
        A picklable (module-level) function.
    tasks : sequence of tuple
        The arguments of each call.
    progress : callable, optional
        Called with the index of each task as it finishes (in completion order).
    """
    from concurrent.futures import as_completed

    futures = {executor.submit(fn, *t): i for i, t in enumerate(tasks)}
    out: list[Any] = [None] * len(tasks)
    try:
        for fut in as_completed(futures):
            i = futures[fut]
            out[i] = fut.result()
            if progress is not None:
                progress(i)
    except BaseException:
        for fut in futures:
            fut.cancel()
        raise
    return out
