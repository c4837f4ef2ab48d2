"""Per-episode work goes through one interface, so another engine replaces the local process pool
without touching any stage: `engine.executor` is local (processes), threads, or ray (a cluster).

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
        if self._inline(items):
            for item in items:
                try:
                    yield item, fn(item)
                except Exception as exc:
                    yield item, exc
            return
        pool = self._pool()
        try:
            yield from self._in_order(pool, fn, items)
        except BaseException:  # Ctrl-C, SIGTERM, a consumer that stopped: nothing queued starts
            self._abandon(pool)
            raise
        pool.shutdown(wait=True)

    def _in_order(self, pool, fn, items):
        in_flight: deque[tuple[Any, Future]] = deque()
        queue = iter(items)
        width = self._width()  # asked once: on Ray a question to the cluster
        while True:
            # Keep 2x workers in flight; results come back in input order (deterministic stores).
            while len(in_flight) < 2 * width and (item := next(queue, _END)) is not _END:
                in_flight.append((item, pool.submit(fn, item)))
            if not in_flight:
                return
            item, future = in_flight.popleft()
            exc = future.exception()
            yield item, exc if exc is not None else future.result()

    def _abandon(self, pool) -> None:
        """Stops the work left: queued tasks are cancelled (running threads finish on their own)."""
        pool.shutdown(wait=False, cancel_futures=True)

    def _inline(self, items: list) -> bool:
        """Run here, without a pool: one worker, or nothing to run side by side."""
        return self.workers == 1 or len(items) <= 1

    def _width(self) -> int:
        return self.workers


class LocalExecutor(_OrderedExecutor):
    """A process pool on this machine (`workers` processes); workers=1 runs inline."""

    def _pool(self) -> ProcessPoolExecutor:
        # forkserver: workers start clean (no inherited threads or GL contexts) and start fast.
        context = multiprocessing.get_context("forkserver")
        return ProcessPoolExecutor(self.workers, mp_context=context, initializer=_init_worker)

    def _abandon(self, pool: ProcessPoolExecutor) -> None:
        # The pool has no public way to stop running work; left alone, its workers outlive us.
        workers = list((pool._processes or {}).values())
        super()._abandon(pool)
        for worker in workers:
            worker.terminate()


class ThreadExecutor(_OrderedExecutor):
    """Threads of this process, for work that releases the GIL (image and video decoding) and
    returns big arrays: nothing is copied between processes."""

    def _pool(self) -> ThreadPoolExecutor:
        return ThreadPoolExecutor(self.workers)


class RayExecutor(_OrderedExecutor):
    """Tasks on Ray: the cluster at `address`, or a local Ray instance with `workers` CPUs started
    on first use. Each task takes one CPU; arguments and results go through Ray's object store
    (big arrays are returned once per task, never per frame), and a task's exception comes back as
    its original type, so a stage reports the slot, file or rollout that failed."""

    def __init__(self, workers: int = 1, address: str | None = None, show_progress: bool = True):
        super().__init__(workers, show_progress)
        self.address = address

    def _inline(self, items: list) -> bool:
        return False  # even one task: the cluster may be where its resources are

    def _width(self) -> int:
        import ray

        return self.workers if self.address is None else max(self.workers, int(ray.cluster_resources().get("CPU", 1)))

    def _pool(self) -> _RayTasks:
        import ray

        if not ray.is_initialized():
            # A local instance only sees the CPUs we give it; a cluster brings its own.
            local = {"num_cpus": self.workers} if self.address is None else {}
            if self.address is None:
                # Ray nices its workers to 15, which starves them beside any other busy process (a
                # collect took 10x as long here); a local pool's workers run at normal priority.
                os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(address=self.address, include_dashboard=False, log_to_driver=False, configure_logging=False,
                     runtime_env={"env_vars": {"OMP_NUM_THREADS": "1", **_forwarded_env()}}, **local)
        return _RayTasks(ray.remote(num_cpus=1)(_call_in_worker))


class _RayTasks:
    """Ray tasks behind a pool's submit() and shutdown(): each task gives a Future that holds its
    result or its own exception (a RayTaskError unwrapped to the error the function raised)."""

    def __init__(self, task):
        self.task = task
        self.pending: set = set()  # refs of unfinished tasks (a held ref pins its result in the store)

    def submit(self, fn, item) -> Future:
        import ray

        settled: Future = Future()
        ref = self.task.remote(fn, item)
        self.pending.add(ref)

        def settle(done: Future) -> None:
            self.pending.discard(ref)
            exc = done.exception()
            if isinstance(exc, ray.exceptions.RayTaskError):
                exc = exc.as_instanceof_cause()
            if exc is None:
                settled.set_result(done.result())
            else:  # a worker that died or a cluster that went away stays a RayError
                settled.set_exception(exc)

        ref.future().add_done_callback(settle)
        return settled

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        import ray

        if cancel_futures:
            for ref in list(self.pending):
                ray.cancel(ref, force=True)


def _forwarded_env() -> dict[str, str]:
    """What a worker must share with this process (rendering backend, where runs live)."""
    return {k: os.environ[k] for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "XSKILL_RUNS") if k in os.environ}


def _call_in_worker(fn, item):
    _init_worker()
    return fn(item)


def make_executor(engine, show_progress: bool = True) -> Executor:
    """The executor a profile's `engine` section names."""
    if engine.executor == "ray":
        return RayExecutor(engine.workers, engine.ray_address, show_progress)
    if engine.executor == "threads":
        return ThreadExecutor(engine.workers, show_progress)
    return LocalExecutor(engine.workers, show_progress)


_END = object()
