"""An MLP denoiser over a whole action chunk: the cheap alternative to the 1-D U-Net.

The noisy chunk (B, T, A) is flattened and concatenated with the timestep's sinusoidal embedding
and the global condition; `depth` Mish layers of `width` map that to the chunk's estimate. On a
low-dimensional state policy it costs a fraction of the U-Net's step, so many more training steps
fit the same budget.

With `film`, the condition also scales and shifts every hidden layer's features (FiLM, as the
U-Net's blocks do), so the sub-task or skill can steer each layer rather than only the first
one's input. The FiLM maps start at zero: training starts from the plain MLP.
"""

from __future__ import annotations

import torch
from torch import nn

from xskill.models.unet1d import SinusoidalEmbedding

TIMESTEP_FEATURES = 32


class MlpDenoiser(nn.Module):
    """(B, T, A) noisy actions, (B,) timesteps, (B, cond_dim) condition -> (B, T, A) estimate."""

    def __init__(self, action_dim: int, horizon: int, cond_dim: int, width: int, depth: int, film: bool = False):
        super().__init__()
        self.horizon, self.action_dim = horizon, action_dim
        self.time_embedding = SinusoidalEmbedding(TIMESTEP_FEATURES)
        layers, features = [], horizon * action_dim + TIMESTEP_FEATURES + cond_dim
        for _ in range(depth):
            layers += [nn.Linear(features, width), nn.Mish()]
            features = width
        self.net = nn.Sequential(*layers, nn.Linear(features, horizon * action_dim))
        self.film = nn.ModuleList(nn.Linear(cond_dim, 2 * width) for _ in range(depth)) if film else None
        for modulation in self.film or ():
            nn.init.zeros_(modulation.weight)
            nn.init.zeros_(modulation.bias)

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor) -> torch.Tensor:
        if sample.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(f"chunk of shape {tuple(sample.shape[1:])}, the denoiser takes {(self.horizon, self.action_dim)}")
        timestep = torch.as_tensor(timestep, device=sample.device).reshape(-1).expand(sample.shape[0])
        x = torch.cat([sample.flatten(1), self.time_embedding(timestep), global_cond], dim=-1)
        if self.film is None:
            return self.net(x).view_as(sample)
        for index, layer in enumerate(self.net):
            x = layer(x)
            if index % 2 == 1:  # after each hidden layer's activation
                scale, shift = self.film[index // 2](global_cond).chunk(2, dim=-1)
                x = x * (1 + scale) + shift
        return x.view_as(sample)
