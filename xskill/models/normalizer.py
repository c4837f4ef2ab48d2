"""Per-dimension min-max normalisation to [-1, 1], stored as buffers so it travels in the state dict.

The diffusion model works in [-1, 1] (DDPM sample clipping assumes it), so actions and low-dim
observations are mapped there with the range seen in the training data, as diffusion_policy's
LinearNormalizer does in 'limits' mode. A dimension that never changes (a fixed object, a locked
joint) would divide by zero; it is centred on 0 with unit scale instead.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

CONSTANT_RANGE = 1e-4  # a dimension whose range is below this is treated as constant


class MinMaxNormalizer(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("scale", torch.ones(dim))
        self.register_buffer("offset", torch.zeros(dim))

    @torch.no_grad()
    def fit(self, data: np.ndarray | torch.Tensor) -> MinMaxNormalizer:
        """data (..., dim): any number of leading axes, reduced over all of them."""
        x = torch.as_tensor(np.asarray(data), dtype=torch.float64).reshape(-1, self.scale.shape[0])
        low, high = x.min(dim=0).values, x.max(dim=0).values
        span = high - low
        constant = span < CONSTANT_RANGE
        scale = torch.where(constant, torch.ones_like(span), 2.0 / span.clamp_min(CONSTANT_RANGE))
        offset = torch.where(constant, -low, -1.0 - scale * low)
        self.scale.copy_(scale.float())
        self.offset.copy_(offset.float())
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale + self.offset

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset) / self.scale
