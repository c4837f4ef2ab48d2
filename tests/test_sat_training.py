import numpy as np
import pytest
import torch

from xskill.config import SatParams
from xskill.models.skill_encoder import FrameEncoder, SkillEncoder
from xskill.train.sat import split_episodes, train_sat, training_observations, varied_skill_lists

pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest


def two_skill_episodes(count: int, length: int = 20, seed: int = 0):
    """Each demo does two of four skills in a random order; the state only tells how far along the
    robot is. Knowing *which* skill is due needs the demo's skill list: the state alone cannot
    beat predicting the mean."""
    rng = np.random.default_rng(seed)
    skills = rng.normal(size=(4, 8)).astype(np.float32)
    skills /= np.linalg.norm(skills, axis=1, keepdims=True)
    phase = np.linspace(0, 1, length, dtype=np.float32)
    episodes = []
    for _ in range(count):
        first, second = rng.choice(4, size=2, replace=False)
        z = np.where(phase[:, None] < 0.5, skills[first], skills[second])
        z = z + rng.normal(scale=0.02, size=z.shape).astype(np.float32)
        qpos = np.zeros((length, 9), np.float32)
        qpos[:, 0] = phase
        episodes.append({"obs": {"qpos": qpos}, "z": z})
    return episodes, skills


def sat_params(**overrides):
    base = dict(
        tokens=8,
        layers=2,
        heads=2,
        ff=64,
        epochs=40,
        batch=64,
        lr=3e-3,
        holdout_fraction=0.2,
        checkpoint_every=1000,
    )
    return SatParams(**(base | overrides))


@pytest.mark.parametrize("variation", [{}, {"list_speeds": (0.5, 2.0), "list_dropout": 0.2}], ids=["as-recorded", "varied"])
def test_sat_learns_to_read_the_skill_list(tmp_path, variation):
    episodes, skills = two_skill_episodes(40)
    sat, curve, metrics = train_sat(episodes, sat_params(**variation), tmp_path, "cpu", seed=0, prototypes=skills)
    assert metrics["heldout_episodes"] == 8 and metrics["train_episodes"] == 32
    assert curve.rows[-1]["step"] == 40 * 10
    assert metrics["mse"] < 0.3 * metrics["mean_baseline_mse"]
    assert metrics["cosine"] > 0.8
    assert metrics["prototype_match"] > 0.75


def test_sat_with_history_tells_going_out_from_coming_back(tmp_path):
    """The arm goes out and comes back: one skill out, another back, so every position is reached
    under both and the current state alone cannot tell which is due. One observation back
    (`sat.history`) gives the direction."""
    rng = np.random.default_rng(0)
    skills = rng.normal(size=(4, 8)).astype(np.float32)
    skills /= np.linalg.norm(skills, axis=1, keepdims=True)
    phase = np.linspace(0, 1, 20, dtype=np.float32)
    episodes = []
    for _ in range(40):
        out, back = rng.choice(4, size=2, replace=False)
        qpos = np.zeros((20, 9), np.float32)
        qpos[:, 0] = np.minimum(2 * phase, 2 - 2 * phase)
        episodes.append({"obs": {"qpos": qpos}, "z": np.where(phase[:, None] < 0.5, skills[out], skills[back])})
    matched = {}
    for history in (0, 3):
        _, _, metrics = train_sat(episodes, sat_params(history=history), tmp_path / str(history), "cpu", seed=0,
                                  prototypes=skills)
        matched[history] = metrics["prototype_match"]
    assert matched[3] > 0.85 and matched[3] > matched[0] + 0.2, matched


