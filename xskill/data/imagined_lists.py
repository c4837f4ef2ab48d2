"""Imagined skill lists: a robot demonstration's z list retold in the other embodiment's z.

SAT learns from robot skill lists, yet at test time reads a human video's list, whose z sit
elsewhere in the space. Following RHyME (arXiv 2409.06615), each robot training list is cut into
`segments` equal parts; each part is replaced by the window of a human training list, of the
same length, whose z set is nearest in entropic optimal-transport cost (cosine distance); the
retrieved windows, concatenated, are a human-embodiment list of the same demonstration that SAT
can learn to read with the robot's own z as targets. With several candidates a part keeps the
best windows of that many human lists, and a list can be told again from any of them.

Retold from human videos played faster (`speed` > 1: their z embedded from every `speed`-th
frame), a part of L robot steps is replaced by a window of L / speed human steps, so the list is
as short as a faster prompt's and its z span as much motion.

No pairing is used: the training lists are split by index into two halves, and the robot lists
of each half are retold from the human lists of the other. Where the human videos are paired
re-renders of the robot episodes (the kitchen), a demonstration's own twin is therefore never
in its retrieval pool.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.nn import functional as F

POINTS = 16  # z per segment in the transport cost: lists are smooth in time, 16 keep its shape
WINDOW_STRIDE = 4  # candidate windows start every length // 4 steps
SINKHORN_EPSILON = 0.05
SINKHORN_ITERATIONS = 50


def sinkhorn_costs(query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """Entropic optimal-transport cost, uniform weights, cosine distance: query (P, D), candidates
    (N, P, D) unit vectors -> (N,). The cost is at most 2, so the kernel exp(-cost / epsilon) stays
    above 1e-18 and the plain scaling iterations are stable in float64."""
    cost = (1 - torch.einsum("pd,nqd->npq", query, candidates)).double()
    kernel = torch.exp(-cost / SINKHORN_EPSILON)
    weight = 1.0 / query.shape[0]
    v = torch.ones(cost.shape[0], cost.shape[2], 1, dtype=torch.float64)
    for _ in range(SINKHORN_ITERATIONS):
        u = weight / (kernel @ v)
        v = weight / (kernel.transpose(1, 2) @ u)
    plan = u * kernel * v.transpose(1, 2)
    return (plan * cost).sum(dim=(1, 2)).float()


def point_offsets(length: int) -> np.ndarray:
    """Offsets of a window's POINTS evenly spaced steps."""
    return np.linspace(0, length - 1, POINTS).round().astype(np.int64)


class RetrievalPool:
    """The other embodiment's lists, flattened and unit length once, so the points of every
    candidate window are one gather."""

    def __init__(self, lists: Sequence[np.ndarray]):
        self.lists = [np.asarray(z, dtype=np.float32) for z in lists]
        self.lengths = np.array([len(z) for z in self.lists])
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.unit = F.normalize(torch.as_tensor(np.concatenate(self.lists)), dim=-1)

    def windows(self, length: int) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
        """Every window of `length` steps (the whole list where shorter), starting every
        length // WINDOW_STRIDE steps: its list, start, and points (N, POINTS, D)."""
        stride = max(length // WINDOW_STRIDE, 1)
        starts = [np.arange(0, max(n - length, 0) + 1, stride) for n in self.lengths]
        which = np.repeat(np.arange(len(self.lists)), [len(s) for s in starts])
        first = np.concatenate(starts)
        spans = np.minimum(self.lengths[which], length)
        index = self.offsets[which, None] + first[:, None] + np.stack([point_offsets(n) for n in spans])
        return which, first, self.unit[torch.from_numpy(index)]

    def retell(self, own: np.ndarray, segments: int, speed: float = 1.0, candidates: int = 1) -> list[list[np.ndarray]]:
        """One list (L, D) retold: for each of its `segments` parts, of n steps, the windows of
        n / speed steps (the pool's lists are of videos played at `speed`) with the lowest transport
        cost, each list's best window once, up to `candidates` of them, nearest first."""
        own = np.asarray(own, dtype=np.float32)
        bounds = np.linspace(0, len(own), min(segments, len(own)) + 1).round().astype(np.int64)
        parts = []
        for start, end in zip(bounds[:-1], bounds[1:], strict=True):
            length, retold_length = int(end - start), max(round((end - start) / speed), 1)
            which, first, points = self.windows(retold_length)
            query = F.normalize(torch.as_tensor(own[start:end][point_offsets(length)]), dim=-1)
            ranked = np.argsort(sinkhorn_costs(query, points).numpy(), kind="stable")
            _, first_of_each_list = np.unique(which[ranked], return_index=True)
            best = ranked[np.sort(first_of_each_list)[:candidates]]
            parts.append([self.lists[which[k]][first[k] : first[k] + retold_length] for k in best])
        return parts


def drawn_list(parts: Sequence[Sequence[np.ndarray]], rng: np.random.Generator) -> np.ndarray:
    """A retold list from one of each part's candidate windows, drawn uniformly (with one
    candidate, the nearest window)."""
    return np.concatenate([windows[rng.integers(len(windows))] for windows in parts])


def halves(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions 0..count-1 split by index into a first and a second half."""
    return np.arange(count // 2), np.arange(count // 2, count)


def imagined_lists(own_lists: Sequence[np.ndarray], other_lists: Sequence[np.ndarray], segments: int,
                   speed: float = 1.0, candidates: int = 1) -> list[list[list[np.ndarray]]]:
    """Each robot list retold from the other embodiment's lists of the other half by index: per
    list, per part, its candidate windows (`RetrievalPool.retell`). own_lists and other_lists: each
    embodiment's training z lists in episode-index order, the other's embedded from its videos
    played at `speed`."""
    if len(own_lists) < 2 or len(other_lists) < 2:
        raise ValueError("imagined skill lists need at least two training videos of each embodiment")
    own_first, own_second = halves(len(own_lists))
    other_first, other_second = halves(len(other_lists))
    out: list[list[list[np.ndarray]]] = [[]] * len(own_lists)
    for own_half, pool_half in ((own_first, other_second), (own_second, other_first)):
        pool = RetrievalPool([other_lists[k] for k in pool_half])
        for i in own_half:
            out[i] = pool.retell(own_lists[i], segments, speed, candidates)
    return out
