"""Skill-conditioned diffusion policy pi(a_t..t+H | o_{t-To+1..t}, c_t).

Training adds DDPM noise to a normalised action chunk and regresses the noise (`prediction:
epsilon`, Chi et al.) or the clean chunk (`sample`), with a 1-D U-Net or an MLP denoiser
(`network`); inference runs DDIM with few steps (same betas) for real-time control. The
condition is the features of the last `obs_horizon` observations ++ the skill condition c_t,
which `policy.condition` picks: the skill vector z (XSkill), a one-hot of the current sub-task
over `tasks` (the upper bound a perfect skill channel gives), or nothing. The action chunk is
aligned as in diffusion_policy: it starts at the oldest observed step t-To+1, so the actions to
execute now are the slice from index To-1. With `relative_actions` (for absolute joint-position
targets) the model works on the chunk minus the latest observed joint positions: holding still is 0, and the network learns the
motion rather than re-deriving where the arm is from its FiLM condition.

Normalisers (low-dim obs in the encoder, actions here) are buffers of the module, so a saved
policy carries them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from diffusers import DDIMScheduler, DDPMScheduler
from torch import nn
from torch.nn import functional as F

from xskill.config import PolicyParams
from xskill.models.mlp_denoiser import MlpDenoiser
from xskill.models.normalizer import MinMaxNormalizer
from xskill.models.obs_encoder import make_obs_encoder
from xskill.models.unet1d import ConditionalUnet1D

BETA_SCHEDULE = "squaredcos_cap_v2"
RELATIVE_TO = "qpos"  # relative actions are offsets from the latest observed joint positions


class SkillConditionedDiffusionPolicy(nn.Module):
    def __init__(
        self,
        obs_shapes: Mapping[str, tuple[int, ...]],
        action_dim: int,
        z_dim: int,
        params: PolicyParams,
        tasks: Sequence[str] = (),
    ):
        """z_dim: width of the skill condition (0 for `condition: none`); tasks: the sub-task
        vocabulary of a `condition: task` policy, in one-hot order."""
        super().__init__()
        if params.obs_horizon - 1 + params.action_horizon > params.pred_horizon:
            raise ValueError("obs_horizon - 1 + action_horizon must not exceed pred_horizon")
        if params.condition == "task" and z_dim != len(tasks):
            raise ValueError(f"a task-conditioned policy needs one condition entry per task ({len(tasks)}), got {z_dim}")
        self.params = params
        self.obs_shapes = {k: tuple(int(d) for d in v) for k, v in obs_shapes.items()}
        self.action_dim = action_dim
        self.z_dim = z_dim
        self.tasks = list(tasks)
        if params.relative_actions and self.obs_shapes.get(RELATIVE_TO) != (action_dim,):
            raise ValueError(f"policy.relative_actions needs a '{RELATIVE_TO}' observation with one entry per action "
                             f"dimension ({action_dim}); got {self.obs_shapes.get(RELATIVE_TO)}")
        self.obs_encoder = make_obs_encoder(params.obs, self.obs_shapes, params.image_feature,
                                            params.image_encoder, params.image_shift)
        self.action_normalizer = MinMaxNormalizer(action_dim)
        cond_dim = params.obs_horizon * self.obs_encoder.out_dim + z_dim
        if params.network == "mlp":
            self.model = MlpDenoiser(action_dim, params.pred_horizon, cond_dim, params.mlp_width, params.mlp_depth,
                                     params.mlp_film)
        else:
            self.model = ConditionalUnet1D(action_dim, cond_dim, params.down_dims, params.kernel, params.groups)
        schedule = dict(
            num_train_timesteps=params.train_timesteps,
            beta_schedule=BETA_SCHEDULE,
            prediction_type=params.prediction,
            clip_sample=True,
        )
        self.noise_scheduler = DDPMScheduler(**schedule)
        self.inference_scheduler = DDIMScheduler(**schedule)

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the module, as plain data (loadable with weights_only=True)."""
        return {
            "obs_shapes": {k: list(v) for k, v in self.obs_shapes.items()},
            "action_dim": self.action_dim,
            "z_dim": self.z_dim,
            "tasks": self.tasks,
            "params": self.params.model_dump(mode="json"),
        }

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> SkillConditionedDiffusionPolicy:
        shapes = {k: tuple(v) for k, v in config["obs_shapes"].items()}
        return cls(shapes, config["action_dim"], config["z_dim"], PolicyParams(**config["params"]), config["tasks"])

    def fit_normalizers(self, obs: Mapping[str, np.ndarray], action: np.ndarray) -> None:
        """obs: the training data, (N, dim) per key (all frames of all episodes); action: the
        training chunks as the model sees them (`model_actions` of the windows), any leading axes."""
        self.obs_encoder.fit_normalizers(obs, self.params.obs_range_floor)
        self.action_normalizer.fit(action)

    def model_actions(self, obs: Mapping[str, torch.Tensor], action: torch.Tensor) -> torch.Tensor:
        """(B, Tp, A) absolute actions -> what the model predicts (offsets with relative_actions)."""
        return action - obs[RELATIVE_TO][:, -1:].to(action.dtype) if self.params.relative_actions else action

    def task_condition(self, task: str | None) -> torch.Tensor:
        """(1, tasks) one-hot of a sub-task of a task-conditioned policy (zeros for None: all done)."""
        onehot = torch.zeros(1, len(self.tasks))
        if task is not None:
            onehot[0, self.tasks.index(task)] = 1.0
        return onehot

    def condition(self, obs: Mapping[str, torch.Tensor], z: torch.Tensor) -> torch.Tensor:
        """obs: (B, To, ...) per key, z: (B, D) -> (B, To * F + D)."""
        features = self.obs_encoder(obs).flatten(start_dim=1)
        return torch.cat([features, z.float()], dim=-1)

    def compute_loss(
        self,
        obs: Mapping[str, torch.Tensor],
        action: torch.Tensor,
        z: torch.Tensor,
        generator: torch.Generator | None = None,
        rows: slice = slice(None),
    ) -> torch.Tensor:
        """obs (B, To, ...), action (B, pred_horizon, A) unnormalised, z (B, D) -> scalar MSE on the
        noise or on the clean chunk (`prediction`), over `rows` of the batch only (a data-parallel
        rank's share; the random draws are the whole batch's either way)."""
        batch, horizon = action.shape[:2]
        device = action.device
        noise = torch.randn((batch, horizon, self.action_dim), generator=generator, device=device)[rows]
        timesteps = torch.randint(0, self.params.train_timesteps, (batch,), generator=generator, device=device)[rows]
        obs, action, z = {k: v[rows] for k, v in obs.items()}, action[rows], z[rows]
        cond = self.condition(obs, z)
        clean = self.action_normalizer.normalize(self.model_actions(obs, action.float()))
        noisy = self.noise_scheduler.add_noise(clean, noise, timesteps)
        target = noise if self.params.prediction == "epsilon" else clean
        return F.mse_loss(self.model(noisy, timesteps, cond), target)

    @torch.no_grad()
    def predict_action(
        self,
        obs: Mapping[str, torch.Tensor],
        z: torch.Tensor,
        generator: torch.Generator | Sequence[torch.Generator] | None = None,
        inference_steps: int | None = None,
        horizon: int | None = None,
    ) -> torch.Tensor:
        """obs (B, To, ...), z (B, D) -> (B, horizon, A) unnormalised actions from the current step.

        generator: one for the batch, or one per row (B of them), so that a row's noise, and so its
        actions, do not depend on the rows beside it.

        inference_steps: DDIM steps, the profile's `inference_steps` unless given (latency trade-off).
        horizon: how many actions, `action_horizon` unless given (at most `future_steps`).
        """
        cond = self.condition(obs, z)
        shape = (cond.shape[0], self.params.pred_horizon, self.action_dim)
        if isinstance(generator, Sequence):
            sample = torch.stack([torch.randn(shape[1:], generator=g, device=cond.device) for g in generator])
        else:
            sample = torch.randn(shape, generator=generator, device=cond.device)
        self.inference_scheduler.set_timesteps(
            inference_steps or self.params.inference_steps, device=cond.device
        )
        for t in self.inference_scheduler.timesteps:
            estimate = self.model(sample, t, cond)
            sample = self.inference_scheduler.step(estimate, t, sample, generator=generator).prev_sample
        actions = self.action_normalizer.unnormalize(sample)
        if self.params.relative_actions:
            actions = actions + obs[RELATIVE_TO][:, -1:].float()
        start = self.params.obs_horizon - 1
        return actions[:, start : start + (horizon or self.params.action_horizon)]

    @property
    def future_steps(self) -> int:
        """How many actions from the current step a chunk holds."""
        return self.params.pred_horizon - self.params.obs_horizon + 1
