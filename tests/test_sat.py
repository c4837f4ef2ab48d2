import numpy as np
import pytest
import torch

from xskill.config import SatParams
from xskill.models.sat import SkillAlignmentTransformer, sample_skill_indices, sample_skill_tokens
from xskill.train.sat import load_sat, save_sat


def test_long_list_gives_a_sorted_subset_without_repeats():
    rng = np.random.default_rng(0)
    for length in [10, 37, 500]:
        idx = sample_skill_indices(length, 10, rng)
        assert len(idx) == 10
        assert np.all(np.diff(idx) > 0)  # sorted, no repeats
        assert idx.min() >= 0 and idx.max() < length


def test_short_list_is_up_sampled_evenly_and_covered():
    rng = np.random.default_rng(1)
    idx = sample_skill_indices(7, 100, rng)
    assert len(idx) == 100
    assert np.all(np.diff(idx) >= 0)
    counts = np.bincount(idx, minlength=7)
    assert counts.min() >= 14 and counts.max() <= 15 and counts.sum() == 100  # 100 = 7 * 14 + 2
    assert sample_skill_indices(1, 5, rng).tolist() == [0] * 5


def test_tokens_are_redrawn_and_keep_time_order():
    z_list = np.arange(50, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32)
    rng = np.random.default_rng(2)
    first, second = sample_skill_tokens(z_list, 8, rng), sample_skill_tokens(z_list, 8, rng)
    assert first.shape == (8, 3)
    assert np.all(np.diff(first[:, 0]) > 0)
    assert not np.array_equal(first, second)
    with pytest.raises(ValueError):
        sample_skill_indices(0, 4, rng)


def tiny_sat(obs_kind="state", shapes=None, layout="joint"):
    params = SatParams(tokens=6, layers=2, heads=2, ff=32, layout=layout)
    return SkillAlignmentTransformer(
        obs_kind, shapes or {"qpos": (9,), "object_qpos": (21,)}, 8, params, feature_dim=16
    )


@pytest.mark.parametrize("layout", ["joint", "cross"])
def test_sat_predicts_one_z_per_observation(layout):
    sat = tiny_sat(layout=layout)
    obs = {"qpos": torch.randn(4, 9), "object_qpos": torch.randn(4, 21)}
    assert sat(obs, torch.randn(4, 6, 8)).shape == (4, 8)
    with pytest.raises(ValueError, match="6 skill tokens"):
        sat(obs, torch.randn(4, 5, 8))


def test_image_sat_encodes_the_camera_with_resnet():
    sat = tiny_sat("image+proprio", {"image": (32, 32, 3), "qpos": (9,)})
    obs = {"image": torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8), "qpos": torch.randn(2, 9)}
    assert sat.predict(obs, torch.randn(2, 6, 8)).shape == (2, 8)


def test_saved_sat_loads_with_weights_only(tmp_path):
    sat = tiny_sat()
    save_sat(tmp_path / "sat.pt", sat)
    assert torch.load(tmp_path / "sat.pt", weights_only=True)["config"]["params"]["layers"] == 2
    loaded = load_sat(tmp_path / "sat.pt")
    obs = {"qpos": torch.randn(3, 9), "object_qpos": torch.randn(3, 21)}
    tokens = torch.randn(3, 6, 8)
    assert torch.equal(loaded.predict(obs, tokens), sat.predict(obs, tokens))


