"""Per-episode work goes through one interface, so another engine (Ray, a cluster) can replace the
local process pool without touching any stage.

`map(fn, items)` yields `(item, result)` pairs in input order, where `result` is the function's
return value or the exception it raised: one bad episode never takes its neighbours down.
`fn` must be a module-level function (it is sent to other processes by name).
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any, Protocol

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


class Executor(Protocol):
    def map(self, fn: Callable[[Any], Any], items: Iterable[Any], desc: str) -> Iterator[tuple[Any, Any]]: ...


def progress_bar(transient: bool = False) -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        transient=transient,
    )


def training_progress(bar: Progress, desc: str):
    """A training loop's progress callback drawing on `bar`, with the step's losses."""
    task = bar.add_task(desc, total=None, status="")

    def update(step: int, total: int, row: dict) -> None:
        losses = " ".join(f"{k} {v:.4g}" for k, v in row.items() if k in ("loss", "swav", "tcn"))
        bar.update(task, completed=step, total=total, status=losses)

    return update


def _init_worker() -> None:
    # One BLAS/torch thread per worker process: the pool already uses every core.
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


class _OrderedExecutor:
    """The shared half of the executors: ordered results, errors as values, a progress bar."""

    def __init__(self, workers: int = 1, show_progress: bool = True):
        self.workers = max(1, workers)
        self.show_progress = show_progress

    def map(self, fn, items, desc):
        items = list(items)
        with progress_bar() as bar:
            task = bar.add_task(desc, total=len(items), status="", visible=self.show_progress)
            for item, result in self._results(fn, items):
                failed = isinstance(result, BaseException)
                bar.update(task, advance=1, status="[red]error" if failed else "")
                yield item, result

    def _results(self, fn, items):
        if self.workers == 1 or len(items) <= 1:
            for item in items:
                try:
                    yield item, fn(item)
                except Exception as exc:
                    yield item, exc
            return
        with self._pool() as pool:
            in_flight: deque[tuple[Any, Future]] = deque()
            queue = iter(items)
            while True:
                # Keep 2x workers in flight; results come back in input order (deterministic stores).
                while len(in_flight) < 2 * self.workers and (item := next(queue, _END)) is not _END:
                    in_flight.append((item, pool.submit(fn, item)))
                if not in_flight:
                    return
                item, future = in_flight.popleft()
                exc = future.exception()
                yield item, exc if exc is not None else future.result()


class LocalExecutor(_OrderedExecutor):
    """A process pool on this machine (`workers` processes); workers=1 runs inline."""

    def _pool(self) -> ProcessPoolExecutor:
        # forkserver: workers start clean (no inherited threads or GL contexts) and start fast.
        context = multiprocessing.get_context("forkserver")
        return ProcessPoolExecutor(self.workers, mp_context=context, initializer=_init_worker)


class ThreadExecutor(_OrderedExecutor):
    """Threads of this process, for work that releases the GIL (image and video decoding) and
    returns big arrays: nothing is copied between processes."""

    def _pool(self) -> ThreadPoolExecutor:
        return ThreadPoolExecutor(self.workers)


_END = object()
