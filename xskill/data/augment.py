"""Batched, clip-consistent image augmentation on whole batches of clips.

Every frame of one clip gets the same crop / colour jitter / grayscale / blur parameters (the
skill encoder must see one consistent video), while different clips get independent draws. All
of it is tensor operations over the batch on the training device, with no per-clip Python loop.

This replaces kornia's VideoSequential(RandomCrop, ColorJitter, RandomGrayscale,
RandomGaussianBlur): same operations and parameter ranges, measured faster on CPU
(`python bench/bench_io.py`): hue is a rotation in YIQ space instead of a round trip through
HSV, so every colour operation is linear and all of them, with the normalisation, fold into one
3x3 map per clip (one pass over the pixels instead of one per operation; the image is clipped to
its range once, at the end, where kornia clips after each operation), and blur runs only on the
clips that draw it.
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
        # The image range [0, 1] in normalised units, per channel.
        self.register_buffer("low", (-self.mean / self.std).view(1, 1, 3, 1, 1))
        self.register_buffer("high", ((1 - self.mean) / self.std).view(1, 1, 3, 1, 1))

    def _uniform(self, n: int, low: float, high: float) -> torch.Tensor:
        return torch.rand(n, generator=self.generator, device=self.mean.device) * (high - low) + low

    def _chance(self, n: int, p: float) -> torch.Tensor:
        return torch.rand(n, generator=self.generator, device=self.mean.device) < p

    def forward(self, clips: torch.Tensor) -> torch.Tensor:
        x = random_crop(clips, self.spec.crop, self.generator).float()  # (B, T, C, crop, crop), 0..255
        b = x.shape[0]
        mix, offset = self._colour_transform(x, self._chance(b, self.spec.jitter_p), self._chance(b, self.spec.grayscale_p))
        # One pass applies jitter, grayscale and the ImageNet normalisation; the clamp to the
        # image range [0, 1] happens in normalised units, per channel.
        x = torch.einsum("bij,btjhw->btihw", mix / (255.0 * self.std.view(1, 3, 1)), x)
        x += ((offset - self.mean.view(1, 1, 3)) / self.std.view(1, 1, 3))[..., None, None]
        x = torch.clamp(x, self.low, self.high, out=x)
        blur = self._chance(b, self.spec.blur_p).nonzero().squeeze(1)
        if len(blur) and self.spec.blur_kernel > 1:  # linear: blurring normalised values is the same
            sigma = self._uniform(len(blur), *self.spec.blur_sigma)
            x.index_copy_(0, blur, gaussian_blur(x.index_select(0, blur), self.spec.blur_kernel, sigma))
        return x

    def _colour_transform(self, x: torch.Tensor, jitter: torch.Tensor, gray: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Brightness, contrast, saturation, hue (clips with `jitter`) and grayscale (clips with
        `gray`) composed into one affine map per clip: x -> mix @ x + offset, mix (B, 3, 3) and
        offset (B, T, 3) in [0, 1] units for x in 0..255.

        Each step is linear in the colour, so the composition is exact up to clipping: the image
        is clamped to [0, 1] once at the end instead of after every step."""
        b = x.shape[0]
        bri, con, sat, hue = self.spec.jitter

        def factor(amount: float) -> torch.Tensor:
            f = self._uniform(b, max(0.0, 1 - amount), 1 + amount)
            return torch.where(jitter, f, torch.ones_like(f))

        brightness, contrast, saturation = factor(bri), factor(con), factor(sat)
        angle = torch.where(jitter, self._uniform(b, -hue, hue), torch.zeros(b, device=x.device)) * 2 * math.pi
        eye = torch.eye(3, device=x.device).expand(b, 3, 3)
        to_gray = torch.ones(3, 1, device=x.device) @ self.gray.view(1, 3)  # every channel <- luma
        # Contrast blends towards the frame's mean luma (after brightness), an offset per frame.
        mean_luma = (x.mean((3, 4)) / 255.0) @ self.gray.view(3, 1)  # (B, T, 1)
        offset = ((1 - contrast) * brightness)[:, None, None] * mean_luma.expand(-1, -1, 3)
        s = saturation[:, None, None]
        saturate = s * eye + (1 - s) * to_gray
        cos, sin = torch.cos(angle), torch.sin(angle)
        rotation = torch.zeros(b, 3, 3, device=x.device)
        rotation[:, 0, 0] = 1
        rotation[:, 1, 1], rotation[:, 1, 2] = cos, -sin
        rotation[:, 2, 1], rotation[:, 2, 2] = sin, cos
        hue_shift = self.yiq_to_rgb @ rotation @ self.rgb_to_yiq
        grayscale = torch.where(gray[:, None, None], to_gray.expand(b, 3, 3), eye)
        mix = grayscale @ hue_shift @ saturate * (contrast * brightness)[:, None, None]
        # Gray stays gray through saturation, hue and grayscale, so the offset passes unchanged.
        return mix, offset


def random_crop(clips: torch.Tensor, crop: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, T, H, W, C) -> (B, T, C, crop, crop), one random window per clip.

    The windows are picked from a strided view of every possible window (no copy), so the
    gather reads each output pixel once: 7x faster on CPU than indexing rows and columns."""
    b, _, h, w, _ = clips.shape
    top = torch.randint(0, h - crop + 1, (b,), generator=generator, device=clips.device)
    left = torch.randint(0, w - crop + 1, (b,), generator=generator, device=clips.device)
    windows = clips.unfold(2, crop, 1).unfold(3, crop, 1)  # (B, T, H-crop+1, W-crop+1, C, crop, crop)
    return windows[torch.arange(b, device=clips.device), :, top, left]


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
