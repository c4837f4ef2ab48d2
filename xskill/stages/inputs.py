"""Reading upstream outputs that several stages share: the episodes table, the augmented frames,
and ground-truth labels in the training frames' time base."""

from __future__ import annotations

import json

import numpy as np
import torch

from xskill.data.frames import center_crop, speed_up
from xskill.data.sources import ArrayFrameSource
from xskill.engine.pipeline import StageContext
from xskill.io.episode_store import EpisodeStore
from xskill.io.tables import NO_TASK, EpisodeRecord, read_episodes, subtask_labels
from xskill.train.skill_discovery import SkillModel, embed_source

EMBODIMENTS = ("robot", "human")


def episodes_by_embodiment(ctx: StageContext) -> dict[str, list[EpisodeRecord]]:
    """Each embodiment's table rows, ordered as its episode store."""
    table = read_episodes(ctx.upstream("ingest") / "episodes.parquet")
    return {e: sorted((r for r in table if r.embodiment == e), key=lambda r: r.index) for e in EMBODIMENTS}


def write_trained_on(path, records: dict[str, list[EpisodeRecord]]) -> None:
    """The episodes a trainer learned from, per embodiment (id, split, sub-tasks): the run's own
    record that no validation or test episode reached it."""
    path.write_text(json.dumps({e: [{"id": r.id, "split": r.split, "tasks": list(r.tasks)} for r in rs]
                                for e, rs in records.items()}, indent=1))


def augmented_stores(ctx: StageContext) -> dict[str, EpisodeStore]:
    return {e: EpisodeStore.open(ctx.upstream("augment") / f"{e}.zarr") for e in EMBODIMENTS}


def task_vocabulary(records: list[EpisodeRecord]) -> list[str]:
    """Every sub-task name seen, sorted: label k means vocabulary[k]; -1 means no known sub-task."""
    return sorted({t for r in records for t in r.tasks})


def training_frame_labels(record: EpisodeRecord, source_index: np.ndarray, vocabulary: list[str]) -> np.ndarray:
    """Integer sub-task label of each augmented frame (mapped through its source frame)."""
    names = subtask_labels(record)[source_index]
    lookup = {name: k for k, name in enumerate(vocabulary)} | {NO_TASK: -1}
    return np.array([lookup[n] for n in names], dtype=np.int64)


def z_at_control_steps(z: np.ndarray, source_index: np.ndarray, length: int) -> np.ndarray:
    """Skill vectors on the robot's control clock: each step takes the z of the latest training
    frame at or before it (identity when both run at the same rate)."""
    return z[z_index(source_index, length)]


def robot_observations(episode: dict[str, np.ndarray], kind: str, image: np.ndarray | None) -> dict[str, np.ndarray]:
    """What the robot may see: joint positions, plus the objects' state ('state', simulation) or the
    camera ('image+proprio')."""
    if kind == "image+proprio":
        return {"image": image, "qpos": episode["qpos"].astype(np.float32)}
    obs = {"qpos": episode["qpos"].astype(np.float32)}
    if "sim_state" in episode:  # simulation: the objects' joint positions are part of the state
        from xskill.sim.kitchen import OBJECT_QPOS

        obs["object_qpos"] = episode["sim_state"][:, OBJECT_QPOS].astype(np.float32)
    return obs


def robot_episodes(ctx: StageContext, kind: str, split: str = "train") -> tuple[list[EpisodeRecord], list[dict]]:
    """Robot episodes of a split as trainers take them: {"obs", "action", "z"} on the control clock."""
    records = [r for r in episodes_by_embodiment(ctx)["robot"] if r.split == split]
    ingest = EpisodeStore.open(ctx.upstream("ingest") / "robot.zarr")
    augmented = augmented_stores(ctx)["robot"]
    z_store = EpisodeStore.open(ctx.upstream("skill-embed") / "robot.zarr")
    crop = ctx.profile.augment.crop
    episodes = []
    for record in records:
        data = ingest.get_episode(record.index, [k for k in ("qpos", "action", "sim_state") if k in ingest.features])
        aug = augmented.get_episode(record.index)
        image = None
        if kind == "image+proprio":
            image = center_crop(aug["image"], crop)[z_index(aug["source_index"], record.length)]
        z = z_at_control_steps(z_store.get_episode(record.index)["z"], aug["source_index"], record.length)
        episodes.append({"obs": robot_observations(data, kind, image), "action": data["action"].astype(np.float32), "z": z})
    return records, episodes


def human_skill_lists(ctx: StageContext, split: str = "train") -> tuple[list[EpisodeRecord], list[np.ndarray]]:
    """The human videos of a split and their z lists (on their training frames, as a prompt's)."""
    records = [r for r in episodes_by_embodiment(ctx)["human"] if r.split == split]
    z_store = EpisodeStore.open(ctx.upstream("skill-embed") / "human.zarr")
    return records, [z_store.get_episode(r.index)["z"] for r in records]


def human_prompt_z(ctx: StageContext, skill_model: SkillModel, human: EpisodeRecord, speed: float) -> np.ndarray:
    """A human video's z list as SAT reads it from the video played at `speed`: the cached z at 1x;
    faster, its training frames subsampled as the faster video's would be, and embedded again."""
    if speed == 1.0:
        return EpisodeStore.open(ctx.upstream("skill-embed") / "human.zarr").get_episode(human.index)["z"]
    frames = augmented_stores(ctx)["human"].get_episode(human.index, ["image"])["image"]
    source = ArrayFrameSource([frames[speed_up(len(frames), speed)]])
    return embed_source(skill_model, source, ctx.profile.skill, ctx.profile.augment, torch.device("cpu"), "human")[0]


def demonstration_episode(index: int, tasks: list[str], task_ends: list[int], arrays: dict[str, np.ndarray],
                          fps: float) -> tuple[EpisodeRecord, dict]:
    """A physics-only demonstration (its "qpos", "object_qpos" and "action" arrays, the sub-tasks
    and the steps they were done at) as robot_episodes gives a run's episode, with 'state'
    observations and no z: for training a policy without collect and ingest (the policy lab, tests)."""
    length = len(arrays["action"])
    record = EpisodeRecord(id=f"demo-{index:04d}", embodiment="robot", index=index, source="", source_sha256="",
                           fps=fps, length=length, tasks=list(tasks), task_ends=list(task_ends))
    obs = {k: arrays[k].astype(np.float32) for k in ("qpos", "object_qpos")}
    episode = {"obs": obs, "action": arrays["action"].astype(np.float32), "z": np.zeros((length, 0), np.float32)}
    return record, episode


def z_index(source_index: np.ndarray, length: int) -> np.ndarray:
    """For each control step, the latest training frame whose source frame is not after it."""
    return np.clip(np.searchsorted(source_index, np.arange(length), side="right") - 1, 0, len(source_index) - 1)
