"""Where an order is won or lost: its transitions (a sub-task done, the next one prompted), how
often the training draw demonstrates each, and how often rollouts that reached one passed it."""

from __future__ import annotations

from collections.abc import Sequence

from xskill.eval.metrics import in_order_completed
from xskill.sim.orders import transitions


def demonstrated_transitions(orders: Sequence[Sequence[str]]) -> dict[tuple[str, str], int]:
    """How many demonstrations perform each transition."""
    counts: dict[tuple[str, str], int] = {}
    for order in orders:
        for pair in transitions(order):
            counts[pair] = counts.get(pair, 0) + 1
    return counts


def transition_outcomes(prompted: Sequence[Sequence[str]], completed: Sequence[Sequence[str]]) -> dict[tuple[str, str], dict[str, int]]:
    """Per transition of the prompted orders: the rollouts that reached it (everything before it
    done in order), those that then did its next sub-task in order ("passed"), and those that failed
    it having done a sub-task out of the prompted order ("out_of_order": the policy did another
    sub-task, where the rest stalled or ran out of time)."""
    outcomes: dict[tuple[str, str], dict[str, int]] = {}
    for p, c in zip(prompted, completed, strict=True):
        matched = in_order_completed(p, c)
        for k, pair in enumerate(transitions(p)[: matched + 1]):
            counts = outcomes.setdefault(pair, {"reached": 0, "passed": 0, "out_of_order": 0})
            counts["reached"] += 1
            counts["passed"] += int(k < matched)
            counts["out_of_order"] += int(k == matched and any(task not in p[:k] for task in c))
    return outcomes
