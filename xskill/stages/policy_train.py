"""policy-train: the diffusion policy pi(a | s, c), trained on the robot episodes with their own
ground-truth condition c (teacher forcing): the episode's z (`policy.condition: z`), a one-hot of
the sub-task being done (`task`) or nothing (`none`). EMA weights and the normalisers are saved
inside the checkpoint. With `policy.eval_every`, closed-loop rollouts of the validation orders
(never the test orders) during training go into the curves."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from xskill.config import Profile
from xskill.engine.executor import progress_bar, training_progress
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.eval.rollout import ObservationSpec, prompt_skill, rollout_env, rollout_scores
from xskill.io.tables import EpisodeRecord, subtask_labels
from xskill.stages.inputs import robot_episodes, task_vocabulary, write_trained_on
from xskill.train.checkpoint import pick_device
from xskill.train.distributed import train_data_parallel
from xskill.train.policy import save_policy, train_policy


def with_condition(records: list[EpisodeRecord], episodes: list[dict], condition: str) -> tuple[list[dict], list[str]]:
    """The episodes with "z" replaced by the policy's condition, and the task vocabulary (`task`)."""
    if condition == "z":
        return episodes, []
    if condition == "none":
        return [ep | {"z": np.zeros((len(ep["z"]), 0), np.float32)} for ep in episodes], []
    tasks = task_vocabulary(records)
    if not tasks:
        raise StageFailed("policy-train: policy.condition is 'task' but no robot episode has sub-task labels")
    eye = np.eye(len(tasks) + 1, len(tasks), dtype=np.float32)  # the last row: no sub-task left (zeros)
    out = []
    for record, ep in zip(records, episodes, strict=True):
        labels = subtask_labels(record, len(ep["z"]))
        index = np.array([tasks.index(name) if name in tasks else len(tasks) for name in labels])
        out.append(ep | {"z": eye[index]})
    return out, tasks


@dataclass
class ClosedLoopCheck:
    """Rollouts of the validation prompts with the policy's own skill source (a prompt's tracked z
    for a z-conditioned policy: SAT is trained beside, not before, this stage). Rollout r follows
    prompt r mod the number of prompts, with the run's seed + r, not eval.seed, so a second
    evaluation seed reuses the policy. Plain data until called, so a training process of its own
    can take it."""

    profile: Profile
    prompts: list[tuple[list[str], dict]]  # per validation prompt: its order and its episode
    _envs: list = field(default_factory=list)

    def __call__(self, policy) -> dict[str, float]:
        profile = self.profile
        seeds = [profile.seed + r for r in range(profile.policy.eval_rollouts)]
        while len(self._envs) < len(seeds):  # the rollouts run side by side, one env each
            self._envs.append(rollout_env(profile))
        prompts = [(order, functools.partial(prompt_skill, policy, order, episode["z"], episode["obs"]))
                   for order, episode in self.prompts]
        spec = ObservationSpec.of(profile)
        return rollout_scores(self._envs, policy, prompts, spec, seeds, profile.eval.max_steps)


def closed_loop_check(ctx: StageContext) -> ClosedLoopCheck:
    records, episodes = robot_episodes(ctx, ctx.profile.policy.obs, split="validation")
    if not records:
        raise StageFailed("policy-train: policy.eval_every needs validation prompts (collect.validation_orders, "
                          "split 'validation'); the test orders are never rolled out during training")
    return ClosedLoopCheck(ctx.profile, [(list(r.tasks), ep) for r, ep in zip(records, episodes, strict=True)])


def run(ctx: StageContext) -> dict:
    profile = ctx.profile
    records, episodes = robot_episodes(ctx, profile.policy.obs)
    if not episodes:
        raise StageFailed("policy-train: no robot training episodes")
    episodes, tasks = with_condition(records, episodes, profile.policy.condition)
    check = closed_loop_check(ctx) if profile.policy.eval_every else None
    with progress_bar() as bar:
        policy, curves = train_data_parallel(
            profile.engine.processes, pick_device(profile.engine.device), train_policy, episodes, profile.policy, ctx.work,
            seed=profile.seed, progress=training_progress(bar, "policy-train"), tasks=tasks, check=check)
    save_policy(ctx.out / "policy.pt", policy)
    write_trained_on(ctx.out / "trained_on.json", {"robot": records})
    curves.write(ctx.out / "curves.parquet")
    last = curves.rows[-1]
    summary = {"steps": int(last["step"]), "final_loss": round(float(last["loss"]), 5)}
    checks = [row for row in curves.rows if "closed_loop_score" in row]
    if checks:
        summary["closed_loop_score"] = round(float(checks[-1]["closed_loop_score"]), 3)
    return summary
