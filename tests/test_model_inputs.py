"""What reaches SAT and the policy. On the profiles a real robot runs (`kitchen`, `realworld`) both
train on and read in closed loop the camera and the joints, never the simulator's object state;
`kitchen-state` is the privileged profile that reads it."""

import numpy as np
import pytest

from xskill.config import load_profile
from xskill.eval.rollout import ObservationSpec, _observe, rollout_env
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.models.sat import SkillAlignmentTransformer
from xskill.stages.inputs import robot_observations

pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest

CAMERA_KEYS = {"image", "qpos"}
STEPS = 3


def recorded_episode(env) -> dict[str, np.ndarray]:
    """A few steps as ingest stores a simulated robot episode: joints, actions and the full sim state."""
    obs, _ = env.reset(seed=0)
    qpos, sim_state, action = [], [], []
    for _ in range(STEPS):
        qpos.append(obs["qpos"])
        sim_state.append(env.get_sim_state())
        action.append(obs["qpos"])
        obs, *_ = env.step(obs["qpos"])
    return {"qpos": np.stack(qpos), "sim_state": np.stack(sim_state), "action": np.stack(action)}


def training_inputs(profile, kind: str, episode: dict) -> dict[str, np.ndarray]:
    crop = profile.augment.crop
    return robot_observations(episode, kind, np.zeros((len(episode["qpos"]), crop, crop, 3), np.uint8))


def closed_loop_inputs(profile, env) -> dict[str, np.ndarray]:
    obs, _ = env.reset(seed=1)
    return _observe(env, obs, ObservationSpec.of(profile), read=True)


def models(profile, inputs: dict[str, np.ndarray]):
    shapes = {k: v.shape[1:] for k, v in inputs.items()}
    policy = SkillConditionedDiffusionPolicy(shapes, 9, 8, profile.policy)
    # with sat.skill_memory SAT also carries the skill encoder, which embeds the same camera frames
    clip_encoder = {"params": profile.skill.model_dump(mode="json"), "image_size": profile.augment.crop,
                    "clip_steps": profile.skill.clip_len} if profile.sat.skill_memory else None
    sat = SkillAlignmentTransformer(profile.sat.obs, shapes, profile.skill.width,
                                    profile.sat.model_copy(update={"layers": 1}), clip_encoder=clip_encoder)
    return policy, sat


@pytest.mark.parametrize("name", ["kitchen", "realworld"])
def test_a_real_robots_profile_feeds_both_models_camera_and_joints_only(name):
    profile = load_profile(name)
    env = rollout_env(profile)
    episode = recorded_episode(env)
    for kind in (profile.sat.obs, profile.policy.obs):
        assert set(training_inputs(profile, kind, episode)) == CAMERA_KEYS

    seen = closed_loop_inputs(profile, env)
    assert set(seen) == CAMERA_KEYS  # the env's observation has object_qpos; it is dropped
    assert seen["image"].shape == (profile.augment.crop, profile.augment.crop, 3) and seen["image"].any()

    policy, sat = models(profile, training_inputs(profile, profile.policy.obs, episode))
    for model in (policy, sat):
        assert model.obs_encoder.lowdim_keys == ["qpos"] and model.obs_encoder.image_net is not None


def test_kitchen_state_is_the_privileged_one():
    profile = load_profile("kitchen-state")
    env = rollout_env(profile)
    episode = recorded_episode(env)
    for kind in (profile.sat.obs, profile.policy.obs):
        assert set(training_inputs(profile, kind, episode)) == {"qpos", "object_qpos"}
    assert set(closed_loop_inputs(profile, env)) == {"qpos", "object_qpos"}
