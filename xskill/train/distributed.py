"""Data-parallel training on several processes: `engine.processes` ranks on this machine, or the
ranks a launcher such as torchrun started (one or several nodes); gloo on CPU, NCCL on CUDA (one
GPU per rank).

Every rank holds the same model, optimizer and random generators (same seed, same steps). For a
step, every rank assembles the same global batch and draws its random numbers (diffusion noise,
observation noise), then computes the loss on its own contiguous share of the rows only; each
share's loss is weighted by its share of the batch, and the gradients are summed over ranks. So
the update is the one-process update on the global batch (up to float summation order), the
models never drift apart, and a resumed run continues exactly. Rank 0 alone writes checkpoints,
runs closed-loop checks and reports progress.

Every rank computes its part even when its share is empty (a last batch smaller than the ranks):
the random draws and the collectives inside a loss (the skill model's batch mean, Sinkhorn's
column sums) then happen on every rank, so no generator falls behind and no collective waits.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
import torch.distributed.nn.functional as dist_nn
import torch.multiprocessing as mp


@dataclass(frozen=True)
class Ranks:
    """This process's place among the training processes (rank 0 of 1 without distribution)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def share(self, batch: int) -> slice:
        """This rank's contiguous rows of a global batch (sizes differ by at most one)."""
        base, extra = divmod(batch, self.world)
        start = self.rank * base + min(self.rank, extra)
        return slice(start, start + base + (self.rank < extra))

    def weight(self, batch: int) -> float:
        """This rank's share of the global batch: share-mean losses times it sum to the batch mean."""
        rows = self.share(batch)
        return (rows.stop - rows.start) / batch

    def mean_part(self, mean_loss: Callable[[slice], torch.Tensor], batch: int) -> Callable[[slice], torch.Tensor]:
        """A loss that is the mean over a batch's rows, as this rank's part of it (see backward); an
        empty share's part is zero (its mean, still computed for the draws, is NaN)."""

        def part(share: slice) -> torch.Tensor:
            loss = mean_loss(share)
            return loss * self.weight(batch) if share.stop > share.start else torch.zeros_like(loss.detach())

        return part

    def batch_mean(self, batch: int) -> Callable[[torch.Tensor], torch.Tensor]:
        """The mean over the rows of a `batch`-row batch of which each rank passes its own rows; the
        gradient reaches every rank's rows (a differentiable all-reduce)."""
        if self.world == 1:
            return lambda rows: rows.mean(0)
        return lambda rows: dist_nn.all_reduce(rows.sum(0)) / batch

    def backward(self, part: Callable[[slice], torch.Tensor], batch: int, parameters: Iterable[torch.nn.Parameter],
                 terms: int = 1) -> list[float]:
        """Backpropagates this rank's part of the batch's loss and leaves the whole batch's gradient
        on every rank. `part(share)` gives the rank's parts of `terms` loss terms for its rows
        (entry 0: the loss; others, e.g. its components, only for the log); the ranks' parts sum to
        the batch's terms, which are returned."""
        parameters = [p for p in parameters if p.requires_grad]
        local = part(self.share(batch)).reshape(terms)
        if local.requires_grad:
            local[0].backward()
        self.sum_gradients(parameters)
        return self.sum_(local.detach().clone()).tolist()

    def sum_(self, tensor: torch.Tensor) -> torch.Tensor:
        """Sums `tensor` over the ranks, in place."""
        if self.world > 1:
            dist.all_reduce(tensor)
        return tensor

    def sum_gradients(self, parameters: Iterable[torch.nn.Parameter]) -> None:
        """The global batch's gradient on every rank (each rank's was weighted by its share)."""
        if self.world == 1:
            return
        parameters = list(parameters)
        for p in parameters:  # one this rank's part did not reach (an empty share) still joins the sum
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        grads = [p.grad for p in parameters]
        flat = torch.cat([g.reshape(-1) for g in grads])  # one all-reduce instead of one per tensor
        dist.all_reduce(flat)
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].view_as(g))
            offset += g.numel()

    def gather_cat(self, tensor: torch.Tensor) -> torch.Tensor:
        """Every rank's `tensor`, concatenated along dim 0 in rank order (no gradient)."""
        if self.world == 1:
            return tensor
        parts = [torch.empty_like(tensor) for _ in range(self.world)]
        dist.all_gather(parts, tensor.contiguous())
        return torch.cat(parts)


