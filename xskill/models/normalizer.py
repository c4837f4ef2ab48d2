"""Per-dimension min-max normalisation to [-1, 1], stored as buffers so it travels in the state dict.

The diffusion model works in [-1, 1] (DDPM sample clipping assumes it), so actions and low-dim
observations are mapped there with the range seen in the training data, as diffusion_policy's
LinearNormalizer does in 'limits' mode, centred on the middle of the range.

A dimension that barely moves in the training data (a door never opened, a finger that stays
shut) would get a huge scale: sensor noise of a hundredth then lands tens of units outside
anything seen in training. `range_floor` is the smallest range a dimension is divided by, so
noise of the evaluation's size moves a normalised input by a small fraction of its band;
`clip` bounds what a wild value can do to the network.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

CONSTANT_RANGE = 1e-4  # the default floor: only an exactly constant dimension is left unscaled


class MinMaxNormalizer(nn.Module):
    def __init__(self, dim: int, clip: float | None = None):
        super().__init__()
        self.clip = clip
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("offset", torch.zeros(dim))

    @torch.no_grad()
    def fit(self, data: np.ndarray | torch.Tensor, range_floor: float = CONSTANT_RANGE) -> MinMaxNormalizer:
        """data (..., dim): any number of leading axes, reduced over all of them."""
        x = torch.as_tensor(np.asarray(data), dtype=torch.float64).reshape(-1, self.scale.shape[0])
        low, high = x.min(dim=0).values, x.max(dim=0).values
        scale = 2.0 / (high - low).clamp_min(range_floor)
        self.scale.copy_(scale.float())
        self.offset.copy_((-scale * (low + high) / 2).float())
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        y = x * self.scale + self.offset
        return y if self.clip is None else y.clamp(-self.clip, self.clip)

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset) / self.scale
