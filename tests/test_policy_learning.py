"""The policy in the kitchen: a short training on physics-only demonstrations of one sub-task
gives a diffusion policy that does it from the start pose; and the execution pieces alone."""

import numpy as np
import pytest

from xskill.config import PolicyParams
from xskill.eval.rollout import (
    ObservationSpec,
    RolloutRecord,
    TaskSkill,
    TemporalEnsemble,
    rollout,
    where_stopped,
)
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.sim.kitchen import CONTROL_TIMESTEP, KitchenEnv
from xskill.sim.teleop import demonstrate
from xskill.stages.inputs import demonstration_episode
from xskill.stages.policy_train import with_condition
from xskill.train.policy import train_policy

TASK = "microwave"
MAX_STEPS = 120  # the operator needs ~55-65 steps
SPEC = ObservationSpec("state", 0, 0)


def test_temporal_ensemble_weights_each_plan_by_its_age():
    ensemble = TemporalEnsemble(decay=np.log(2))  # a plan one step older weighs half
    first = ensemble.action(0, np.array([[0.0], [10.0], [20.0]]))
    assert first == pytest.approx([0.0])
    second = ensemble.action(1, np.array([[4.0], [4.0], [4.0]]))  # this step: 10 (age 1), 4 (age 0)
    assert second == pytest.approx([(0.5 * 10 + 4) / 1.5])
    ensemble.action(2, np.array([[1.0], [1.0], [1.0]]))
    fourth = ensemble.action(3, np.array([[7.0], [7.0], [7.0]]))  # the step-0 plan ended at step 2
    assert len(ensemble.chunks) == 3 and fourth == pytest.approx([(0.25 * 4 + 0.5 * 1 + 7) / 1.75])


def test_where_stopped_names_the_first_prompted_task_left():
    env = KitchenEnv(render_size=None)
    env.reset(seed=0)
    still = RolloutRecord(sim_state=[env.get_sim_state()] * 60)
    stop = where_stopped(env, ["microwave", "kettle"], ["kettle"], still)
    assert stop["task"] == "microwave" and stop["distance"] > 0.1 and not stop["arm_moving"]
    assert where_stopped(env, ["kettle"], ["microwave", "kettle"], still)["task"] is None


def test_a_short_training_opens_the_microwave(tmp_path, one_thread):
    """16 demonstrations, 2000 steps of an MLP denoiser (~40 s of one core). Measured: temporal
    ensembling opened it in 8 of 8 rollouts (seeds 0-7), chunks of 8 in 4 of 8, so the check
    uses ensembling."""
    pairs = []
    for i in range(16):
        demo = demonstrate((TASK,), seed=100 + i, max_steps=MAX_STEPS)
        assert demo.success
        arrays = {"qpos": demo.qpos, "object_qpos": demo.object_qpos, "action": demo.action}
        pairs.append(demonstration_episode(i, list(demo.task_order), demo.task_ends, arrays, 1.0 / CONTROL_TIMESTEP))
    episodes, tasks = with_condition([r for r, _ in pairs], [e for _, e in pairs], "task")
    params = PolicyParams(condition="task", network="mlp", mlp_width=256, mlp_depth=3, prediction="sample",
                          relative_actions=True, lr=1e-3, warmup_steps=50, batch=128, epochs=250, obs_noise=0.01,
                          checkpoint_every=100_000, execution="ensemble")
    policy, curve = train_policy(episodes, params, tmp_path, "cpu", seed=0, tasks=tasks)
    assert curve.rows[-1]["loss"] < 0.1 * curve.rows[0]["loss"]
    env = KitchenEnv(render_size=None, obs_noise=0.01, max_steps=MAX_STEPS)
    done = [rollout(env, policy, TaskSkill(policy, [TASK]), SPEC, seed, MAX_STEPS) for seed in range(3)]
    assert sum(completed == [TASK] for completed, _ in done) >= 2, f"completed {[c for c, _ in done]}"
    # told what was prompted, a rollout that has done it all stops at that step, as it was then
    for seed, (completed, full) in enumerate(done):
        short_completed, short = rollout(env, policy, TaskSkill(policy, [TASK]), SPEC, seed, MAX_STEPS, prompted=[TASK])
        assert short_completed == completed and len(full.action) == MAX_STEPS
        if completed:
            assert len(short.action) == full.completion_steps[0] < MAX_STEPS
            np.testing.assert_array_equal(np.array(short.action), np.array(full.action[: len(short.action)]))