def current_ranks() -> Ranks:
    if dist.is_available() and dist.is_initialized():
        return Ranks(dist.get_rank(), dist.get_world_size())
    return Ranks()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launched_ranks() -> Ranks | None:
    """This process's place when a launcher such as torchrun started it as one of several ranks
    (RANK and WORLD_SIZE set, MASTER_ADDR / MASTER_PORT the rendezvous); None otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return Ranks(int(os.environ["RANK"]), world) if world > 1 and "RANK" in os.environ else None


class FollowerDone(Exception):
    """Raised on a launched rank other than 0 when training is done: rank 0 alone finishes the stage
    (embeddings, evaluation, outputs)."""


@contextlib.contextmanager
def _process_group(device: torch.device, **init):
    """This process joined to the group for training on `device` (its GPU, for NCCL)."""
    if device.type == "cuda":
        torch.cuda.set_device(device)
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo", **init)
    try:
        yield
    finally:
        dist.destroy_process_group()


def _rank_device(device_type: str, index: int) -> torch.device:
    return torch.device("cuda", index) if device_type == "cuda" else torch.device(device_type)


@dataclass(frozen=True)
class NumericSettings:
    """The parent's arithmetic, given to every rank it spawns: a spawned process starts with
    torch's defaults (all cores' threads, nondeterministic algorithms allowed), and a different
    thread count or algorithm changes the float rounding of the same computation."""

    threads: int
    interop_threads: int
    deterministic: bool

    @classmethod
    def for_ranks(cls, processes: int) -> NumericSettings:
        """This process's settings with its threads shared out over `processes` ranks."""
        return cls(max(1, torch.get_num_threads() // processes), max(1, torch.get_num_interop_threads() // processes),
                   torch.are_deterministic_algorithms_enabled())

    def apply(self) -> None:
        torch.set_num_threads(self.threads)
        with contextlib.suppress(RuntimeError):  # allowed only before the first inter-op work
            torch.set_num_interop_threads(self.interop_threads)
        torch.use_deterministic_algorithms(self.deterministic)


def _rank_main(rank: int, world: int, port: int, device: str, numeric: NumericSettings, fn: Callable,
               args: tuple) -> None:
    numeric.apply()
    with _process_group(_rank_device(device, rank), init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world):
        fn(*args)


def run_ranks(fn: Callable[..., Any], processes: int, device: str, *args) -> None:
    """fn(*args) in `processes` fresh processes joined in one process group (rendezvous on
    127.0.0.1); returns when all finished, raises if any failed. fn must be importable by name.
    Each rank gets this process's threads divided among the ranks and its deterministic-algorithms
    setting (NumericSettings)."""
    numeric = NumericSettings.for_ranks(processes)
    mp.start_processes(_rank_main, args=(processes, _free_port(), device, numeric, fn, args), nprocs=processes,
                       join=True, start_method="spawn")


def train_data_parallel(processes: int, device: torch.device, train: Callable[..., Any], *args, **kwargs) -> Any:
    """`train(*args, device=..., **kwargs)`, a resumable training loop.

    Started by a launcher (torchrun, possibly over several nodes): this process trains as its
    rank, then rank 0 returns the result and every other rank raises FollowerDone; `processes` is
    ignored, the launcher's world decides. Otherwise, with processes > 1: first on that many ranks
    of this machine (rank 0 writes the checkpoint), then here, where it resumes the finished
    checkpoint and returns at once; with one process, here only."""
    rank_kwargs = {k: v for k, v in kwargs.items() if k != "progress"}  # the live progress bar is on rank 0 here
    launched = launched_ranks()
    if launched is not None:
        device = _rank_device(device.type, int(os.environ.get("LOCAL_RANK", launched.rank)))
        with _process_group(device, init_method="env://"):
            result = train(*args, device=device, **(kwargs if launched.main else rank_kwargs))
        if not launched.main:
            raise FollowerDone
        return result
    if processes > 1:
        run_ranks(_train_on_rank, processes, device.type, train, args, rank_kwargs, device.type)
    return train(*args, device=device, **kwargs)


def _train_on_rank(train: Callable[..., Any], args: tuple, kwargs: dict, device_type: str) -> None:
    train(*args, device=_rank_device(device_type, current_ranks().rank), **kwargs)
