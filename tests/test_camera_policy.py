"""The camera path learns what the joints cannot tell: in a kitchen whose microwave starts open or
closed, the arm is demonstrated turning one way in one scene and the other way in the other, from
the same joints. A policy on the rendered camera (conv3, 64 px) and the joints does both in closed
loop; the same policy trained with the camera blanked cannot."""

import numpy as np
import pytest
import torch

from xskill.config import PolicyParams
from xskill.eval.rollout import NoSkill, ObservationSpec, rollouts
from xskill.sim.kitchen import KitchenEnv
from xskill.train.policy import train_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # see conftest

SIZE = 64
STEPS = 20
TURN = 0.4  # rad on the arm's base joint: + with the microwave closed, - with it open
MICROWAVE_QPOS = 22
SPEC = ObservationSpec("image+proprio", SIZE, SIZE)


class Scene(KitchenEnv):
    """The kitchen with the microwave open (its door at -0.75 rad) or closed at the start; `blind`:
    the camera sees black."""

    def __init__(self, microwave_open: bool, blind: bool = False, **kwargs):
        super().__init__(render_size=SIZE, init_noise=0.01, max_steps=STEPS, **kwargs)
        self.microwave_open = microwave_open
        self.blind = blind

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.microwave_open:
            self.data.qpos[MICROWAVE_QPOS] = -0.75
            self.set_sim_state(self.get_sim_state())  # forward: the door is drawn where it now is
        return self._observation(), self._info()

    def render(self):
        image = super().render()
        return np.zeros_like(image) if self.blind else image

    def _observation(self):
        obs = super()._observation()
        if self.blind and "image" in obs:
            obs["image"] = np.zeros_like(obs["image"])
        return obs


def target(scene_open: bool, start: np.ndarray) -> np.ndarray:
    goal = start.copy()
    goal[0] += -TURN if scene_open else TURN
    return goal


@pytest.fixture(scope="module")
def scenes():
    """One kitchen per scene (closed, open), shared by the demonstrations and the rollouts."""
    return {scene_open: Scene(scene_open) for scene_open in (False, True)}


def demonstrations(scenes, blind: bool) -> list[dict]:
    episodes = []
    for env in scenes.values():
        env.blind, env.image_every_step = blind, True
        for seed in range(6):
            obs, _ = env.reset(seed=seed)
            start = obs["qpos"].copy()
            goal = target(env.microwave_open, start)
            images, qpos, actions = [], [], []
            for t in range(STEPS):
                action = start + min(1.0, (t + 1) / 10) * (goal - start)
                images.append(obs["image"])
                qpos.append(obs["qpos"].astype(np.float32))
                actions.append(action.astype(np.float32))
                obs, *_ = env.step(action)
            episodes.append({"obs": {"image": np.stack(images), "qpos": np.stack(qpos)},
                             "action": np.stack(actions), "z": np.zeros((STEPS, 0), np.float32)})
    return episodes


def errors_in_closed_loop(scenes, policy, blind: bool) -> list[float]:
    """Per scene and seed, how far the base joint ended from the scene's target (rad)."""
    out = []
    for env in scenes.values():
        env.blind, env.image_every_step = blind, False  # rollouts render what they read
        for seed in (100, 101):
            start = env.reset(seed=seed)[0]["qpos"].copy()
            rollouts([env], policy, [NoSkill()], SPEC, [seed], STEPS)
            out.append(abs(float(env.data.qpos[0]) - float(target(env.microwave_open, start)[0])))
    return out


def train(scenes, blind: bool, tmp_path):
    params = PolicyParams(obs="image+proprio", image_encoder="conv3", image_feature=16, image_shift=2, condition="none",
                          network="mlp", mlp_width=128, mlp_depth=2, prediction="sample", pred_horizon=8,
                          action_horizon=4, lr=1e-3, warmup_steps=20, batch=48, epochs=20, checkpoint_every=10_000)
    torch.manual_seed(0)
    policy, _ = train_policy(demonstrations(scenes, blind), params, tmp_path / ("blind" if blind else "seeing"), "cpu",
                             seed=0)
    return policy


def test_the_scenes_look_different_and_start_from_the_same_joints(scenes):
    for env in scenes.values():
        env.blind, env.image_every_step = False, True
    closed, opened = (scenes[o].reset(seed=0)[0] for o in (False, True))
    np.testing.assert_allclose(closed["qpos"], opened["qpos"], atol=1e-9)
    assert np.abs(closed["image"].astype(int) - opened["image"]).mean() > 1.0


def test_a_camera_policy_tells_the_scenes_apart_and_a_blind_one_cannot(scenes, tmp_path):
    seeing = errors_in_closed_loop(scenes, train(scenes, blind=False, tmp_path=tmp_path), blind=False)
    blind = errors_in_closed_loop(scenes, train(scenes, blind=True, tmp_path=tmp_path), blind=True)
    assert max(seeing) < 0.15, seeing  # every rollout turned the scene's way
    assert np.mean(blind) > 0.3, blind  # without the picture it can at best guess (0.4 off on average)
