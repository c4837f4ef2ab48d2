"""Observation encoders: an obs dict of (B, To, ...) arrays -> per-step features (B, To, F).

Two kinds, chosen by the profile's `policy.obs`:
- 'state': every low-dim key (e.g. qpos 9 + object_qpos 21), normalised to [-1, 1], concatenated
  and passed through an MLP. This is the CPU setting: no camera needed.
- 'image+proprio': the paper's setting, an image network on the uint8 camera image with ImageNet
  normalisation, concatenated with the normalised proprioception (qpos). The network is ResNet18
  (GroupNorm, from scratch: the paper's) or `conv3`, the skill encoder's three-layer CNN, cheap
  enough to train on a CPU. With `image_shift`, training images are shifted at random by up to
  that many pixels (edge padding, then a random crop back to size), each image of the batch on its
  own; evaluation sees them unshifted.

Every low-dim key given is used, so pass only what the robot may observe (for 'image+proprio':
image and qpos, no simulator object state). The low-dim normalisers live inside the encoder, so a
saved model carries them.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import nn

from xskill.models.normalizer import MinMaxNormalizer
from xskill.models.resnet import ResNet18
from xskill.models.skill_encoder import FrameEncoder

OBS_KINDS = ("state", "image+proprio")
IMAGE_ENCODERS = ("resnet18", "conv3")
IMAGE_KEY = "image"
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
STATE_MLP_HIDDEN = 256
# Normalised low-dim inputs are clipped to this band: the training data fills [-1, 1], so a value
# twice as far out is already beyond anything learnt, and a wild sensor reading must not dominate.
LOWDIM_CLIP = 2.0


class ObsEncoder(nn.Module):
    def __init__(self, kind: str, shapes: Mapping[str, tuple[int, ...]], feature_dim: int,
                 image_encoder: str = "resnet18", image_shift: int = 0):
        super().__init__()
        if kind not in OBS_KINDS:
            raise ValueError(f"unknown obs kind '{kind}'; expected one of {OBS_KINDS}")
        if image_encoder not in IMAGE_ENCODERS:
            raise ValueError(f"unknown image encoder '{image_encoder}'; expected one of {IMAGE_ENCODERS}")
        self.kind = kind
        self.image_shift = image_shift
        self.lowdim_keys = sorted(k for k in shapes if k != IMAGE_KEY)
        if not self.lowdim_keys:
            raise ValueError(f"obs kind '{kind}' needs at least one low-dim key (e.g. 'qpos')")
        for key in self.lowdim_keys:
            if len(shapes[key]) != 1:
                raise ValueError(
                    f"obs '{key}' has shape {tuple(shapes[key])}; low-dim keys must be 1-d per step"
                )
        self.normalizers = nn.ModuleDict({k: MinMaxNormalizer(shapes[k][0], clip=LOWDIM_CLIP) for k in self.lowdim_keys})
        lowdim = sum(shapes[k][0] for k in self.lowdim_keys)
        if kind == "state":
            if IMAGE_KEY in shapes:
                raise ValueError("obs kind 'state' takes low-dim keys only, but an 'image' key was given")
            self.image_net = None
            self.state_mlp = nn.Sequential(
                nn.Linear(lowdim, STATE_MLP_HIDDEN), nn.Mish(), nn.Linear(STATE_MLP_HIDDEN, feature_dim)
            )
            self.out_dim = feature_dim
        else:
            if IMAGE_KEY not in shapes or len(shapes[IMAGE_KEY]) != 3 or shapes[IMAGE_KEY][2] != 3:
                raise ValueError("obs kind 'image+proprio' needs an 'image' key of shape (H, W, 3)")
            side = shapes[IMAGE_KEY][0]
            self.image_net = ResNet18(feature_dim) if image_encoder == "resnet18" else FrameEncoder(feature_dim, side)
            self.state_mlp = None
            self.out_dim = feature_dim + lowdim
            self.register_buffer("image_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
            self.register_buffer("image_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    def fit_normalizers(self, obs: Mapping[str, np.ndarray], range_floor: float) -> None:
        """obs: arrays (N, dim) (or with more leading axes) of the training data; range_floor: the
        smallest range a dimension is divided by (see models/normalizer.py)."""
        for key in self.lowdim_keys:
            self.normalizers[key].fit(obs[key], range_floor)

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        batch, steps = obs[self.lowdim_keys[0]].shape[:2]
        lowdim = torch.cat([self.normalizers[k].normalize(obs[k].float()) for k in self.lowdim_keys], dim=-1)
        lowdim = lowdim.flatten(0, 1)  # flatten, not reshape: an empty batch has no -1 to infer
        if self.kind == "state":
            features = self.state_mlp(lowdim)
        else:
            images = obs[IMAGE_KEY].flatten(0, 1)
            images = images.permute(0, 3, 1, 2).float().div(255.0)
            if self.training and self.image_shift:
                images = random_shift(images, self.image_shift)
            images = (images - self.image_mean) / self.image_std
            features = torch.cat([self.image_net(images), lowdim], dim=-1)
        return features.unflatten(0, (batch, steps))


def random_shift(images: torch.Tensor, pad: int) -> torch.Tensor:
    """(N, C, S, S) images, each moved by its own random offset of up to `pad` pixels along each
    axis: padded by replicating the edge and cropped back to S x S (draws from torch's global
    generator, which the trainer seeds)."""
    n, _, height, width = images.shape
    padded = nn.functional.pad(images, (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (n, 2), device=images.device)
    rows = (offsets[:, 0, None] + torch.arange(height, device=images.device))[:, None, :, None]
    cols = (offsets[:, 1, None] + torch.arange(width, device=images.device))[:, None, None, :]
    batch = torch.arange(n, device=images.device)[:, None, None, None]
    channels = torch.arange(images.shape[1], device=images.device)[None, :, None, None]
    return padded[batch, channels, rows, cols]


def make_obs_encoder(kind: str, shapes: Mapping[str, tuple[int, ...]], feature_dim: int,
                     image_encoder: str = "resnet18", image_shift: int = 0) -> ObsEncoder:
    """kind: 'state' | 'image+proprio'; shapes: per-step shape of each obs key, e.g.
    {'qpos': (9,), 'object_qpos': (21,)}; feature_dim: MLP output ('state') or the image network's
    output per image ('image+proprio', the profile's `image_feature`); image_encoder: 'resnet18' |
    'conv3'; image_shift: the training images' random shift in pixels."""
    return ObsEncoder(kind, shapes, feature_dim, image_encoder, image_shift)
