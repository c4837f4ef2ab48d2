"""What the policy is conditioned on: the sub-task labels of training episodes and the sub-task a
rollout asks for next."""

import numpy as np
import pytest
import torch

from xskill.config import PolicyParams
from xskill.eval.rollout import TaskSkill, TrackedPromptSkill
from xskill.io.tables import EpisodeRecord
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.stages.policy_train import with_condition

TASKS = ["kettle", "microwave", "slide_cabinet"]


def record(tasks, ends, length):
    return EpisodeRecord(id="e", embodiment="robot", index=0, source="x", source_sha256="", fps=12.5, length=length,
                         tasks=tasks, task_ends=ends)


def policy(condition="task", z_dim=3):
    params = PolicyParams(obs="state", condition=condition, down_dims=(16, 32), pred_horizon=8, action_horizon=4)
    return SkillConditionedDiffusionPolicy({"qpos": (2,)}, 2, z_dim, params, TASKS if condition == "task" else ())


def test_task_condition_is_the_sub_task_being_done_then_zeros():
    records = [record(["microwave", "kettle"], [3, 6], 9), record(["slide_cabinet"], [4], 9)]
    episodes = [{"obs": {}, "action": np.zeros((9, 2)), "z": np.zeros((9, 5))} for _ in records]
    out, tasks = with_condition(records, episodes, "task")
    assert tasks == TASKS
    first = out[0]["z"]
    assert first.shape == (9, 3)
    assert [TASKS[i] if row.any() else None for i, row in zip(first.argmax(1), first, strict=True)] == [
        "microwave"] * 4 + ["kettle"] * 3 + [None] * 2
    none, _ = with_condition(records, episodes, "none")
    assert none[0]["z"].shape == (9, 0)


def test_task_skill_asks_for_the_first_prompted_sub_task_not_done():
    skill = TaskSkill(policy(), ["microwave", "kettle", "slide_cabinet"])
    ask = lambda done: TASKS[int(skill({}, done).argmax())] if skill({}, done).any() else None  # noqa: E731
    assert ask([]) == "microwave"
    assert ask(["microwave"]) == "kettle"
    assert ask(["kettle"]) == "microwave"  # done out of order: microwave is still the first not done
    assert ask(["microwave", "kettle", "slide_cabinet"]) is None


def test_tracked_prompt_follows_the_rollout_forward_only():
    z_policy = policy("z", z_dim=1)
    z_policy.obs_encoder.fit_normalizers({"qpos": np.array([[0.0, 0.0], [10.0, 10.0]])}, 0.2)
    states = np.stack([np.linspace(0, 10, 11)] * 2, axis=1).astype(np.float32)
    skill = TrackedPromptSkill(z_policy, {"qpos": states}, np.arange(11, dtype=np.float32)[:, None], window=4)
    skill.start(np.random.default_rng(0))
    at = lambda q: float(skill({"qpos": torch.tensor([[q, q]])}, [])[0, 0])  # noqa: E731
    assert at(2.1) == 2.0
    assert at(9.0) == 5.0  # at most `window` frames ahead per call
    assert at(0.0) == 5.0  # never backwards


def test_tracker_on_the_sim_state_reads_the_objects_from_the_env_not_the_policy():
    from xskill.eval.rollout import skill_conditions

    z_policy = policy("z", z_dim=1)  # reads the joints alone, like a camera policy's low-dim keys
    z_policy.obs_encoder.fit_normalizers({"qpos": np.array([[0.0, 0.0], [1.0, 1.0]])}, 0.2)
    # the arm stands still while a door opens: the joints cannot tell the prompt's phase, the door can
    prompt = {"qpos": np.zeros((11, 2), np.float32), "object_qpos": np.linspace(0, 1, 11, dtype=np.float32)[:, None]}
    z = np.arange(11, dtype=np.float32)[:, None]
    joints = TrackedPromptSkill(z_policy, prompt, z, window=20)
    state = TrackedPromptSkill(z_policy, prompt, z, window=20, on_sim_state=True)
    assert state.env_keys == ("object_qpos",) and joints.env_keys == ()
    for skill in (joints, state):
        skill.start(np.random.default_rng(0))
    view = {"qpos": torch.zeros(2, 2)}  # the policy's view has no object state
    env_obs = [{"qpos": np.zeros(2), "object_qpos": np.array([0.7])}] * 2
    out = skill_conditions([joints, state], view, [[], []], env_obs)
    assert out[:, 0].tolist() == [0.0, 7.0]


def test_policy_condition_is_validated():
    with pytest.raises(ValueError, match="one condition entry per task"):
        policy("task", z_dim=2)


def test_each_prompt_its_own_seeds_and_the_diagnostic_its_own_count_and_no_viewer_frames():
    from pathlib import Path

    from xskill.config import load_profile
    from xskill.stages.evaluate import plan_jobs

    profile = load_profile("kitchen", ["eval.rollouts=30", "eval.batch=25", "eval.tracked_cross_rollouts=7",
                                       "eval.record_frames=1"])
    prompts = [{"id": p, "tasks": ("kettle",)} for p in ("p0", "p1")]
    jobs = plan_jobs(profile, prompts, (Path("policy.pt"), Path("sat.pt")))
    seeds = {(j.prompt_id, j.condition): [] for j in jobs}
    for job in jobs:
        seeds[job.prompt_id, job.condition] += job.seeds
    # each prompt its own seeds, every condition of a prompt the same ones (paired)
    assert seeds["p0", "same"] == seeds["p0", "cross_x1"] == list(range(30))
    assert seeds["p1", "cross_x1.5"] == seeds["p1", "tracked"] == list(range(30, 60))
    assert seeds["p0", "tracked_cross"] == list(range(7)) and seeds["p1", "tracked_cross"] == list(range(30, 37))
    framed = {(j.prompt_id, j.condition) for j in jobs if j.record_frames}
    assert framed == {("p0", c) for c in ("same", "cross_x1", "cross_x1.5", "tracked")}
    off = plan_jobs(load_profile("kitchen", ["eval.tracked_cross_rollouts=0"]), prompts, (Path("a"), Path("b")))
    assert "tracked_cross" not in {j.condition for j in off}
    # the tracker on the simulator state: a camera policy's diagnostic, its own count, the tracked prompt
    prompts_z = [p | {"tracked_state": np.zeros((3, 1)), "tracked_state_obs": {"qpos": np.zeros((3, 9))}} for p in prompts]
    on = plan_jobs(load_profile("kitchen", ["eval.tracked_state_rollouts=3"]), prompts_z, (Path("a"), Path("b")))
    state_jobs = [j for j in on if j.condition == "tracked_state"]
    assert [j.seeds for j in state_jobs] == [(0, 1, 2), (10, 11, 12)] and not any(j.record_frames for j in state_jobs)
    assert all(j.prompt_obs is not None for j in state_jobs)
    state_profile = load_profile("kitchen-state", ["eval.tracked_state_rollouts=3"])
    assert "tracked_state" not in {j.condition for j in plan_jobs(state_profile, prompts, (Path("a"), Path("b")))}
    # the true sub-task does not read the prompt: two prompts of one order are 2 x 30 distinct rollouts
    task = plan_jobs(load_profile("kitchen", ["eval.rollouts=30", "policy.condition=task"]), prompts, (Path("a"), Path("b")))
    task_seeds = [seed for j in task for seed in j.seeds]
    assert {j.condition for j in task} == {"task"} and sorted(task_seeds) == list(range(60))
