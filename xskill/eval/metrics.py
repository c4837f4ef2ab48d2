"""The paper's evaluation metric: prompted sub-tasks completed in the prompted order."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def in_order_completed(prompted: Sequence[str], completed: Sequence[str]) -> int:
    """Length of the greedy in-order match: walk the completions in time order and advance
    through the prompt whenever the next prompted sub-task is the one completed."""
    matched = 0
    for task in completed:
        if matched < len(prompted) and task == prompted[matched]:
            matched += 1
    return matched


def summarise_rollouts(prompted: Sequence[Sequence[str]], completed: Sequence[Sequence[str]]) -> dict:
    """Over rollouts (each with its prompted order and what it completed, in time order): their
    count, the mean share of the prompt done in order, the share that did all of it in order, and
    per prompted sub-task the share of rollouts that completed it at all."""
    matched = [in_order_completed(p, c) for p, c in zip(prompted, completed, strict=True)]
    tasks = sorted({t for p in prompted for t in p})
    return {
        "rollouts": len(matched),
        "score": float(np.mean([m / len(p) for m, p in zip(matched, prompted, strict=True)])),
        "full_success": float(np.mean([m == len(p) for m, p in zip(matched, prompted, strict=True)])),
        "per_task": {t: float(np.mean([t in c for c in completed])) for t in tasks},
    }
