"""One closed-loop rollout: the robot in the kitchen, steered by SAT and the diffusion policy.

Every `action_horizon` steps (a replanning): SAT reads the prompt's skill tokens and the current
observation and predicts z; the policy turns the last `obs_horizon` observations and z into an
action chunk, of which `action_horizon` actions are executed. Conditions that bypass SAT pass a
`z_schedule` instead (the oracle's own z per step, or zeros).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from xskill.data.frames import center_crop, square_resize
from xskill.models.diffusion_policy import SkillConditionedDiffusionPolicy
from xskill.models.sat import SkillAlignmentTransformer, sample_skill_tokens
from xskill.sim.kitchen import KitchenEnv


@dataclass
class RolloutRecord:
    qpos: list = field(default_factory=list)
    action: list = field(default_factory=list)
    z_pred: list = field(default_factory=list)
    sim_state: list = field(default_factory=list)
    completion_steps: list = field(default_factory=list)


@dataclass(frozen=True)
class ObservationSpec:
    """How the policy saw its training data: which keys, and for images the resize + crop."""

    kind: str  # state | image+proprio
    image_size: int  # the augment stage's stored side
    crop: int


def policy_observation(obs: dict, spec: ObservationSpec) -> dict[str, np.ndarray]:
    if spec.kind == "image+proprio":
        image = center_crop(square_resize(obs["image"][None], spec.image_size), spec.crop)[0]
        return {"image": image, "qpos": obs["qpos"].astype(np.float32)}
    return {"qpos": obs["qpos"].astype(np.float32), "object_qpos": obs["object_qpos"].astype(np.float32)}


def _stack(history: deque) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.stack([h[k] for h in history]))[None] for k in history[0]}


@torch.no_grad()
def rollout(
    env: KitchenEnv,
    policy: SkillConditionedDiffusionPolicy,
    sat: SkillAlignmentTransformer | None,
    prompt_z: np.ndarray | None,
    z_schedule: np.ndarray | None,
    obs_spec: ObservationSpec,
    seed: int,
    max_steps: int,
) -> tuple[list[str], RolloutRecord]:
    """Returns the sub-tasks completed, in order, and the recorded trajectory."""
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    obs, info = env.reset(seed=seed)
    obs_horizon = policy.params.obs_horizon
    history = deque([policy_observation(obs, obs_spec)] * obs_horizon, maxlen=obs_horizon)
    tokens = None
    if sat is not None:  # one draw of the prompt's skill tokens per rollout, in time order
        tokens = torch.from_numpy(sample_skill_tokens(prompt_z, sat.params.tokens, rng)).float()[None]
    record = RolloutRecord()
    done_before: list[str] = []
    step = 0
    while step < max_steps:
        stacked = _stack(history)
        if sat is not None:
            z = sat.predict({k: v[:, -1] for k, v in stacked.items()}, tokens)
        else:
            z = torch.from_numpy(z_schedule[min(step, len(z_schedule) - 1)]).float()[None]
        chunk = policy.predict_action(stacked, z, generator=generator)[0].numpy()
        for action in chunk:
            record.qpos.append(obs["qpos"])
            record.action.append(action)
            record.z_pred.append(z[0].numpy())
            record.sim_state.append(env.get_sim_state())
            obs, _, _, truncated, info = env.step(action)
            history.append(policy_observation(obs, obs_spec))
            step += 1
            new = info["completed"][len(done_before):]
            record.completion_steps += [step] * len(new)
            done_before = list(info["completed"])
            if truncated or step >= max_steps:
                break
    return done_before, record
