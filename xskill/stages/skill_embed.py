"""skill-embed: learn the shared skill space from both embodiments' videos, then embed every frame.

Trains the temporal skill encoder + prototypes on the training split of both embodiments (the
prompt videos stay unseen), checkpointing into the stage's scratch so a killed run resumes. Then
z_t for every frame of every episode (both splits), stored aligned with the augmented stores; the
same for the untrained (initial) encoder, the baseline the skill space must beat.
"""

from __future__ import annotations

import shutil

import torch

from xskill.data.sources import SubsetSource
from xskill.engine.executor import progress_bar, training_progress
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.io.episode_store import EpisodeStore, ImageSource
from xskill.stages.inputs import EMBODIMENTS, augmented_stores, episodes_by_embodiment
from xskill.train.checkpoint import pick_device
from xskill.train.skill_discovery import SkillModel, embed_source, train_skill_model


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
    train = {}
    for embodiment in EMBODIMENTS:
        chosen = [r.index for r in records[embodiment] if r.split == "train"]
        if not chosen:
            raise StageFailed(f"skill-embed: no {embodiment} training episodes (the skill space needs both embodiments)")
        train[embodiment] = SubsetSource(ImageSource(stores[embodiment]), chosen)

    with progress_bar() as bar:
        model, curves = train_skill_model(train, profile.skill, profile.augment, ctx.work, device, profile.seed,
                                          training_progress(bar, "skill-embed training"))
    curves.write(ctx.out / "curves.parquet")
    shutil.copy(ctx.work / "checkpoint.pt", ctx.out / "model.pt")

    torch.manual_seed(profile.seed)  # the same initialisation training started from
    untrained = SkillModel(profile.skill, profile.augment.crop).to(device)
    for name, encoder in [("", model), ("untrained/", untrained)]:
        (ctx.out / name).mkdir(exist_ok=True)
        for embodiment in EMBODIMENTS:
            z = embed_source(encoder, ImageSource(stores[embodiment]), profile.skill, profile.augment, device)
            write_embeddings(ctx.out / f"{name}{embodiment}.zarr", stores[embodiment], z)
    last = curves.rows[-1]
    return {"steps": int(last["step"]), "final_loss": round(last["loss"], 4), "device": str(device)}
