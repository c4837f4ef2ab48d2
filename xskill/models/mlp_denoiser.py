"""An MLP denoiser over a whole action chunk: the cheap alternative to the 1-D U-Net.

The noisy chunk (B, T, A) is flattened and concatenated with the timestep's sinusoidal embedding
and the global condition; `depth` Mish layers of `width` map that to the chunk's estimate. On a
low-dimensional state policy it costs a fraction of the U-Net's step, so many more training steps
fit the same budget.
"""

from __future__ import annotations

import torch
from torch import nn

from xskill.models.unet1d import SinusoidalEmbedding

TIMESTEP_FEATURES = 32


class MlpDenoiser(nn.Module):
    """(B, T, A) noisy actions, (B,) timesteps, (B, cond_dim) condition -> (B, T, A) estimate."""

    def __init__(self, action_dim: int, horizon: int, cond_dim: int, width: int, depth: int):
        super().__init__()
        self.horizon, self.action_dim = horizon, action_dim
        self.time_embedding = SinusoidalEmbedding(TIMESTEP_FEATURES)
        layers, features = [], horizon * action_dim + TIMESTEP_FEATURES + cond_dim
        for _ in range(depth):
            layers += [nn.Linear(features, width), nn.Mish()]
            features = width
        self.net = nn.Sequential(*layers, nn.Linear(features, horizon * action_dim))

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor) -> torch.Tensor:
        if sample.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(f"chunk of shape {tuple(sample.shape[1:])}, the denoiser takes {(self.horizon, self.action_dim)}")
        timestep = torch.as_tensor(timestep, device=sample.device).reshape(-1).expand(sample.shape[0])
        x = torch.cat([sample.flatten(1), self.time_embedding(timestep), global_cond], dim=-1)
        return self.net(x).view_as(sample)
