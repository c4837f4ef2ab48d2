"""prototype-cluster: label every frame with its skill prototype, and measure the skill space.

Per frame: the prototype id and probabilities (Parquet). Per embodiment: prototype usage. Against
the ground-truth sub-tasks the simulation knows: NMI between prototype and sub-task, the similarity
of human and robot prototype histograms per sub-task, cross-embodiment retrieval (a human frame's
nearest robot frame in z does the same sub-task; also with its own episode left out), and where
human videos are re-renders of robot episodes, each frame's twin rank (eval/alignment.py); each
for the trained skill space and for the untrained encoder, the baseline it must beat.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from xskill.engine.pipeline import StageContext
from xskill.eval.alignment import alignment_metrics, skipped_label_metrics
from xskill.io.episode_store import EpisodeStore
from xskill.stages.inputs import (
    EMBODIMENTS,
    augmented_stores,
    episodes_by_embodiment,
    task_vocabulary,
    training_frame_labels,
)
from xskill.train.skill_discovery import SkillModel, load_skill_model, prototype_probabilities

SPACES = {"trained": "", "untrained": "untrained/"}
HEADLINE = ("nmi", "distribution_similarity", "retrieval/human_to_robot", "retrieval_other_episodes/human_to_robot",
            "retrieval_chance/human_to_robot", "twin_rank/human_to_robot")


def gather(ctx: StageContext, folder: str, model, temperature: float) -> dict[str, np.ndarray]:
    """All frames of both embodiments: z, prototype ids and probabilities, labels, bookkeeping."""
    records = episodes_by_embodiment(ctx)
    vocabulary = task_vocabulary([r for rs in records.values() for r in rs])
    stores = augmented_stores(ctx)
    columns: dict[str, list] = {
        k: [] for k in ("z", "prob", "label", "embodiment", "episode_id", "frame", "source_frame", "split")}
    for embodiment in EMBODIMENTS:
        z_store = EpisodeStore.open(ctx.upstream("skill-embed") / f"{folder}{embodiment}.zarr")
        for record in records[embodiment]:
            z = z_store.get_episode(record.index)["z"]
            source_index = stores[embodiment].get_episode(record.index, ["source_index"])["source_index"]
            columns["z"].append(z)
            columns["prob"].append(prototype_probabilities(model, z, temperature))
            columns["label"].append(training_frame_labels(record, source_index, vocabulary))
            columns["embodiment"].append(np.full(len(z), embodiment))
            columns["episode_id"].append(np.full(len(z), record.id))
            columns["frame"].append(np.arange(len(z)))
            columns["source_frame"].append(source_index)
            columns["split"].append(np.full(len(z), record.split))
    out = {k: np.concatenate(v) for k, v in columns.items()}
    out["prototype"] = out["prob"].argmax(1)
    out["vocabulary"] = np.array(vocabulary)
    return out


def run(ctx: StageContext) -> dict:
    profile = ctx.profile
    results: dict = {}
    for space, folder in SPACES.items():
        model = load_skill_model(ctx.upstream("skill-embed") / "model.pt", torch.device("cpu"))
        if space == "untrained":
            torch.manual_seed(profile.seed)
            model = SkillModel(profile.skill, profile.augment.crop).eval()
            model.prototypes.normalise_()
        frames = gather(ctx, folder, model, profile.skill.temperature)
        if space == "trained":
            usage = write_assignments(ctx, frames)
            skipped = skipped_label_metrics(frames["label"], frames["embodiment"])
        results[space] = measure(frames, profile.skill.retrieval_queries, profile.seed)
    results["skipped"] = skipped
    (ctx.out / "metrics.json").write_text(json.dumps(results, indent=1))
    (ctx.out / "summary.md").write_text(summary(results, usage))
    for key, reason in skipped.items():
        ctx.console.print(f"prototype-cluster: skipped {key}: {reason}")
    trained = results["trained"]
    out = {k.replace("/", "_"): round(trained[k], 4) for k in HEADLINE if k in trained}
    return out | {f"prototypes_used_{e}": sum(1 for n in usage[e] if n) for e in EMBODIMENTS}


def write_assignments(ctx: StageContext, frames: dict[str, np.ndarray]) -> dict[str, list[int]]:
    """The per-frame table and the prototype usage per embodiment (returned too)."""
    table = pa.table({
        "embodiment": frames["embodiment"], "episode_id": frames["episode_id"], "frame": frames["frame"],
        "split": frames["split"], "prototype": frames["prototype"],
        "probabilities": pa.FixedSizeListArray.from_arrays(frames["prob"].astype(np.float32).ravel(), frames["prob"].shape[1]),
    })
    pq.write_table(table, ctx.out / "assignments.parquet")
    k = frames["prob"].shape[1]
    usage = {e: np.bincount(frames["prototype"][frames["embodiment"] == e], minlength=k).tolist() for e in EMBODIMENTS}
    (ctx.out / "usage.json").write_text(json.dumps(usage))
    return usage


def measure(frames: dict[str, np.ndarray], max_queries: int, seed: int) -> dict[str, float]:
    """Alignment metrics on the frames with a known sub-task; retrieval on a seeded sample of
    human frames (the nearest-neighbour search is quadratic)."""
    keep = np.ones(len(frames["label"]), bool)
    human = np.flatnonzero(frames["embodiment"] == "human")
    if len(human) > max_queries:
        keep[np.random.default_rng(seed).choice(human, len(human) - max_queries, replace=False)] = False
    metrics = alignment_metrics(*(frames[k][keep] for k in ("prototype", "z", "label", "embodiment", "episode_id",
                                                           "source_frame")))
    vocabulary = frames["vocabulary"]
    return {_name(k, vocabulary): v for k, v in metrics.items()}


def _name(key: str, vocabulary: np.ndarray) -> str:
    """distribution_similarity/3 -> distribution_similarity/kettle."""
    head, _, tail = key.partition("/")
    return f"{head}/{vocabulary[int(tail)]}" if tail.lstrip("-").isdigit() else key


def summary(results: dict[str, dict], usage: dict[str, list[int]]) -> str:
    lines = ["# Skill space", "", "Prototype usage: " + ", ".join(
        f"{e} {sum(1 for n in counts if n)} of {len(counts)}" for e, counts in usage.items()) + ".", "",
             "Frames with a known sub-task; both splits, both embodiments.", "",
             "| metric | trained | untrained encoder |", "|---|---|---|"]
    keys = [k for k in results["trained"] if not k.startswith("distribution_similarity/")]
    keys += sorted(k for k in results["trained"] if k.startswith("distribution_similarity/"))
    for key in keys:
        lines.append(f"| {key} | {results['trained'][key]:.3f} | {results['untrained'].get(key, float('nan')):.3f} |")
    if results["skipped"]:
        lines += ["", "Skipped label metrics:", ""] + [f"- {k}: {why}" for k, why in results["skipped"].items()]
    return "\n".join(lines) + "\n"
