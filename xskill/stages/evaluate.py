"""evaluate: the robot performs task orders it never practised, prompted by one demonstration.

For every prompt demonstration of a test order (`collect.held_out_orders`, split 'prompt'; never
the validation orders) and condition, `eval.rollouts` seeded rollouts
of `eval.max_steps` control steps from the standard initial pose with observation noise. The
conditions follow the policy's `policy.condition`:

- z (XSkill)  same: the robot's own prompt video, through SAT; cross_x<s>: the other embodiment's
              (sphere / human) prompt video at speed s, through SAT. A faster prompt is the video
              resampled to 1/s of its frames and re-embedded.
              tracked: a control without SAT, the robot prompt's own z at the prompt frame
              nearest the current state (moving forward only, so in step with the rollout).
              tracked_cross (a diagnostic that needs paired videos, eval.tracked_cross_rollouts
              rollouts per prompt): the human prompt's own z at the frame the robot tracker picks.
              tracked_state (a diagnostic for a camera policy that reads the simulator state,
              eval.tracked_state_rollouts rollouts per prompt): tracked, but matching the
              prompt on the joints and the objects' state, where tracked has the joints alone.
- task        task: the policy is given the first prompted sub-task not yet completed (what a
              perfect skill channel would give; no video, no SAT).
- none        none: an unconditioned policy (the prompt cannot reach it).

`xskill ablate policy.condition z task none` puts the three side by side. Score: prompted
sub-tasks completed in the prompted order (greedy) / number of sub-tasks, pooled as the mean over
the test orders, with a 95 % bootstrap interval: within each order the prompts, then the rollouts
within each prompt, resampled (eval/metrics.py).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from xskill.config import Profile
from xskill.engine.pipeline import StageContext, StageFailed
from xskill.eval.metrics import in_order_completed, pooled_summary
from xskill.eval.results import results_table
from xskill.eval.rollout import ObservationSpec, prompt_skill, rollout_env, rollouts
from xskill.io.episode_store import EpisodeStore
from xskill.stages.inputs import (
    augmented_stores,
    episodes_by_embodiment,
    human_prompt_z,
    robot_observations,
    z_at_control_steps,
)
from xskill.train.policy import load_policy
from xskill.train.sat import load_sat
from xskill.train.skill_discovery import load_skill_model


@dataclass(frozen=True)
class RolloutJob:
    """Rollouts of one prompt and condition, one per seed, run side by side in one worker."""

    condition: str
    prompt_id: str
    prompt_embodiment: str
    prompted: tuple[str, ...]
    seeds: tuple[int, ...]
    prompt_z: np.ndarray | None  # the prompt's skill list (condition z only)
    prompt_obs: dict | None  # the robot prompt's low-dim observations ('tracked' only)
    record_frames: int  # the first this many seeds' rollouts are rendered for the viewer
    models: tuple[Path, Path]  # policy, SAT
    profile: Profile


def condition_names(profile: Profile) -> list[str]:
    if profile.policy.condition == "z":
        return (["same"] + [f"cross_x{speed:g}" for speed in profile.eval.speeds] + ["tracked"]
                + (["tracked_cross"] if profile.eval.tracked_cross_rollouts else [])
                + (["tracked_state"] if profile.eval.tracked_state_rollouts and profile.policy.obs != "state" else []))
    return [profile.policy.condition]


_MODELS: dict[tuple, tuple] = {}
_ENVS: dict[tuple, object] = {}


def run_rollouts(job: RolloutJob) -> list[dict]:
    """A job's rollouts in a worker; models and envs are loaded once per worker process."""
    from xskill.sim.kitchen import load_render_model
    from xskill.sim.render import SceneRenderer

    if job.models not in _MODELS:
        _MODELS[job.models] = (load_policy(job.models[0]), load_sat(job.models[1]))
    policy, sat = _MODELS[job.models]
    profile = job.profile
    env_key = (profile.policy.obs, profile.sim.render_size, profile.sim.init_noise, profile.eval.obs_noise,
               profile.eval.max_steps)
    envs = _ENVS.setdefault(env_key, [])
    while len(envs) < len(job.seeds):
        envs.append(rollout_env(profile))
    spec = ObservationSpec.of(profile)
    skills = [prompt_skill(policy, job.prompted, job.prompt_z, job.prompt_obs, sat, job.condition == "tracked_state")
              for _ in job.seeds]
    done = rollouts(envs[: len(job.seeds)], policy, skills, spec, job.seeds, profile.eval.max_steps,
                    [job.prompted] * len(job.seeds))
    results = []
    for r, (seed, (completed, record)) in enumerate(zip(job.seeds, done, strict=True)):
        arrays = {
            "qpos": np.asarray(record.qpos, np.float32),
            "action": np.asarray(record.action, np.float32),
            "sim_state": np.asarray(record.sim_state),
        }
        if job.prompt_z is not None:  # the predicted z beside the prompt's, stretched to the rollout's length
            steps = len(arrays["action"])
            reference = job.prompt_z[np.minimum(np.arange(steps) * len(job.prompt_z) // steps, len(job.prompt_z) - 1)]
            arrays["z_pred"] = np.asarray(record.z_pred, np.float32)
            arrays["z_prompt"] = reference.astype(np.float32)
        frames = None
        if r < job.record_frames:
            key = ("render", profile.sim.render_size)
            if key not in _ENVS:
                _ENVS[key] = SceneRenderer(load_render_model(), profile.sim.render_size, profile.sim.camera)
            frames = _ENVS[key].render_states(arrays["sim_state"])
        matched = in_order_completed(job.prompted, completed)
        row = {
            "condition": job.condition, "prompt_id": job.prompt_id, "prompt_embodiment": job.prompt_embodiment,
            "seed": seed, "prompted": list(job.prompted), "completed": completed,
            "completion_steps": record.completion_steps, "score": matched / len(job.prompted),
            "full_success": matched == len(job.prompted),
        }
        results.append({"row": row, "arrays": arrays, "frames": frames})
    return results


def prompt_skills(ctx: StageContext, split: str = "prompt") -> list[dict]:
    """Per prompt demonstration of a split (the test orders' 'prompt'; the labs: 'validation'): its
    task order and the z lists each condition gives SAT."""
    profile = ctx.profile
    records = episodes_by_embodiment(ctx)
    stores = augmented_stores(ctx)
    z_stores = {e: EpisodeStore.open(ctx.upstream("skill-embed") / f"{e}.zarr") for e in stores}
    skill_model = load_skill_model(ctx.upstream("skill-embed") / "model.pt", torch.device("cpu"))
    humans = {r.id: r for r in records["human"] if r.split == split}
    robot_store = EpisodeStore.open(ctx.upstream("ingest") / "robot.zarr")
    prompts = []
    for robot in (r for r in records["robot"] if r.split == split):
        human = humans.get(robot.id)
        if human is None:
            raise StageFailed(f"evaluate: prompt {robot.id} has no video of the other embodiment")
        entry = {"id": robot.id, "tasks": tuple(robot.tasks)}
        prompts.append(entry)
        if profile.policy.condition != "z":  # the prompt reaches the policy as its task order only
            continue
        entry["same"] = z_stores["robot"].get_episode(robot.index)["z"]
        source_index = stores["robot"].get_episode(robot.index, ["source_index"])["source_index"]
        entry["tracked"] = z_at_control_steps(entry["same"], source_index, robot.length)
        entry["tracked_obs"] = robot_observations(robot_store.get_episode(robot.index, ["qpos", "sim_state"]), "state", None)
        entry["tracked_state"], entry["tracked_state_obs"] = entry["tracked"], entry["tracked_obs"]
        for speed in profile.eval.speeds:
            entry[f"cross_x{speed:g}"] = human_prompt_z(ctx, skill_model, human, speed)
        if profile.eval.tracked_cross_rollouts:
            if human.length != robot.length:
                raise StageFailed(f"evaluate: eval.tracked_cross_rollouts needs paired videos, but prompt {robot.id}'s human video "
                                  f"has {human.length} steps and its robot episode {robot.length}")
            human_index = stores["human"].get_episode(human.index, ["source_index"])["source_index"]
            entry["tracked_cross"] = z_at_control_steps(z_stores["human"].get_episode(human.index)["z"], human_index,
                                                        human.length)
            entry["tracked_cross_obs"] = entry["tracked_obs"]
    if not prompts:
        raise StageFailed(f"evaluate: no prompt demonstrations (split '{split}') in the episodes table")
    return prompts


def plan_jobs(profile: Profile, prompts: list[dict], models: tuple[Path, Path]) -> list[RolloutJob]:
    """Per prompt and condition, its seeds in groups of eval.batch; only the first prompt's first
    eval.record_frames rollouts of each condition but the diagnostic are rendered for the viewer.
    Each prompt has its own seeds (prompt p: eval.seed + p * eval.rollouts onwards), shared by its
    conditions: a condition the prompt cannot reach (task, none) would otherwise repeat the same
    rollouts once per prompt. models: the policy's and SAT's checkpoints."""
    diagnostics = {"tracked_cross": profile.eval.tracked_cross_rollouts,
                   "tracked_state": profile.eval.tracked_state_rollouts}
    jobs = []
    for p, prompt in enumerate(prompts):
        for condition in condition_names(profile):
            diagnostic = condition in diagnostics  # fewer rollouts, no frames: it only has to tell its score from tracked's
            count = diagnostics.get(condition, profile.eval.rollouts)
            first = profile.eval.seed + p * profile.eval.rollouts
            seeds = [first + r for r in range(count)]
            for start in range(0, len(seeds), profile.eval.batch):
                jobs.append(RolloutJob(
                    condition=condition, prompt_id=prompt["id"],
                    prompt_embodiment="human" if condition.startswith("cross") or condition == "tracked_cross" else "robot",
                    prompted=prompt["tasks"], seeds=tuple(seeds[start : start + profile.eval.batch]),
                    prompt_z=prompt.get(condition), prompt_obs=prompt.get(f"{condition}_obs"),
                    record_frames=max(profile.eval.record_frames - start, 0) if p == 0 and not diagnostic else 0,
                    models=models, profile=profile,
                ))
    # The diagnostic's rollouts fail to the step limit, the longest jobs: started first, the
    # workers' last jobs are short ones and they finish together.
    return sorted(jobs, key=lambda job: job.condition != "tracked_cross")


def run(ctx: StageContext) -> dict:
    profile = ctx.profile
    models = (ctx.upstream("policy-train") / "policy.pt", ctx.upstream("sat-train") / "sat.pt")
    jobs = plan_jobs(profile, prompt_skills(ctx), models)
    rows = []
    store = frames_store = None
    for job, group in ctx.executor.map(run_rollouts, jobs, desc="evaluate rollout groups"):
        if isinstance(group, BaseException):
            raise StageFailed(f"evaluate: rollouts {job.condition}/{job.prompt_id}/seeds {job.seeds[0]}-{job.seeds[-1]} "
                              f"failed: {group!r}") from group
        for result in group:
            arrays, row = result["arrays"], result["row"]
            if store is None:
                features = {k: (v.shape[1:], str(v.dtype)) for k, v in arrays.items()}
                store = EpisodeStore.create(ctx.out / "rollouts.zarr", features, fps=12.5)
            row["rollout_id"] = len(rows)
            row["index"] = store.add_episode(arrays)
            row["frames_index"] = -1
            if result["frames"] is not None:
                if frames_store is None:
                    frames_store = EpisodeStore.create(ctx.out / "rollout_frames.zarr",
                                                       {"image": (result["frames"].shape[1:], "uint8")}, fps=12.5)
                row["frames_index"] = frames_store.add_episode({"image": result["frames"]})
            rows.append(row)
    store.close()
    if frames_store is not None:
        frames_store.close()
    pq.write_table(pa.Table.from_pylist(rows), ctx.out / "rollouts.parquet")
    summary = summarise(rows, condition_names(profile))
    (ctx.out / "results.json").write_text(json.dumps(summary, indent=1))
    table = results_table(summary, profile)
    (ctx.out / "results.md").write_text(table)
    ctx.console.print(table)
    return {c: round(100 * summary[c]["score"], 1) for c in summary}


def summarise(rows: list[dict], conditions: list[str]) -> dict:
    """Per condition: pooled over the test orders with a 95 % interval, and per order."""
    return {c: pooled_summary([r for r in rows if r["condition"] == c]) for c in conditions}
