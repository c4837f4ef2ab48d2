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


# Intervals: a 95 % percentile bootstrap of the pooled score (the mean over orders of each order's
# mean score). Within each order the prompts are resampled, then the rollouts within each drawn
# prompt: rollouts that share a prompt are not independent, so the prompt is the outer unit. Orders
# are few and fixed, so they are not resampled. Over several trained pipelines (seeds) the seeds are
# resampled first (`bootstrap_over_seeds`).
BOOTSTRAP_DRAWS = 2000


def order_key(prompted: Sequence[str]) -> str:
    return ">".join(prompted)


def scores_by_order(rows: Sequence[dict]) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """Rollout rows ({"condition", "prompted", "prompt_id", "seed", "score"}) -> condition -> order ->
    prompt id -> scores in seed order, so two conditions rolled out on the same prompts and seeds
    line up rollout for rollout."""
    grouped: dict[str, dict[str, dict[str, list[tuple]]]] = {}
    for r in rows:
        grouped.setdefault(r["condition"], {}).setdefault(order_key(r["prompted"]), {}).setdefault(
            str(r["prompt_id"]), []).append((int(r["seed"]), float(r["score"])))
    return {c: {o: {p: np.array([s for _, s in sorted(units)]) for p, units in prompts.items()}
                for o, prompts in orders.items()} for c, orders in grouped.items()}


def _order_replicates(prompts: dict[str, np.ndarray], picks: dict[tuple, tuple], draws: int,
                      rng: np.random.Generator) -> np.ndarray:
    """`draws` replicates of one order's mean score: prompts drawn with replacement, then rollouts
    within each drawn prompt. Draws are shared through `picks` by every condition of the same shape."""
    counts = tuple(len(v) for _, v in sorted(prompts.items()))
    if len(set(counts)) != 1:
        raise ValueError(f"every prompt of an order needs the same number of rollouts, got {counts}")
    values = np.stack([v for _, v in sorted(prompts.items())])  # (prompts, rollouts)
    if values.shape not in picks:
        n_prompts, n_rollouts = values.shape
        picks[values.shape] = (rng.integers(n_prompts, size=(draws, n_prompts, 1)),
                               rng.integers(n_rollouts, size=(draws, n_prompts, n_rollouts)))
    prompt_picks, rollout_picks = picks[values.shape]
    return values[prompt_picks, rollout_picks].mean(axis=(1, 2))


def bootstrap_pooled(scores: dict[str, dict[str, dict[str, np.ndarray]]], draws: int = BOOTSTRAP_DRAWS,
                     seed: int = 0) -> dict[str, np.ndarray]:
    """Per condition, `draws` bootstrap replicates of its pooled score. Within an order, conditions
    of the same shape (prompts x rollouts) take the same resampled prompts and seeds (paired), so
    the replicates of a difference between conditions are paired too."""
    rng = np.random.default_rng(seed)
    picks: dict[str, dict[tuple, tuple]] = {}
    out = {}
    for condition, orders in scores.items():
        means = [_order_replicates(orders[o], picks.setdefault(o, {}), draws, rng) for o in sorted(orders)]
        out[condition] = np.mean(means, axis=0)
    return out


def bootstrap_over_seeds(per_seed: Sequence[dict[str, dict[str, dict[str, np.ndarray]]]],
                         draws: int = BOOTSTRAP_DRAWS, seed: int = 0) -> dict[str, np.ndarray]:
    """Replicates of the mean pooled score over pipelines trained with different seeds: each
    replicate draws as many seeds as there are, with replacement, and for each drawn seed resamples
    its prompts and rollouts (`bootstrap_pooled`, an independent draw per slot); paired across
    conditions. With two seeds, half the replicates hold one seed twice: the interval then spans
    the gap between the two trainings as well as the rollout noise, no more can be said from two."""
    rng = np.random.default_rng(seed)
    n = len(per_seed)
    seed_picks = rng.integers(n, size=(draws, n))
    conditions = set.intersection(*(set(s) for s in per_seed))
    total = {c: np.zeros(draws) for c in conditions}
    for slot in range(n):
        slot_replicates = [bootstrap_pooled(s, draws, seed=seed + 1 + slot) for s in per_seed]
        for c in conditions:
            stacked = np.stack([r[c] for r in slot_replicates])  # (seeds, draws)
            total[c] += stacked[seed_picks[:, slot], np.arange(draws)]
    return {c: v / n for c, v in total.items()}


def interval(replicates: np.ndarray) -> list[float]:
    """The 95 % percentile interval of bootstrap replicates."""
    low, high = np.percentile(replicates, [2.5, 97.5])
    return [round(float(low), 4), round(float(high), 4)]


def pooled_summary(rows: Sequence[dict]) -> dict:
    """One condition's rollouts (rows of one condition) over its orders: the pooled score (mean over orders) with its 95 %
    interval, and per order its summary and interval."""
    by_order = {}
    for order in sorted({order_key(r["prompted"]) for r in rows}):
        mine = [r for r in rows if order_key(r["prompted"]) == order]
        summary = summarise_rollouts([r["prompted"] for r in mine], [r["completed"] for r in mine])
        (replicates,) = bootstrap_pooled(scores_by_order(mine)).values()
        by_order[order] = summary | {"ci": interval(replicates)}
    (replicates,) = bootstrap_pooled(scores_by_order(rows)).values()
    pooled = summarise_rollouts([r["prompted"] for r in rows], [r["completed"] for r in rows])
    return pooled | {
        "score": float(np.mean([o["score"] for o in by_order.values()])),
        "full_success": float(np.mean([o["full_success"] for o in by_order.values()])),
        "ci": interval(replicates), "orders": by_order,
    }