def test_sat_with_memory_tells_a_sub_task_done_from_one_not_begun(tmp_path):
    """The arm waits, makes a trip out and back (the first skill, whose effect no observation
    shows, as the camera does not see the light switch), then waits where it began (the second
    skill). Standing there, only where the arm has been (`sat.memory`) tells which is due."""
    rng = np.random.default_rng(0)
    skills = rng.normal(size=(4, 8)).astype(np.float32)
    skills /= np.linalg.norm(skills, axis=1, keepdims=True)
    trip = np.concatenate([np.linspace(0, 1, 5), np.linspace(1, 0, 5)]).astype(np.float32)
    position = np.concatenate([np.zeros(10, np.float32), trip, np.zeros(10, np.float32)])
    episodes = []
    for _ in range(40):
        first, second = rng.choice(4, size=2, replace=False)
        qpos = np.zeros((30, 9), np.float32)
        qpos[:, 0] = position
        z = np.where(np.arange(30)[:, None] < 20, skills[first], skills[second])
        episodes.append({"obs": {"qpos": qpos}, "z": z})
    matched = {}
    for memory in ([], [5, 10, 15]):
        _, _, metrics = train_sat(episodes, sat_params(memory=memory), tmp_path / str(len(memory)), "cpu", seed=0,
                                  prototypes=skills)
        matched[len(memory)] = metrics["prototype_match"]
    assert matched[3] > 0.8 and matched[3] > matched[0] + 0.15, matched


def test_sat_with_skill_memory_tells_where_it_is_from_what_it_has_done(tmp_path):
    """The state never changes and the first skill lasts a random 8-16 steps: nothing observed
    tells whether it is done. The robot's own executed skill (`sat.skill_memory`, the cached z of
    its clip that just ended) does, but for the clip's span after the switch."""
    from xskill.config import SkillParams

    rng = np.random.default_rng(0)
    skills = rng.normal(size=(4, 8)).astype(np.float32)
    skills /= np.linalg.norm(skills, axis=1, keepdims=True)
    episodes = []
    for _ in range(40):
        first, second = rng.choice(4, size=2, replace=False)
        z = np.where(np.arange(30)[:, None] < rng.integers(8, 17), skills[first], skills[second])
        episodes.append({"obs": {"qpos": np.zeros((30, 9), np.float32)}, "z": z})
    # the encoder a rollout would embed its clips with; training reads the cached z
    encoder_params = SkillParams(width=8, layers=1, heads=2, ff=16, clip_len=3)
    clip_encoder = {"config": {"params": encoder_params.model_dump(mode="json"), "image_size": 36, "clip_steps": 3},
                    "state": SkillEncoder(encoder_params, 36).state_dict(), "z_mean": np.zeros(8, np.float32)}
    matched = {}
    for skill_memory in ([], [0]):
        _, _, metrics = train_sat(episodes, sat_params(skill_memory=skill_memory), tmp_path / str(len(skill_memory)),
                                  "cpu", seed=0, prototypes=skills, clip_encoder=clip_encoder)
        matched[len(skill_memory)] = metrics["prototype_match"]
    assert matched[1] > 0.8 and matched[1] > matched[0] + 0.15, matched
    with pytest.raises(ValueError, match="trained skill encoder"):
        train_sat(episodes, sat_params(skill_memory=[0]), tmp_path / "none", "cpu", seed=0)


def test_split_holds_out_whole_episodes():
    train, held = split_episodes(10, 0.2, seed=0)
    assert len(held) == 2 and len(train) == 8 and not set(train) & set(held)
    assert split_episodes(1, 0.5, seed=0)[1].size == 0  # never holds out the only episode
    assert split_episodes(5, 0.0, seed=0)[1].size == 0


def test_sat_resume_continues_the_step_count(tmp_path):
    episodes, _ = two_skill_episodes(6, length=10)
    params = sat_params(
        epochs=3, batch=16, checkpoint_every=2, holdout_fraction=0.0
    )  # 60 samples: 4 steps per epoch

    def crash(step, total, loss):
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_sat(episodes, params, tmp_path / "run", "cpu", seed=1, progress=crash)
    _, resumed, metrics = train_sat(episodes, params, tmp_path / "run", "cpu", seed=1)
    _, straight, _ = train_sat(episodes, params, tmp_path / "straight", "cpu", seed=1)
    assert [r["step"] for r in resumed.rows] == list(range(1, 13))
    np.testing.assert_allclose(
        [r["loss"] for r in resumed.rows], [r["loss"] for r in straight.rows], rtol=1e-5
    )
    assert metrics["heldout_episodes"] == 0


