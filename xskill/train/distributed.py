"""Data-parallel training on several processes: `engine.processes` ranks on this machine, gloo on
CPU, NCCL on CUDA (one GPU per rank).

Every rank holds the same model, optimizer and random generators (same seed, same steps). For a
step, every rank assembles the same global batch and draws its random numbers (diffusion noise,
observation noise), then computes the loss on its own contiguous share of the rows only; each
share's loss is weighted by its share of the batch, and the gradients are summed over ranks. So
the update is the one-process update on the global batch (up to float summation order), the
models never drift apart, and a resumed run continues exactly. Rank 0 alone writes checkpoints,
runs closed-loop checks and reports progress.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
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
        """A loss that is the mean over a batch's rows, as this rank's part of it (see backward)."""
        return lambda share: mean_loss(share) * self.weight(batch)

    def backward(self, part: Callable[[slice], torch.Tensor], batch: int, parameters: Iterable[torch.nn.Parameter],
                 terms: int = 1) -> list[float]:
        """Backpropagates this rank's part of the batch's loss and leaves the whole batch's gradient
        on every rank. `part(share)` gives the rank's parts of `terms` loss terms for its rows
        (entry 0: the loss; others, e.g. its components, only for the log); the ranks' parts sum to
        the batch's terms, which are returned. A rank whose share is empty (a last batch smaller
        than the ranks) adds zeros."""
        parameters = [p for p in parameters if p.requires_grad]
        share = self.share(batch)
        if share.stop > share.start:
            local = part(share).reshape(terms)
            local[0].backward()
            total = local.detach()
        else:
            for p in parameters:
                p.grad = torch.zeros_like(p)
            total = torch.zeros(terms, device=parameters[0].device)
        self.sum_gradients(parameters)
        return self.sum_(total).tolist()

    def sum_(self, tensor: torch.Tensor) -> torch.Tensor:
        """Sums `tensor` over the ranks, in place."""
        if self.world > 1:
            dist.all_reduce(tensor)
        return tensor

    def sum_gradients(self, parameters: Iterable[torch.nn.Parameter]) -> None:
        """The global batch's gradient on every rank (each rank's was weighted by its share)."""
        if self.world == 1:
            return
        grads = [p.grad for p in parameters if p.grad is not None]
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


def _rank_main(rank: int, world: int, port: int, device: str, fn: Callable, args: tuple) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(max(1, torch.get_num_threads() // world))
    backend = "nccl" if device.startswith("cuda") else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(rank)
    dist.init_process_group(backend, init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        fn(*args)
    finally:
        dist.destroy_process_group()


def run_ranks(fn: Callable[..., Any], processes: int, device: str, *args) -> None:
    """fn(*args) in `processes` fresh processes joined in one process group (rendezvous on
    127.0.0.1); returns when all finished, raises if any failed. fn must be importable by name."""
    mp.start_processes(_rank_main, args=(processes, _free_port(), device, fn, args), nprocs=processes,
                       join=True, start_method="spawn")


def train_data_parallel(processes: int, device: torch.device, train: Callable[..., Any], *args, **kwargs) -> Any:
    """`train(*args, device=..., **kwargs)`, a resumable training loop: with processes > 1 first on
    that many ranks (rank 0 writes the checkpoint), then here, where it resumes the finished
    checkpoint and returns at once; with one process, here only."""
    if processes > 1:
        rank_kwargs = {k: v for k, v in kwargs.items() if k != "progress"}  # the live progress bar is here
        run_ranks(_train_on_rank, processes, device.type, train, args, rank_kwargs, device.type)
    return train(*args, device=device, **kwargs)


def _train_on_rank(train: Callable[..., Any], args: tuple, kwargs: dict, device_type: str) -> None:
    rank = current_ranks().rank
    train(*args, device=torch.device(f"cuda:{rank}" if device_type == "cuda" else device_type), **kwargs)