def test_rollouts_side_by_side_act_as_each_alone():
    """evaluate batches the policy calls of parallel rollouts; each rollout draws its noise from its
    own seed, so its actions are the ones it takes alone (to float rounding of the batched call)."""
    import torch

    from xskill.eval.rollout import rollouts

    torch.manual_seed(0)
    params = PolicyParams(obs="state", condition="task", network="mlp", mlp_width=64, mlp_depth=2, pred_horizon=8,
                          action_horizon=4, prediction="sample")
    env = KitchenEnv(render_size=None, obs_noise=0.01, max_steps=16)
    obs, _ = env.reset(seed=0)
    lowdim = {k: np.asarray(obs[k], np.float32)[None] + np.random.default_rng(0).normal(0, 0.3, (64, obs[k].shape[0]))
              for k in ("qpos", "object_qpos")}
    policy = SkillConditionedDiffusionPolicy({k: v.shape[1:] for k, v in lowdim.items()}, 9, 1, params, [TASK])
    policy.fit_normalizers(lowdim, lowdim["qpos"][:, None, :].repeat(8, axis=1))
    policy.eval()
    seeds = [3, 4, 5]
    alone = [rollout(KitchenEnv(render_size=None, obs_noise=0.01, max_steps=16), policy, TaskSkill(policy, [TASK]),
                     SPEC, seed, 16)[1] for seed in seeds]
    envs = [KitchenEnv(render_size=None, obs_noise=0.01, max_steps=16) for _ in seeds]
    together = [record for _, record in rollouts(envs, policy, [TaskSkill(policy, [TASK]) for _ in seeds], SPEC, seeds, 16)]
    for one, batched in zip(alone, together, strict=True):
        assert len(batched.action) == 16
        np.testing.assert_allclose(np.array(batched.action), np.array(one.action), atol=1e-4)
    assert not np.allclose(together[0].action[0], together[1].action[0])  # each seed its own noise


def test_a_camera_rollout_renders_only_the_frames_a_replanning_reads_and_reads_the_true_ones():
    import torch

    from xskill.eval.rollout import rollouts

    torch.manual_seed(0)
    params = PolicyParams(obs="image+proprio", image_encoder="conv3", image_feature=8, condition="task", network="mlp",
                          mlp_width=32, mlp_depth=2, pred_horizon=8, action_horizon=4, prediction="sample")
    size, steps = 48, 12
    policy = SkillConditionedDiffusionPolicy({"image": (size, size, 3), "qpos": (9,)}, 9, 1, params, [TASK])
    qpos = np.random.default_rng(0).normal(0, 0.3, (64, 9)).astype(np.float32)
    policy.fit_normalizers({"qpos": qpos}, qpos[:, None, :].repeat(8, axis=1))
    policy.eval()
    read = []  # the images of every replanning, (rollouts, obs_horizon, S, S, 3)
    predict = policy.predict_action
    policy.predict_action = lambda obs, z, **kw: read.append(obs["image"].numpy()) or predict(obs, z, **kw)
    env = KitchenEnv(render_size=size, max_steps=steps, image_every_step=False)
    renders = []
    render = env.render
    env.render = lambda: renders.append(env.steps) or render()
    spec = ObservationSpec("image+proprio", size, size)
    (_, record), = rollouts([env], policy, [TaskSkill(policy, [TASK])], spec, [0], steps)
    # replanning at steps 0, 4, 8 reads steps (0, 0), (3, 4), (7, 8): rendered once each, nothing else
    assert renders == [0, 3, 4, 7, 8]  # none after the last replanning (at 12 the step limit ends it)
    assert len(read) == 3
    truth = KitchenEnv(render_size=size)
    for images, (older, newer) in zip(read, [(0, 0), (3, 4), (7, 8)], strict=True):
        for image, t in zip(images[0], (older, newer), strict=True):
            truth.set_sim_state(record.sim_state[t])
            np.testing.assert_array_equal(image, truth.render())