def test_varied_skill_lists_replay_each_list_at_its_own_speed_and_thin_it():
    lists = [np.arange(40, dtype=np.float32)[:, None] * np.ones((1, 4), np.float32) for _ in range(50)]
    rng = np.random.default_rng(0)
    assert varied_skill_lists(lists, rng, (1.0, 1.0), 0.0) is lists  # the defaults leave SAT's training as it was
    twice = varied_skill_lists(lists, rng, (2.0, 2.0), 0.0)
    np.testing.assert_array_equal(twice[0][:, 0], np.arange(0, 40, 2))  # at 2x every other vector
    varied = varied_skill_lists(lists, rng, (0.5, 2.0), 0.0)
    lengths = np.array([len(v) for v in varied])
    assert lengths.min() < 30 and lengths.max() > 55 and 20 <= lengths.min() and lengths.max() <= 80
    assert all(np.all(np.diff(v[:, 0]) >= 0) for v in varied)  # time order kept, slow replays repeat vectors
    thinned = varied_skill_lists(lists, rng, (1.0, 1.0), 0.5)
    assert 0.4 < np.mean([len(v) for v in thinned]) / 40 < 0.6
    assert min(len(v) for v in varied_skill_lists(lists[:5], rng, (1.0, 1.0), 0.99)) >= 1


def test_joint_noise_reaches_the_joints_alone():
    obs = {"qpos": torch.zeros(20000, 9), "object_qpos": torch.zeros(20000, 21)}
    noised = training_observations(obs, SatParams(obs_noise=0.01, joint_noise=0.1), torch.Generator().manual_seed(0))
    assert noised["qpos"].std().item() == pytest.approx((0.01**2 + 0.1**2) ** 0.5, rel=0.02)
    assert noised["object_qpos"].std().item() == pytest.approx(0.01, rel=0.02)
    plain = training_observations(obs, SatParams(obs_noise=0.01), torch.Generator().manual_seed(0))
    assert plain["qpos"].std().item() == pytest.approx(0.01, rel=0.02)


def test_sat_reads_the_camera_through_the_skill_encoders_frozen_frame_cnn(tmp_path):
    """image_encoder 'skill': the given frame CNN's weights come out of training unchanged, the
    rest of SAT trains, and without the weights training refuses to start."""
    episodes, _ = two_skill_episodes(4, length=8)
    rng = np.random.default_rng(0)
    for episode in episodes:
        episode["obs"]["image"] = rng.integers(0, 256, (8, 36, 36, 3), dtype=np.uint8)
    params = sat_params(obs="image+proprio", image_encoder="skill", image_feature=16, epochs=2, batch=8,
                        holdout_fraction=0.0)
    torch.manual_seed(1)
    frame_encoder = FrameEncoder(16, 36).state_dict()
    sat, curve, _ = train_sat(episodes, params, tmp_path / "run", "cpu", seed=0, frame_encoder=frame_encoder)
    trained = sat.obs_encoder.image_net.state_dict()
    assert all(torch.equal(trained[name], weights) for name, weights in frame_encoder.items())
    untrained, _, _ = train_sat(episodes, params.model_copy(update={"epochs": 1}), tmp_path / "short", "cpu",
                                seed=0, frame_encoder=frame_encoder)
    assert not torch.equal(sat.head[1].weight, untrained.head[1].weight)
    with pytest.raises(ValueError, match="frame CNN"):
        train_sat(episodes, params, tmp_path / "none", "cpu", seed=0)
