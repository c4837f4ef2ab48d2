"""sat-train: the Skill Alignment Transformer, which reads a demonstration's skill list and the
robot's current state and says which skill to execute now.

Trained on the robot training episodes (MSE to the episode's own z_t), reading their own skill
lists and, with `sat.imagined_share`, lists retold from the human training videos (played at
`sat.imagined_speeds`); a share of episodes is held out to report prediction error, cosine
similarity and how often the predicted z falls on the target's prototype.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import torch

from xskill.engine.executor import progress_bar, training_progress
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.io.tables import EpisodeRecord
from xskill.stages.inputs import (
    augmented_stores,
    episodes_by_embodiment,
    human_prompt_z,
    human_skill_lists,
    robot_episodes,
    write_trained_on,
)
from xskill.train.checkpoint import pick_device
from xskill.train.distributed import train_data_parallel
from xskill.train.sat import save_sat, train_sat
from xskill.train.skill_discovery import EMBODIMENT_NAMES, SkillModel, load_skill_model


def run(ctx: StageContext) -> dict:
    profile = ctx.profile
    records, episodes = robot_episodes(ctx, profile.sat.obs)
    if len(episodes) < 2:
        raise StageFailed("sat-train: needs at least two robot training episodes (one is held out)")
    skill_model = load_skill_model(ctx.upstream("skill-embed") / "model.pt", torch.device("cpu"))
    human_records, inputs = sat_inputs(ctx, skill_model)
    trained_on = {"robot": records} | ({"human": human_records} if human_records else {})
    with progress_bar() as bar:
        sat, curves, metrics = train_data_parallel(
            profile.engine.processes, pick_device(profile.engine.device), train_sat, episodes, profile.sat, ctx.work,
            seed=profile.seed, progress=training_progress(bar, "sat-train"), **inputs)
    save_sat(ctx.out / "sat.pt", sat)
    write_trained_on(ctx.out / "trained_on.json", trained_on)
    curves.write(ctx.out / "curves.parquet")
    (ctx.out / "metrics.json").write_text(json.dumps(metrics, indent=1))
    shutil.rmtree(ctx.work, ignore_errors=True)
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in metrics.items()}


def sat_inputs(ctx: StageContext, skill_model: SkillModel) -> tuple[list[EpisodeRecord], dict]:
    """What SAT trains on besides the robot episodes: the human training videos whose lists it
    retells (none without `sat.imagined_share`), and train_sat's keyword arguments: the skill
    prototypes, those lists, with image_encoder 'skill' the skill encoder's trained frame CNN, and
    with skill_memory the skill encoder itself."""
    params = ctx.profile.sat
    records, human_lists = [], {}
    if params.imagined_share > 0:
        records, human_lists = human_lists_at_speeds(ctx, skill_model, params.imagined_speeds)
        if len(records) < 2:
            raise StageFailed(f"{ctx.name}: sat.imagined_share needs at least two human training videos")
    frame_encoder = skill_model.encoder.frame_encoder.state_dict() if params.image_encoder == "skill" else None
    return records, {"prototypes": skill_model.prototypes.weight.detach().numpy(), "human_lists": human_lists,
                     "frame_encoder": frame_encoder, "clip_encoder": clip_encoder(ctx, skill_model)}


def clip_encoder(ctx: StageContext, skill_model: SkillModel) -> dict | None:
    """The skill encoder a SAT with `sat.skill_memory` carries to embed a rollout's own clips, as
    train_sat takes it; None without skill memory. A clip spans skill.clip_len training frames,
    on the control clock as many times the robot frames' stride."""
    if not ctx.profile.sat.skill_memory:
        return None
    record = next(r for r in episodes_by_embodiment(ctx)["robot"] if r.split == "train")
    source_index = augmented_stores(ctx)["robot"].get_episode(record.index, ["source_index"])["source_index"]
    stride = float(np.median(np.diff(source_index))) if len(source_index) > 1 else 1.0
    config = {"params": ctx.profile.skill.model_dump(mode="json"), "image_size": ctx.profile.augment.crop,
              "clip_steps": max(round(ctx.profile.skill.clip_len * stride), 1)}
    # the centring skill-embed's robot z were taken relative to (SkillModel.embed)
    z_mean = skill_model.z_mean[EMBODIMENT_NAMES.index("robot")].clone()
    if not skill_model.centred:
        z_mean.zero_()
    return {"config": config, "state": skill_model.encoder.state_dict(), "z_mean": z_mean}


def human_lists_at_speeds(ctx: StageContext, skill_model: SkillModel,
                          speeds: list[float]) -> tuple[list[EpisodeRecord], dict[float, list[np.ndarray]]]:
    """The human training videos and their z lists at each playback speed, as `human_prompt_z`
    gives them: the cached lists at 1x, those at any other speed embedded again (with a progress bar)."""
    records, cached = human_skill_lists(ctx)
    lists = {speed: cached for speed in speeds if speed == 1.0}
    embedded = [speed for speed in speeds if speed != 1.0]
    if embedded:
        with progress_bar() as bar:
            task = bar.add_task(f"{ctx.name}: human z at x{', x'.join(f'{s:g}' for s in embedded)}",
                                total=len(records) * len(embedded), status="")
            for speed in embedded:
                lists[speed] = []
                for record in records:
                    lists[speed].append(human_prompt_z(ctx, skill_model, record, speed))
                    bar.advance(task)
    return records, lists
