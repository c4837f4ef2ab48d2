"""Temporal skill encoder: a short video clip -> one continuous skill vector z.

Each frame goes through a small CNN (the authors' three conv layers) to a `width`-d token; a
transformer encoder reads a learned summary token followed by the clip's frame tokens, and the
summary token's output becomes z. Only the frames listed by `clip_offsets` reach the encoder, so
the data path loads and augments just those.

With `clip_input` "frames+motion" one more token joins them: the same CNN on the difference of
the clip's last and first frame, where everything that did not move during the clip (the doors a
task opened minutes ago, the background) cancels and the agent's and the object's motion remain;
"motion" reads that token alone.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from xskill.config import SkillParams


def clip_offsets(params: SkillParams) -> np.ndarray:
    """Offsets (from the clip start) of the frames the encoder sees.

    'first_last' is what the authors' code feeds: the clip's first and last frame only.
    """
    if params.clip_frames == "first_last":
        return np.array([0, params.clip_len - 1])
    return np.arange(params.clip_len)


def _conv_out(size: int, kernel: int, stride: int) -> int:
    return (size - kernel) // stride + 1


class FrameEncoder(nn.Module):
    """(N, 3, S, S) normalised image -> (N, width) token."""

    def __init__(self, width: int, image_size: int):
        super().__init__()
        side = _conv_out(_conv_out(_conv_out(image_size, 8, 4), 4, 2), 3, 1)
        if side < 1:
            raise ValueError(f"image_size {image_size} is too small for the frame CNN (needs >= 36)")
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
            nn.Linear(64 * side * side, width),
            # Unit-scale tokens, so the positional code (norm ~sqrt(width / 2)) does not drown out
            # the small frame-to-frame differences of a freshly initialised CNN.
            nn.LayerNorm(width),
        )
        # Channels-last convolutions: 1.6x faster forward + backward on this CPU (oneDNN), the
        # same values to float rounding.
        self.net.to(memory_format=torch.channels_last)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images.contiguous(memory_format=torch.channels_last))


def sinusoidal_encoding(positions: np.ndarray, width: int) -> torch.Tensor:
    """Standard sin/cos positional encoding, (len(positions), width)."""
    pos = torch.as_tensor(positions, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, width, 2, dtype=torch.float32) * (-math.log(10000.0) / width))
    enc = torch.zeros(len(positions), width)
    enc[:, 0::2] = torch.sin(pos * freq)
    enc[:, 1::2] = torch.cos(pos * freq)[:, : width // 2]
    return enc


class SkillEncoder(nn.Module):
    """(B, T, 3, S, S) clips (T = len(clip_offsets(params))) -> (B, width) skill vectors z."""

    def __init__(self, params: SkillParams, image_size: int):
        super().__init__()
        width = params.width
        self.offsets = clip_offsets(params)
        self.frame_encoder = FrameEncoder(width, image_size)
        self.summary_token = nn.Parameter(torch.randn(1, 1, width) * 0.02)
        # A frame at clip offset o gets position o + 1: with 'first_last' the transformer still
        # knows how far apart the two frames are. The summary token gets none: a constant added to
        # it would dominate its output at initialisation, every clip would get nearly the same z,
        # and training starts in the collapsed state (both losses at chance) it may never leave.
        # The motion token gets position clip_len + 1, after every frame.
        self.clip_input = params.clip_input
        token_positions = {"frames": self.offsets + 1, "frames+motion": np.r_[self.offsets + 1, params.clip_len + 1],
                           "motion": np.array([params.clip_len + 1])}[params.clip_input]
        positions = sinusoidal_encoding(np.r_[0, token_positions], width)
        positions[0] = 0.0
        self.register_buffer("positions", positions)
        # Pre-norm trains 8 layers without a warm-up; no dropout, the two augmented views are the noise.
        layer = nn.TransformerEncoderLayer(
            width, params.heads, params.ff, dropout=0.0, batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, params.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)
        self.to_z = nn.Linear(width, width)

    def forward(self, clips: torch.Tensor) -> torch.Tensor:
        batch, frames = clips.shape[:2]
        if frames != len(self.offsets):
            raise ValueError(f"expected {len(self.offsets)} frames per clip, got {frames}")
        if self.clip_input != "frames":
            motion = clips[:, -1:] - clips[:, :1]
            clips = motion if self.clip_input == "motion" else torch.cat([clips, motion], dim=1)
        tokens = self.frame_encoder(clips.flatten(0, 1)).unflatten(0, (batch, clips.shape[1]))
        tokens = torch.cat([self.summary_token.expand(batch, -1, -1), tokens], dim=1) + self.positions
        summary = self.norm(self.transformer(tokens)[:, 0])
        return self.to_z(summary)
