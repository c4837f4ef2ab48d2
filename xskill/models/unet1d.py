"""1-D conditional U-Net over an action sequence (Chi et al.'s ConditionalUnet1D design).

The noisy action chunk (B, T, A) is convolved along time. The diffusion timestep (sinusoidal
embedding + MLP) and the global condition (observation features ++ skill z) are concatenated into
one vector that sets a per-channel scale and bias (FiLM) inside every residual block, so the
condition steers every resolution of the network.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

TIMESTEP_EMBED_DIM = 256


class SinusoidalEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device) / (half - 1))
        angles = t.float()[:, None] * freqs[None]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def conv_block(in_channels: int, out_channels: int, kernel: int, groups: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv1d(in_channels, out_channels, kernel, padding=kernel // 2),
        nn.GroupNorm(groups, out_channels),
        nn.Mish(),
    )


class ConditionalResidualBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel: int, groups: int):
        super().__init__()
        self.conv1 = conv_block(in_channels, out_channels, kernel, groups)
        self.conv2 = conv_block(out_channels, out_channels, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.shortcut = (
            nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        )

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.conv1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.conv2(scale * out + bias)
        return out + self.shortcut(x)


class ConditionalUnet1D(nn.Module):
    """(B, T, A) noisy actions, (B,) timesteps, (B, cond_dim) condition -> (B, T, A) noise estimate.

    T must be divisible by 2 ** (len(down_dims) - 1): each level but the last halves time.
    """

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: Sequence[int],
        kernel: int = 5,
        groups: int = 8,
    ):
        super().__init__()
        self.time_embedding = nn.Sequential(
            SinusoidalEmbedding(TIMESTEP_EMBED_DIM),
            nn.Linear(TIMESTEP_EMBED_DIM, 4 * TIMESTEP_EMBED_DIM),
            nn.Mish(),
            nn.Linear(4 * TIMESTEP_EMBED_DIM, TIMESTEP_EMBED_DIM),
        )
        cond_dim = TIMESTEP_EMBED_DIM + global_cond_dim
        dims = [action_dim, *down_dims]
        levels = list(zip(dims[:-1], dims[1:], strict=True))
        self.time_halvings = len(levels) - 1

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock:
            return ConditionalResidualBlock(c_in, c_out, cond_dim, kernel, groups)

        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(levels):
            last = i == len(levels) - 1
            resample = nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)
            self.down.append(nn.ModuleList([block(c_in, c_out), block(c_out, c_out), resample]))
        self.mid = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        self.up = nn.ModuleList()
        for c_in, c_out in reversed(levels[1:]):
            # the skip connection doubles the channels coming in
            upsample = nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1)
            self.up.append(nn.ModuleList([block(2 * c_out, c_in), block(c_in, c_in), upsample]))
        self.head = nn.Sequential(
            conv_block(down_dims[0], down_dims[0], kernel, groups), nn.Conv1d(down_dims[0], action_dim, 1)
        )

    def forward(
        self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor
    ) -> torch.Tensor:
        if sample.shape[1] % (2**self.time_halvings):
            raise ValueError(
                f"horizon {sample.shape[1]} must be divisible by {2**self.time_halvings} for these down_dims"
            )
        timestep = torch.as_tensor(timestep, device=sample.device).reshape(-1).expand(sample.shape[0])
        cond = torch.cat([self.time_embedding(timestep), global_cond], dim=-1)
        x = sample.transpose(1, 2)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, cond)
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(block2(block1(x, cond), cond))
        return self.head(x).transpose(1, 2)
