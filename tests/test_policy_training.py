import numpy as np
import pytest
import torch

from xskill.config import PolicyParams
from xskill.data.windows import PolicyWindows, to_torch
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.train.checkpoint import load_checkpoint
from xskill.train.policy import train_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest


def smooth_episode(length: int, z_dim: int = 4) -> dict:
    t = np.linspace(0.0, 1.0, length, dtype=np.float32)
    action = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), t], axis=1)
    return {
        "obs": {
            "qpos": np.concatenate([action, 0.5 * action, np.zeros((length, 3), np.float32)], axis=1),
            "object_qpos": np.ones((length, 4), np.float32),  # constant: exercises the normaliser's guard
        },
        "action": action,
        "z": np.tile(np.eye(z_dim, dtype=np.float32)[:1], (length, 1)),
    }


def test_policy_overfits_one_trajectory(tmp_path):
    params = PolicyParams(
        obs="state",
        down_dims=(32, 64),
        pred_horizon=8,
        action_horizon=4,
        train_timesteps=20,
        inference_steps=10,
        lr=3e-3,
        warmup_steps=10,
        batch=30,
        epochs=400,
        checkpoint_every=10_000,
    )
    ep = smooth_episode(30)
    policy, curve = train_policy([ep], params, tmp_path, "cpu", seed=0)
    assert curve.rows[-1]["step"] == 400
    assert np.mean([r["loss"] for r in curve.rows[-20:]]) < 0.3 * np.mean(
        [r["loss"] for r in curve.rows[:20]]
    )

    windows = PolicyWindows([ep], params.obs_horizon, params.pred_horizon)
    batch = to_torch(windows.batch(np.arange(30)), "cpu")
    true_chunks = batch["action"][:, params.obs_horizon - 1 : params.obs_horizon - 1 + params.action_horizon]
    errors = []
    for seed in range(3):
        predicted = policy.predict_action(
            batch["obs"], batch["z"], generator=torch.Generator().manual_seed(seed)
        )
        errors.append((predicted - true_chunks).abs())
    errors = torch.stack(errors)
    # actions span [-1, 1]: a mean error under 0.15 is a chunk that follows the curve, where the
    # constant-mean guess is off by ~0.5
    assert errors.mean() < 0.15
    assert errors.amax(dim=(2, 3)).median() < 0.25


def resume_params():
    return PolicyParams(
        obs="state",
        down_dims=(8, 16),
        groups=4,
        kernel=3,
        pred_horizon=4,
        action_horizon=2,
        train_timesteps=10,
        inference_steps=2,
        warmup_steps=2,
        batch=8,
        epochs=3,
        checkpoint_every=4,
    )


