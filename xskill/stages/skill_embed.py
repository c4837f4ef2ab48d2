"""skill-embed: learn the shared skill space from both embodiments' videos, then embed every frame.

Trains the temporal skill encoder + prototypes on the training split of both embodiments (the
prompt videos stay unseen), checkpointing into the stage's scratch so a killed run resumes. Then
z_t for every frame of every episode (both splits), stored aligned with the augmented stores; the
same for the untrained (initial) encoder, the baseline the skill space must beat.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass

import numpy as np
import torch

from xskill.config import AugmentParams, SkillParams
from xskill.data.sources import SubsetSource
from xskill.engine.executor import progress_bar, training_progress
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.eval.alignment import alignment_metrics
from xskill.io.episode_store import EpisodeStore, ImageSource
from xskill.stages.inputs import (
    EMBODIMENTS,
    augmented_stores,
    episodes_by_embodiment,
    task_vocabulary,
    training_frame_labels,
    write_trained_on,
)
from xskill.train.checkpoint import pick_device
from xskill.train.distributed import train_data_parallel
from xskill.train.skill_discovery import SkillModel, embed_source, embed_starts, train_skill_model

# The alignment metrics drawn as curves during training (all of them go into the curves file).
CHECK_METRICS = ("nmi", "distribution_similarity", "retrieval/human_to_robot", "retrieval/robot_to_human",
                 "retrieval_other_episodes/human_to_robot", "retrieval_other_episodes/robot_to_human",
                 "retrieval_chance/human_to_robot", "twin_rank/human_to_robot", "shared_prototypes")


@dataclass
class CheckEpisode:
    """One episode the alignment check embeds: its store index, the clip starts, their labels,
    and for other-episode retrieval and twins its id and the starts' source frames."""

    index: int
    starts: np.ndarray
    labels: np.ndarray
    episode_id: str
    source_frames: np.ndarray


@dataclass
class AlignmentCheck:
    """Alignment metrics of the skill model on fixed labelled frames of each embodiment. Plain
    data, so a training process of its own can take it."""

    sources: dict[str, ImageSource]
    chosen: dict[str, list[CheckEpisode]]
    skill: SkillParams
    augment: AugmentParams

    def __call__(self, model: SkillModel) -> dict[str, float]:
        device = model.prototypes.weight.device
        columns: dict[str, list] = {k: [] for k in ("z", "labels", "names", "episodes", "frames")}
        for embodiment, episodes in self.chosen.items():
            for episode in episodes:
                columns["z"].append(embed_starts(model, self.sources[embodiment], episode.index, episode.starts,
                                                 self.skill, self.augment, device, embodiment))
                columns["labels"].append(episode.labels)
                columns["names"].append(np.full(len(episode.starts), embodiment))
                columns["episodes"].append(np.full(len(episode.starts), episode.episode_id))
                columns["frames"].append(episode.source_frames)
        z_all, labels, names, episodes, frames = (np.concatenate(columns[k]) for k in columns)
        with torch.no_grad():
            scores = model.prototypes(torch.as_tensor(z_all, device=device))
        metrics = alignment_metrics(scores.argmax(1).cpu().numpy(), z_all, labels, names, episodes, frames)
        return {k: v for k, v in metrics.items() if k in CHECK_METRICS}


def alignment_check(ctx: StageContext) -> AlignmentCheck | None:
    """The check on every `eval_stride`-th frame of the first `eval_episodes` labelled training
    episodes of each embodiment; None when an embodiment has no labelled episode (real, unlabelled
    videos). In the simulated kitchen these are the same episodes in both embodiments, so the
    check has twins, and its other-episode retrieval matches each frame only against the other
    trajectories."""
    profile = ctx.profile
    records = episodes_by_embodiment(ctx)
    vocabulary = task_vocabulary([r for rs in records.values() for r in rs])
    stores = augmented_stores(ctx)
    chosen = {}
    for embodiment in EMBODIMENTS:
        labelled = [r for r in records[embodiment] if r.split == "train" and r.tasks][: profile.skill.eval_episodes]
        if not labelled:
            return None
        chosen[embodiment] = []
        for record in labelled:
            source_index = stores[embodiment].get_episode(record.index, ["source_index"])["source_index"]
            starts = np.arange(0, len(source_index), profile.skill.eval_stride)
            labels = training_frame_labels(record, source_index, vocabulary)[starts]
            chosen[embodiment].append(CheckEpisode(record.index, starts, labels, record.id, source_index[starts]))
    return AlignmentCheck({e: ImageSource(stores[e]) for e in EMBODIMENTS}, chosen, profile.skill, profile.augment)


def write_embeddings(path, store: EpisodeStore, z: list) -> None:
    width = z[0].shape[1] if z else 0
    with EpisodeStore.create(path, {"z": ((width,), "float32")}, store.fps) as out:
        for episode in z:
            out.add_episode({"z": episode})


def run(ctx: StageContext) -> dict:
    profile = ctx.profile
    device = pick_device(profile.engine.device)
    stores = augmented_stores(ctx)
    records = episodes_by_embodiment(ctx)
    train, trained_on = {}, {}
    for embodiment in EMBODIMENTS:
        trained_on[embodiment] = [r for r in records[embodiment] if r.split == "train"]
        if not trained_on[embodiment]:
            raise StageFailed(f"skill-embed: no {embodiment} training episodes (the skill space needs both embodiments)")
        train[embodiment] = SubsetSource(ImageSource(stores[embodiment]), [r.index for r in trained_on[embodiment]])
    write_trained_on(ctx.out / "trained_on.json", trained_on)

    with progress_bar() as bar:
        check = alignment_check(ctx) if profile.skill.eval_every else None
        model, curves = train_data_parallel(
            profile.engine.processes, device, train_skill_model, train, profile.skill, profile.augment, ctx.work,
            seed=profile.seed, progress=training_progress(bar, "skill-embed training"), check=check)
    curves.write(ctx.out / "curves.parquet")
    shutil.copy(ctx.work / "checkpoint.pt", ctx.out / "model.pt")

    torch.manual_seed(profile.seed)  # the same initialisation training started from
    untrained = SkillModel(profile.skill, profile.augment.crop).to(device)
    for name, encoder in [("", model), ("untrained/", untrained)]:
        (ctx.out / name).mkdir(exist_ok=True)
        for embodiment in EMBODIMENTS:
            z = embed_source(encoder, ImageSource(stores[embodiment]), profile.skill, profile.augment, device, embodiment)
            write_embeddings(ctx.out / f"{name}{embodiment}.zarr", stores[embodiment], z)
    last = curves.rows[-1]
    return {"steps": int(last["step"]), "final_loss": round(last["loss"], 4), "device": str(device)}
