"""Task orders: their transitions (a sub-task done, the next one to do) and how training orders
are drawn."""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Sequence

import numpy as np

START = "start"  # the transition into an order's first sub-task starts from the initial pose
EVEN_CANDIDATES = 32  # draws an even-transitions order is chosen from


def transitions(order: Sequence[str]) -> list[tuple[str, str]]:
    """An order's (done, next) pairs, the first from the start pose: a > b > c -> (start, a), (a, b), (b, c)."""
    return list(zip([START, *order[:-1]], order, strict=True))


class OrderSampler:
    """Training orders of `length` of `tasks`, never one of `reserved` (the validation and test orders).

    random:            uniform draws.
    even_transitions:  of EVEN_CANDIDATES uniform draws, the one whose transitions the orders drawn
                       so far perform least (the sum of their counts, the first draw on a tie), so
                       each (done, next) pair is demonstrated about equally often. The reserved
                       orders stay out; their transitions are composed from other orders.
    """

    def __init__(self, kind: str, tasks: Sequence[str], length: int, reserved: Collection[tuple[str, ...]],
                 rng: np.random.Generator):
        if kind not in ("random", "even_transitions"):
            raise ValueError(f"unknown order sampler {kind!r}: random or even_transitions")
        self.kind, self.tasks, self.length, self.reserved, self.rng = kind, tuple(tasks), length, set(reserved), rng
        self.counts: Counter = Counter()

    def _uniform(self) -> tuple[str, ...]:
        while True:
            order = tuple(str(t) for t in self.rng.permutation(self.tasks)[: self.length])
            if order not in self.reserved:
                return order

    def draw(self) -> tuple[str, ...]:
        if self.kind == "random":
            return self._uniform()
        candidates = [self._uniform() for _ in range(EVEN_CANDIDATES)]
        order = min(candidates, key=lambda o: sum(self.counts[pair] for pair in transitions(o)))
        self.counts.update(transitions(order))
        return order
