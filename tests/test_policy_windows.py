import numpy as np

from xskill.data.windows import PolicyWindows, SkillAlignmentSamples, shuffled_batches


def episode(length, start):
    """Values equal to their global frame number, so every gathered index can be read back."""
    t = np.arange(start, start + length, dtype=np.float32)
    return {
        "obs": {
            "qpos": np.stack([t, -t], axis=1),
            "image": np.zeros((length, 4, 4, 3), np.uint8) + (t % 256)[:, None, None, None].astype(np.uint8),
        },
        "action": t[:, None] * np.ones((1, 2), np.float32),
        "z": t[:, None] * np.ones((1, 3), np.float32),
    }


def test_windows_are_edge_padded_within_each_episode():
    episodes = [episode(5, 0), episode(4, 100)]
    windows = PolicyWindows(episodes, obs_horizon=2, pred_horizon=4)
    assert len(windows) == 9
    batch = windows.batch(np.arange(9))
    obs_t = batch["obs"]["qpos"][..., 0]
    action_t = batch["action"][..., 0]
    # first step of an episode: the missing older observation repeats the first frame
    assert obs_t[0].tolist() == [0, 0]
    assert obs_t[5].tolist() == [100, 100]
    assert obs_t[3].tolist() == [2, 3]
    # the chunk starts at the oldest observation (t - 1) and repeats the last action past the end
    assert action_t[0].tolist() == [0, 0, 1, 2]
    assert action_t[3].tolist() == [2, 3, 4, 4]
    assert action_t[4].tolist() == [3, 4, 4, 4]  # never crosses into the next episode
    assert action_t[8].tolist() == [102, 103, 103, 103]
    assert batch["z"][:, 0].tolist() == [0, 1, 2, 3, 4, 100, 101, 102, 103]
    assert batch["obs"]["image"].shape == (9, 2, 4, 4, 3)
    assert batch["obs"]["image"][5, :, 0, 0, 0].tolist() == [100, 100]


def test_a_jittered_z_is_read_from_the_same_episode_and_the_observations_and_actions_stay():
    windows = PolicyWindows([episode(5, 0), episode(4, 100)], obs_horizon=2, pred_horizon=4)
    indices = np.array([0, 1, 4, 5, 8])
    plain = windows.batch(indices)
    jittered = windows.batch(indices, np.array([-3, 2, 2, -1, 5]))
    # shifted within each episode, clipped at its ends, never into the neighbour
    assert jittered["z"][:, 0].tolist() == [0, 3, 4, 100, 103]
    assert np.array_equal(jittered["obs"]["qpos"], plain["obs"]["qpos"])
    assert np.array_equal(jittered["action"], plain["action"])


def test_z_jitter_offsets_are_bounded_drawn_per_step_and_only_for_z_policies():
    from xskill.config import PolicyParams
    from xskill.train.policy import z_offsets

    indices = np.arange(4000)
    params = PolicyParams(condition="z", z_jitter=3)
    offsets = z_offsets(params, indices, seed=0, step=7)
    assert set(offsets.tolist()) == {-3, -2, -1, 0, 1, 2, 3}
    assert np.array_equal(offsets, z_offsets(params, indices, seed=0, step=7))  # a resumed run draws the same
    assert not np.array_equal(offsets, z_offsets(params, indices, seed=0, step=8))
    assert z_offsets(PolicyParams(condition="z"), indices, 0, 7) is None
    assert z_offsets(PolicyParams(condition="task", z_jitter=3), indices, 0, 7) is None


def test_training_z_noise_has_its_std_only_for_z_policies_and_draws_nothing_without_it():
    import torch

    from xskill.config import PolicyParams
    from xskill.train.policy import training_z

    z = torch.ones(2000, 64)
    generator = torch.Generator().manual_seed(0)
    noisy = training_z(z, PolicyParams(condition="z", z_noise=0.3), generator)
    assert abs(float((noisy - z).std()) - 0.3) < 0.01 and abs(float((noisy - z).mean())) < 0.01
    state = generator.get_state()
    for params in (PolicyParams(condition="z"), PolicyParams(condition="task", z_noise=0.3)):
        assert training_z(z, params, generator) is z
    assert torch.equal(generator.get_state(), state)  # the diffusion noise after it is drawn as before


def test_window_shapes_and_dtypes():
    windows = PolicyWindows([episode(7, 0)], obs_horizon=3, pred_horizon=8)
    batch = windows.batch(np.array([6, 0]))
    assert batch["obs"]["qpos"].shape == (2, 3, 2) and batch["obs"]["qpos"].dtype == np.float32
    assert batch["action"].shape == (2, 8, 2)
    assert batch["z"].shape == (2, 3)
    assert windows.obs_shapes == {"image": (4, 4, 3), "qpos": (2,)}


def test_sat_samples_pair_each_step_with_its_episode_tokens():
    samples = SkillAlignmentSamples([episode(5, 0), episode(3, 100)])
    tokens = samples.draw_skill_tokens(4, np.random.default_rng(0))
    assert tokens.shape == (2, 4, 3)
    batch = samples.batch(np.array([1, 6]), tokens)
    assert batch["obs"]["qpos"][:, 0].tolist() == [1, 101]
    assert batch["z"][:, 0].tolist() == [1, 101]
    assert set(batch["skill_tokens"][0, :, 0]) <= {0, 1, 2, 3, 4}
    assert set(batch["skill_tokens"][1, :, 0]) == {100, 101, 102}  # 3 skills up-sampled to 4 tokens


def test_shuffled_batches_cover_every_sample_once():
    batches = shuffled_batches(10, 4, np.random.default_rng(0))
    assert [len(b) for b in batches] == [4, 4, 2]
    assert sorted(np.concatenate(batches).tolist()) == list(range(10))
