"""Batched, clip-consistent image augmentation on (B, T, C, H, W) tensors.

Every frame of one clip gets the same crop / jitter / grayscale / blur parameters (the skill
encoder must see one consistent video), while different clips get independent draws. kornia's
VideoSequential does exactly that in one batched call on the training device.
"""

from __future__ import annotations

import kornia.augmentation as K
import torch

from xskill.config import AugmentParams

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class ClipAugmenter(torch.nn.Module):
    """uint8 clips (B, T, H, W, C) -> augmented, ImageNet-normalised float (B, T, C, crop, crop)."""

    def __init__(self, spec: AugmentParams):
        super().__init__()
        b, c, s, h = spec.jitter
        self.pipeline = K.VideoSequential(
            K.RandomCrop((spec.crop, spec.crop)),
            K.ColorJitter(b, c, s, h, p=spec.jitter_p),
            K.RandomGrayscale(p=spec.grayscale_p),
            K.RandomGaussianBlur((spec.blur_kernel, spec.blur_kernel), spec.blur_sigma, p=spec.blur_p),
            data_format="BTCHW",
            same_on_frame=True,
        )
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1))

    def forward(self, clips: torch.Tensor) -> torch.Tensor:
        x = to_float_btchw(clips)
        x = self.pipeline(x)
        return (x - self.mean) / self.std


def to_float_btchw(clips: torch.Tensor) -> torch.Tensor:
    """uint8 (B, T, H, W, C) -> float in [0, 1] (B, T, C, H, W)."""
    return clips.permute(0, 1, 4, 2, 3).float().div_(255.0)


def center_crop_normalise(clips: torch.Tensor, crop: int) -> torch.Tensor:
    """The deterministic view used for embedding: centre crop + ImageNet normalisation."""
    x = to_float_btchw(clips)
    h, w = x.shape[-2:]
    top, left = (h - crop) // 2, (w - crop) // 2
    x = x[..., top : top + crop, left : left + crop]
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 1, 3, 1, 1)
    return (x - mean) / std
