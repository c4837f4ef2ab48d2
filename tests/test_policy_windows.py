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
