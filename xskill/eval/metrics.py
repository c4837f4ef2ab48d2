"""The paper's evaluation metric: prompted sub-tasks completed in the prompted order."""

from __future__ import annotations

from collections.abc import Sequence


def in_order_completed(prompted: Sequence[str], completed: Sequence[str]) -> int:
    """Length of the greedy in-order match: walk the completions in time order and advance
    through the prompt whenever the next prompted sub-task is the one completed."""
    matched = 0
    for task in completed:
        if matched < len(prompted) and task == prompted[matched]:
            matched += 1
    return matched


def in_order_score(prompted: Sequence[str], completed: Sequence[str]) -> float:
    """Share of the prompt done in order, in [0, 1]."""
    return in_order_completed(prompted, completed) / len(prompted) if prompted else 0.0