def test_interrupted_training_resumes_where_it_stopped(tmp_path):
    episodes = [smooth_episode(12), smooth_episode(8)]  # 20 windows -> 3 steps per epoch, 9 in all
    params = resume_params()
    _, straight = train_policy(episodes, params, tmp_path / "straight", "cpu", seed=3)

    def crash_at_step_6(step, total, loss):
        assert total == 9
        if step == 6:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_policy(episodes, params, tmp_path / "resumed", "cpu", seed=3, progress=crash_at_step_6)
    saved = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")
    assert saved["step"] == 4
    seen = []
    policy, resumed = train_policy(
        episodes,
        params,
        tmp_path / "resumed",
        "cpu",
        seed=3,
        progress=lambda step, total, loss: seen.append(step),
    )
    assert seen == [5, 6, 7, 8, 9]
    assert [r["step"] for r in resumed.rows] == list(range(1, 10))
    assert [r["epoch"] for r in resumed.rows] == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    np.testing.assert_allclose(
        [r["loss"] for r in resumed.rows], [r["loss"] for r in straight.rows], rtol=1e-5
    )
    np.testing.assert_allclose([r["lr"] for r in resumed.rows], [r["lr"] for r in straight.rows])

    # a finished run returns at once, with the EMA weights of the checkpoint
    again, curve = train_policy(
        episodes,
        params,
        tmp_path / "resumed",
        "cpu",
        seed=3,
        progress=lambda *a: pytest.fail("trained again"),
    )
    assert len(curve.rows) == 9
    for a, b in zip(again.state_dict().values(), policy.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_checkpoint_is_plain_data_and_refuses_other_settings(tmp_path):
    episodes = [smooth_episode(12)]
    train_policy(episodes, resume_params(), tmp_path, "cpu", seed=0)
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert {"config", "model", "ema", "optimizer", "lr_schedule", "curve", "step"} <= state.keys()
    assert isinstance(state["config"]["params"], dict)
    with pytest.raises(ValueError, match="other settings"):
        train_policy(
            episodes, resume_params().model_copy(update={"down_dims": (8, 8)}), tmp_path, "cpu", seed=0
        )


def test_near_constant_dimension_does_not_amplify_evaluation_noise(tmp_path):
    """A dimension that barely moves in training (a door never opened) must not turn sensor noise of
    the evaluation's size (0.01) into a different action: the normaliser floors its range."""
    params = PolicyParams(
        obs="state", down_dims=(32, 64), pred_horizon=8, action_horizon=4, train_timesteps=20,
        inference_steps=10, prediction="sample", lr=3e-3, warmup_steps=10, batch=30, epochs=150,
        checkpoint_every=10_000,
    )
    ep = smooth_episode(30)
    ep["obs"]["object_qpos"] = ep["obs"]["object_qpos"] + np.linspace(0, 1e-3, 30, dtype=np.float32)[:, None]
    policy, _ = train_policy([ep], params, tmp_path, "cpu", seed=0)

    windows = PolicyWindows([ep], params.obs_horizon, params.pred_horizon)
    batch = to_torch(windows.batch(np.arange(30)), "cpu")
    noisy = dict(batch["obs"])
    noisy["object_qpos"] = noisy["object_qpos"] + 0.01 * torch.randn(noisy["object_qpos"].shape,
                                                                     generator=torch.Generator().manual_seed(1))
    clean_action = policy.predict_action(batch["obs"], batch["z"], generator=torch.Generator().manual_seed(0))
    noisy_action = policy.predict_action(noisy, batch["z"], generator=torch.Generator().manual_seed(0))
    # actions span [-1, 1]; a min-max normaliser without a floor maps this noise ~20 ranges out
    assert (noisy_action - clean_action).abs().mean() < 0.05


@pytest.mark.parametrize("condition", ["task", "none"])
def test_policy_trains_with_a_task_or_no_condition(tmp_path, condition):
    params = PolicyParams(obs="state", condition=condition, down_dims=(16, 32), pred_horizon=8, action_horizon=4,
                          train_timesteps=10, inference_steps=4, batch=16, epochs=2, checkpoint_every=10_000)
    ep = smooth_episode(20, z_dim=3)
    if condition == "none":
        ep["z"] = np.zeros((20, 0), np.float32)
    tasks = ["kettle", "microwave", "slide_cabinet"] if condition == "task" else []
    policy, curve = train_policy([ep], params, tmp_path, "cpu", seed=0, tasks=tasks)
    assert np.isfinite(curve.rows[-1]["loss"]) and policy.tasks == tasks
    obs = {k: torch.from_numpy(v[:2])[None] for k, v in ep["obs"].items()}
    condition_vector = policy.task_condition("microwave") if condition == "task" else torch.zeros(1, 0)
    assert policy.predict_action(obs, condition_vector).shape == (1, 4, 3)


def test_relative_actions_follow_a_trajectory_and_need_matching_joints(tmp_path):
    """Absolute joint targets learnt as offsets from the observed joints: the chunk comes back in
    absolute terms and tracks the demonstration."""
    t = np.linspace(0.0, 1.0, 31, dtype=np.float32)
    joints = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t), 2 * t], axis=1)
    ep = {"obs": {"qpos": joints[:-1]}, "action": joints[1:], "z": np.zeros((30, 1), np.float32)}
    params = PolicyParams(obs="state", relative_actions=True, prediction="sample", down_dims=(32, 64), pred_horizon=8,
                          action_horizon=4, train_timesteps=20, inference_steps=10, lr=3e-3, warmup_steps=10,
                          batch=30, epochs=300, checkpoint_every=10_000)
    policy, _ = train_policy([ep], params, tmp_path, "cpu", seed=0)
    windows = PolicyWindows([ep], params.obs_horizon, params.pred_horizon)
    batch = to_torch(windows.batch(np.arange(30)), "cpu")
    predicted = policy.predict_action(batch["obs"], batch["z"], generator=torch.Generator().manual_seed(0))
    true_chunks = batch["action"][:, params.obs_horizon - 1 : params.obs_horizon - 1 + params.action_horizon]
    hold_still = (batch["obs"]["qpos"][:, -1:] - true_chunks).abs().mean()
    assert (predicted - true_chunks).abs().mean() < 0.25 * hold_still  # hold-still error: ~0.4

    with pytest.raises(ValueError, match="relative_actions needs a 'qpos'"):
        SkillConditionedDiffusionPolicy({"qpos": (9,)}, 7, 1, params)


def test_closed_loop_checks_leave_the_trained_weights_unchanged(tmp_path):
    """How often the checks run is a cost setting only: a check that samples actions from the
    global random state (as a careless one would) must not move the training's own draws."""
    episodes = [smooth_episode(12), smooth_episode(8)]
    plain, _ = train_policy(episodes, resume_params(), tmp_path / "plain", "cpu", seed=3)
    calls = []

    def check(policy):
        calls.append(policy.training)
        batch = to_torch(PolicyWindows(episodes, 2, 4).batch(np.arange(4)), "cpu")
        policy.predict_action(batch["obs"], batch["z"])  # global torch random state
        return {"score": float(np.random.rand())}  # global numpy random state

    checked_params = resume_params().model_copy(update={"eval_every": 2})
    checked, curve = train_policy(episodes, checked_params, tmp_path / "checked", "cpu", seed=3, check=check)
    assert calls == [False] * 5  # steps 2, 4, 6, 8 and the last (9), on the EMA copy in eval mode
    assert [r["step"] for r in curve.rows if "closed_loop_score" in r] == [2, 4, 6, 8, 9]
    for a, b in zip(plain.state_dict().values(), checked.state_dict().values(), strict=True):
        assert torch.equal(a, b)
