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


# Intervals: a 95 % percentile bootstrap over rollouts, resampled within each order, of the pooled
# score (the mean over orders of each order's mean score). Rollouts of one order share the prompt,
# so they are the exchangeable unit; orders are few and fixed, so they are not resampled.
BOOTSTRAP_DRAWS = 2000


def order_key(prompted: Sequence[str]) -> str:
    return ">".join(prompted)


def scores_by_order(rows: Sequence[dict]) -> dict[str, dict[str, np.ndarray]]:
    """Rollout rows ({"condition", "prompted", "prompt_id", "seed", "score"}) -> condition -> order ->
    scores in (prompt id, seed) order, so two conditions rolled out on the same prompts and seeds
    line up rollout for rollout."""
    grouped: dict[str, dict[str, list[tuple]]] = {}
    for r in rows:
        grouped.setdefault(r["condition"], {}).setdefault(order_key(r["prompted"]), []).append(
            (str(r["prompt_id"]), int(r["seed"]), float(r["score"])))
    return {c: {o: np.array([s for *_, s in sorted(units)]) for o, units in orders.items()} for c, orders in grouped.items()}


def bootstrap_pooled(scores: dict[str, dict[str, np.ndarray]], draws: int = BOOTSTRAP_DRAWS,
                     seed: int = 0) -> dict[str, np.ndarray]:
    """Per condition, `draws` bootstrap replicates of its pooled score. Within an order, conditions
    with the same number of rollouts take the same resampled positions (the same seeds: paired), so
    the replicates of a difference between conditions are paired too."""
    rng = np.random.default_rng(seed)
    picks: dict[tuple[str, int], np.ndarray] = {}
    out = {}
    for condition, orders in scores.items():
        means = []
        for order in sorted(orders):
            values = orders[order]
            key = (order, len(values))
            if key not in picks:
                picks[key] = rng.integers(len(values), size=(draws, len(values)))
            means.append(values[picks[key]].mean(axis=1))
        out[condition] = np.mean(means, axis=0)
    return out


def interval(replicates: np.ndarray) -> list[float]:
    """The 95 % percentile interval of bootstrap replicates."""
    low, high = np.percentile(replicates, [2.5, 97.5])
    return [round(float(low), 4), round(float(high), 4)]


def pooled_summary(rows: Sequence[dict]) -> dict:
    """One condition's rollouts over its orders: the pooled score (mean over orders) with its 95 %
    interval, and per order its summary and interval."""
    by_order = {}
    for order in sorted({order_key(r["prompted"]) for r in rows}):
        mine = [r for r in rows if order_key(r["prompted"]) == order]
        summary = summarise_rollouts([r["prompted"] for r in mine], [r["completed"] for r in mine])
        replicates = bootstrap_pooled(scores_by_order([r | {"condition": "c"} for r in mine]))["c"]
        by_order[order] = summary | {"ci": interval(replicates)}
    replicates = bootstrap_pooled(scores_by_order([r | {"condition": "c"} for r in rows]))["c"]
    pooled = summarise_rollouts([r["prompted"] for r in rows], [r["completed"] for r in rows])
    return pooled | {
        "score": float(np.mean([o["score"] for o in by_order.values()])),
        "full_success": float(np.mean([o["full_success"] for o in by_order.values()])),
        "ci": interval(replicates), "orders": by_order,
    }