@pytest.mark.parametrize("layout", ["joint", "cross"])
def test_a_demo_encoded_once_reads_as_one_per_state(layout):
    """States that share a demo through demo_index get the z they get with the demo repeated per
    state, and a state's z does not depend on which other states share its batch."""
    torch.manual_seed(0)
    sat = tiny_sat(layout=layout).eval()
    obs = {"qpos": torch.randn(5, 9), "object_qpos": torch.randn(5, 21)}
    demos = torch.randn(2, 6, 8)
    demo_index = torch.tensor([0, 1, 1, 0, 1])
    shared = sat.predict(obs, demos, demo_index)
    repeated = sat.predict(obs, demos[demo_index])
    torch.testing.assert_close(shared, repeated, rtol=1e-5, atol=1e-6)
    alone = sat.predict({k: v[2:3] for k, v in obs.items()}, demos[1:2])
    torch.testing.assert_close(alone, shared[2:3], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("layout", ["joint", "cross"])
def test_side_by_side_rollouts_read_sat_in_one_call_as_each_alone(layout):
    """evaluate's parallel rollouts read SAT in one batched call: each rollout gets the z its own
    prompt gives it alone, not another rollout's."""
    from xskill.eval.rollout import SatSkill, skill_conditions

    torch.manual_seed(0)
    sat = tiny_sat(layout=layout)
    rng = np.random.default_rng(0)
    skills = [SatSkill(sat, rng.normal(size=(30 + 10 * i, 8)).astype(np.float32)) for i in range(3)]
    for skill in skills:
        skill.start(rng)
    obs = {"qpos": torch.randn(3, 9), "object_qpos": torch.randn(3, 21)}
    batched = skill_conditions(skills, obs, [[], [], []])
    alone = torch.cat([skill({k: v[b : b + 1] for k, v in obs.items()}, []) for b, skill in enumerate(skills)])
    torch.testing.assert_close(batched, alone, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(batched[0], batched[1])


def test_sat_with_history_reads_the_observation_steps_back_in_training_and_rollouts():
    from xskill.data.windows import SkillAlignmentSamples
    from xskill.eval.rollout import SatSkill, skill_conditions

    episodes = [{"obs": {"qpos": np.arange(n, dtype=np.float32)[:, None] + 100 * e}, "z": np.zeros((n, 8), np.float32)}
                for e, n in enumerate((5, 7))]
    obs = SkillAlignmentSamples(episodes, history=3).batch(np.array([0, 2, 4, 5, 11]), np.zeros((2, 8, 8)))["obs"]
    # (past, now) per sample; the past never reaches into the episode before
    assert obs["qpos"][:, :, 0].tolist() == [[0, 0], [0, 2], [1, 4], [100, 100], [103, 106]]

    torch.manual_seed(0)
    sat = SkillAlignmentTransformer("state", {"qpos": (1,)}, 8, SatParams(tokens=8, layers=1, heads=2, ff=32, history=16))
    skills = [SatSkill(sat, np.ones((10, 8), np.float32), steps_between_calls=8) for _ in range(2)]
    for skill in skills:
        skill.start(np.random.default_rng(0))
    seen = [skills[0].observation({"qpos": torch.full((1, 1), float(t))})["qpos"][0, :, 0].tolist() for t in range(4)]
    assert seen == [[0, 0], [0, 1], [0, 2], [1, 3]]  # 16 steps back: two replannings of 8
    # side by side, each rollout reads its own past
    for skill in skills:
        skill.start(np.random.default_rng(0))
    for t in range(3):
        batched = skill_conditions(skills, {"qpos": torch.tensor([[float(t)], [10.0 * t]])}, [[], []])
    alone = sat.read({"qpos": torch.tensor([[[0.0], [2.0]], [[0.0], [20.0]]])}, torch.cat([s.demo for s in skills]))
    torch.testing.assert_close(batched, alone)


def test_sat_with_memory_reads_the_joints_steps_back_in_training_and_rollouts():
    from xskill.data.windows import SkillAlignmentSamples
    from xskill.eval.rollout import SatSkill, skill_conditions
    from xskill.models.sat import memory_key

    episodes = [{"obs": {"qpos": np.arange(n, dtype=np.float32)[:, None] + 100 * e,
                         "image": np.zeros((n, 4, 4, 3), np.uint8)}, "z": np.zeros((n, 8), np.float32)}
                for e, n in enumerate((5, 7))]
    obs = SkillAlignmentSamples(episodes, memory=(1, 3)).batch(np.array([0, 2, 4, 5, 11]), np.zeros((2, 8, 8)))["obs"]
    assert obs["qpos"][:, 0].tolist() == [0, 2, 4, 100, 106]  # the current step as without memory
    # (1 back, 3 back) per sample, never reaching into the episode before; no image is remembered
    assert obs[memory_key("qpos")][:, :, 0].tolist() == [[0, 0], [1, 0], [3, 1], [100, 100], [105, 103]]
    assert memory_key("image") not in obs

    torch.manual_seed(0)
    sat = SkillAlignmentTransformer("state", {"qpos": (1,)}, 8,
                                    SatParams(tokens=8, layers=1, heads=2, ff=32, memory=[8, 24]))
    skills = [SatSkill(sat, np.ones((10, 8), np.float32), steps_between_calls=8) for _ in range(2)]
    for skill in skills:
        skill.start(np.random.default_rng(0))
    seen = [skills[0].observation({"qpos": torch.full((1, 1), float(t))}) for t in range(5)]
    assert [v["qpos"][0, 0].item() for v in seen] == [0, 1, 2, 3, 4]
    # one and three replannings of 8 steps back
    assert [v[memory_key("qpos")][0, :, 0].tolist() for v in seen] == [[0, 0], [0, 0], [1, 0], [2, 0], [3, 1]]
    for skill in skills:
        skill.start(np.random.default_rng(0))
    for t in range(3):
        batched = skill_conditions(skills, {"qpos": torch.tensor([[float(t)], [10.0 * t]])}, [[], []])
    alone = sat.read({"qpos": torch.tensor([[2.0], [20.0]]), memory_key("qpos"): torch.tensor([[[1.0], [0.0]], [[10.0], [0.0]]])},
                     torch.cat([s.demo for s in skills]))
    torch.testing.assert_close(batched, alone)
    # what it remembers moves its reading
    moved = sat.read({"qpos": torch.tensor([[2.0]]), memory_key("qpos"): torch.tensor([[[5.0], [5.0]]])}, skills[0].demo)
    assert not torch.allclose(moved, alone[:1])


def test_sat_with_skill_memory_reads_its_own_executed_clips_in_training_and_rollouts(tmp_path):
    from xskill.config import SkillParams
    from xskill.data.augment import center_crop_normalise
    from xskill.data.windows import SkillAlignmentSamples
    from xskill.eval.rollout import SatSkill
    from xskill.models.sat import EXECUTED_SKILLS_KEY

    # each step's z is its index + 1 (+ 100 per episode), so a read tells which clip it is
    episodes = [{"obs": {"qpos": np.zeros((n, 1), np.float32)},
                 "z": np.repeat(np.arange(1, n + 1, dtype=np.float32)[:, None] + 100 * e, 2, axis=1)}
                for e, n in enumerate((30, 40))]
    samples = SkillAlignmentSamples(episodes, skill_memory=(0, 8), clip_steps=4)
    obs = samples.batch(np.array([3, 4, 12, 29, 30, 45]), np.zeros((2, 8, 2)))["obs"]
    # the clip starting 4 steps before t (it ended at t - 1), and 8 steps before that; zeros while
    # the episode is too young, never a clip of the episode before
    assert obs[EXECUTED_SKILLS_KEY][:, :, 0].tolist() == [[0, 0], [1, 0], [9, 1], [26, 18], [0, 0], [112, 104]]
    with pytest.raises(ValueError, match="clip_steps"):
        SkillAlignmentSamples(episodes, skill_memory=(0,))

    torch.manual_seed(0)
    clip_encoder = {"params": SkillParams(width=8, layers=1, heads=2, ff=16, clip_len=16).model_dump(mode="json"),
                    "image_size": 36, "clip_steps": 16}
    sat = SkillAlignmentTransformer("image+proprio", {"image": (36, 36, 3), "qpos": (1,)}, 8,
                                    SatParams(tokens=8, layers=1, heads=2, ff=32, skill_memory=[0, 16]),
                                    feature_dim=8, clip_encoder=clip_encoder)
    sat.load_clip_encoder(sat.clip_encoder.state_dict(), torch.full((8,), 0.5))
    save_sat(tmp_path / "sat.pt", sat)
    sat = load_sat(tmp_path / "sat.pt")  # the encoder and its centring travel in the checkpoint
    assert torch.equal(sat.executed_z_mean, torch.full((8,), 0.5)) and sat.clip_steps == 16
    skill = SatSkill(sat, np.ones((10, 8), np.float32), steps_between_calls=8)
    skill.start(np.random.default_rng(0))
    frames = torch.randint(0, 256, (6, 1, 36, 36, 3), dtype=torch.uint8)
    seen = [skill.observation({"image": frames[c], "qpos": torch.zeros(1, 1)})[EXECUTED_SKILLS_KEY] for c in range(6)]

    def clip(first: int, last: int) -> torch.Tensor:
        return sat.embed_executed(center_crop_normalise(torch.stack([frames[first], frames[last]], dim=1), 36))[0]

    zeros = torch.zeros(8)
    # a clip spans two calls of 8 steps: none before the third call; then this call's, and two calls back's
    for c in (0, 1):
        assert torch.equal(seen[c][0], torch.stack([zeros, zeros]))
    torch.testing.assert_close(seen[2][0], torch.stack([clip(0, 2), zeros]))
    torch.testing.assert_close(seen[5][0], torch.stack([clip(3, 5), clip(1, 3)]))
    view = skill.observation({"image": frames[0], "qpos": torch.zeros(1, 1)})
    moved = dict(view, **{EXECUTED_SKILLS_KEY: torch.zeros_like(view[EXECUTED_SKILLS_KEY])})
    assert not torch.allclose(sat.read(view, skill.demo), sat.read(moved, skill.demo))  # what it did moves its reading


def test_demo_chunk_batches_hold_few_demos_and_every_state_once():
    from xskill.data.windows import SkillAlignmentSamples

    lengths = [37, 50, 12, 64]
    episodes = [{"obs": {"qpos": np.zeros((n, 9), np.float32)}, "z": np.zeros((n, 4), np.float32)} for n in lengths]
    samples = SkillAlignmentSamples(episodes)
    batches = samples.demo_chunk_batches(batch=16, demos_per_batch=2, rng=np.random.default_rng(0))
    assert np.array_equal(np.sort(np.concatenate(batches)), np.arange(sum(lengths)))
    assert all(len(np.unique(samples.episode_of[b])) <= 2 and len(b) <= 16 for b in batches)
    batch = samples.batch(batches[0], np.arange(4 * 6 * 4, dtype=np.float32).reshape(4, 6, 4))
    assert np.array_equal(batch["skill_tokens"][batch["demo_index"], 0, 0],
                          samples.episode_of[batches[0]] * 24.0)


@pytest.mark.parametrize("layout", ["joint", "cross"])
def test_a_training_step_on_many_states_per_demo_is_bit_repeatable_with_two_threads(layout):
    """States of a batch share demos (sat.demos_per_batch), so one demo's gradient sums over many
    states; on CPU that sum must not depend on how the threads split it, or two trainings of the same
    data drift apart (they did: up to ~12 points of Table 1 from one retraining)."""
    params = SatParams(tokens=100, layers=1, heads=4, ff=128, layout=layout)
    torch.manual_seed(0)
    sat = SkillAlignmentTransformer("state", {"qpos": (9,)}, 128, params, feature_dim=64)
    generator = torch.Generator().manual_seed(1)
    obs = {"qpos": torch.randn(256, 9, generator=generator)}
    tokens = torch.randn(16, 100, 128, generator=generator)
    demo_index = torch.arange(16).repeat_interleave(16)[torch.randperm(256, generator=generator)]
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        grads = []
        for _ in range(4):
            sat.zero_grad()
            sat(obs, tokens, demo_index).square().sum().backward()
            grads.append([p.grad.clone() for p in sat.parameters()])
    finally:
        torch.set_num_threads(threads)
    for other in grads[1:]:
        assert all(torch.equal(a, b) for a, b in zip(grads[0], other, strict=True))
