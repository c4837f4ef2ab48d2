"""Batched, clip-consistent image augmentation on whole batches of clips.

Every frame of one clip gets the same crop / colour jitter / grayscale / blur parameters (the
skill encoder must see one consistent video), while different clips get independent draws. All
of it is tensor operations over the batch on the training device, with no per-clip Python loop.

This replaces kornia's VideoSequential(RandomCrop, ColorJitter, RandomGrayscale,
RandomGaussianBlur): same operations and parameter ranges, measured faster on CPU
(`python bench/bench_io.py`), mostly because hue is a rotation in YIQ space (a 3x3 matrix per
clip) instead of a round trip through HSV, and blur runs only on the clips that draw it.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from xskill.config import AugmentParams

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
GRAY_WEIGHTS = (0.299, 0.587, 0.114)
# RGB <-> YIQ: hue rotates the (I, Q) chroma plane, Y (luma) stays.
RGB_TO_YIQ = ((0.299, 0.587, 0.114), (0.596, -0.274, -0.322), (0.211, -0.523, 0.312))


class ClipAugmenter(torch.nn.Module):
    """uint8 clips (B, T, H, W, C) -> augmented, ImageNet-normalised float (B, T, C, crop, crop)."""

    def __init__(self, spec: AugmentParams, generator: torch.Generator | None = None):
        super().__init__()
        self.spec = spec
        self.generator = generator
        yiq = torch.tensor(RGB_TO_YIQ)
        self.register_buffer("rgb_to_yiq", yiq)
        self.register_buffer("yiq_to_rgb", torch.linalg.inv(yiq))
        self.register_buffer("gray", torch.tensor(GRAY_WEIGHTS).view(1, 1, 3, 1, 1))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1))

    def _uniform(self, n: int, low: float, high: float) -> torch.Tensor:
        return torch.rand(n, generator=self.generator, device=self.mean.device) * (high - low) + low

    def _chance(self, n: int, p: float) -> torch.Tensor:
        return torch.rand(n, generator=self.generator, device=self.mean.device) < p

    def forward(self, clips: torch.Tensor) -> torch.Tensor:
        x = random_crop(clips, self.spec.crop, self.generator)
        x = x.permute(0, 1, 4, 2, 3).float().div_(255.0)  # (B, T, C, crop, crop)
        b = x.shape[0]
        x = self._color_jitter(x, self._chance(b, self.spec.jitter_p))
        gray = self._chance(b, self.spec.grayscale_p)
        if gray.any():
            x[gray] = (x[gray] * self.gray).sum(2, keepdim=True).expand_as(x[gray])
        blur = self._chance(b, self.spec.blur_p)
        if blur.any() and self.spec.blur_kernel > 1:
            sigma = self._uniform(int(blur.sum()), *self.spec.blur_sigma)
            x[blur] = gaussian_blur(x[blur], self.spec.blur_kernel, sigma)
        return (x - self.mean) / self.std

    def _color_jitter(self, x: torch.Tensor, on: torch.Tensor) -> torch.Tensor:
        """Brightness, contrast, saturation, hue; clips with `on` False keep identity factors."""
        b = x.shape[0]
        bri, con, sat, hue = self.spec.jitter
        shape = (b, 1, 1, 1, 1)

        def factor(amount: float) -> torch.Tensor:
            f = self._uniform(b, max(0.0, 1 - amount), 1 + amount)
            return torch.where(on, f, torch.ones_like(f)).view(shape)

        x = (x * factor(bri)).clamp_(0, 1)
        luma = (x * self.gray).sum(2, keepdim=True)
        x = ((x - luma.mean((3, 4), keepdim=True)) * factor(con) + luma.mean((3, 4), keepdim=True)).clamp_(0, 1)
        luma = (x * self.gray).sum(2, keepdim=True)
        x = ((x - luma) * factor(sat) + luma).clamp_(0, 1)
        angle = torch.where(on, self._uniform(b, -hue, hue), torch.zeros(b, device=x.device)) * 2 * math.pi
        cos, sin = torch.cos(angle), torch.sin(angle)
        rotation = torch.zeros(b, 3, 3, device=x.device)
        rotation[:, 0, 0] = 1
        rotation[:, 1, 1], rotation[:, 1, 2] = cos, -sin
        rotation[:, 2, 1], rotation[:, 2, 2] = sin, cos
        mix = self.yiq_to_rgb @ rotation @ self.rgb_to_yiq  # (B, 3, 3) per-clip colour transform
        return torch.einsum("bij,btjhw->btihw", mix, x).clamp_(0, 1)


def random_crop(clips: torch.Tensor, crop: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, T, H, W, C) -> (B, T, crop, crop, C), one random window per clip."""
    b, _, h, w, _ = clips.shape
    top = torch.randint(0, h - crop + 1, (b,), generator=generator, device=clips.device)
    left = torch.randint(0, w - crop + 1, (b,), generator=generator, device=clips.device)
    span = torch.arange(crop, device=clips.device)
    rows = (top[:, None] + span)[:, :, None]  # (B, crop, 1)
    cols = (left[:, None] + span)[:, None, :]  # (B, 1, crop)
    batch = torch.arange(b, device=clips.device)[:, None, None]
    return clips.permute(0, 2, 3, 1, 4)[batch, rows, cols].permute(0, 3, 1, 2, 4)


def gaussian_blur(x: torch.Tensor, kernel: int, sigma: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur of (B, T, C, H, W) with one sigma per clip, reflect padding."""
    b, t, c, h, w = x.shape
    offsets = torch.arange(kernel, device=x.device, dtype=x.dtype) - (kernel - 1) / 2
    weights = torch.exp(-(offsets[None] ** 2) / (2 * sigma[:, None] ** 2))
    weights = (weights / weights.sum(1, keepdim=True)).repeat_interleave(t * c, 0)  # (B*T*C, k)
    flat = x.reshape(1, b * t * c, h, w)
    pad = kernel // 2
    flat = F.conv2d(F.pad(flat, (pad, pad, 0, 0), mode="reflect"), weights[:, None, None, :], groups=b * t * c)
    flat = F.conv2d(F.pad(flat, (0, 0, pad, pad), mode="reflect"), weights[:, None, :, None], groups=b * t * c)
    return flat.reshape(b, t, c, h, w)


def center_crop_normalise(clips: torch.Tensor, crop: int) -> torch.Tensor:
    """The deterministic view used for embedding: uint8 (B, T, H, W, C) -> centre crop, normalised
    float (B, T, C, crop, crop)."""
    h, w = clips.shape[2:4]
    top, left = (h - crop) // 2, (w - crop) // 2
    x = clips[:, :, top : top + crop, left : left + crop].permute(0, 1, 4, 2, 3).float().div_(255.0)
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 1, 3, 1, 1)
    return (x - mean) / std
