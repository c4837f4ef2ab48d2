"""Skill Alignment Transformer (SAT): which skill should the robot execute now?

Input: the robot's current observation and `tokens` skill vectors sampled (in time order) from a
demonstration's z list: the robot demo itself in training, a human prompt video at test time.
Tokens: [representation, state, skill_1 .. skill_n], each with a learned position, so the
transformer sees where in the demonstration every skill comes from and where the robot is. The
representation token's output goes through an MLP to the predicted z.

The token width is the skill size D (the authors' code uses one width, 256, for both).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

from xskill.config import SatParams
from xskill.models.obs_encoder import make_obs_encoder

POSITION_INIT_STD = 0.02


def sample_skill_indices(length: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """n sorted indices into a list of `length` skills.

    length >= n: a uniform subset without replacement. length < n (a short or sped-up prompt): every
    index n // length times plus a random n % length of them once more, so the whole list is
    covered and evenly stretched to n tokens.
    """
    if length < 1:
        raise ValueError("a demonstration needs at least one skill vector")
    if length >= n:
        return np.sort(rng.choice(length, size=n, replace=False))
    repeated = np.repeat(np.arange(length), n // length)
    extra = rng.choice(length, size=n % length, replace=False)
    return np.sort(np.concatenate([repeated, extra]))


def sample_skill_tokens(z_list: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(L, D) skill vectors of a demonstration -> (n, D) tokens in time order."""
    return z_list[sample_skill_indices(len(z_list), n, rng)]


class SkillAlignmentTransformer(nn.Module):
    def __init__(
        self,
        obs_kind: str,
        obs_shapes: Mapping[str, tuple[int, ...]],
        z_dim: int,
        params: SatParams,
        feature_dim: int = 64,
    ):
        super().__init__()
        if z_dim % params.heads:
            raise ValueError(f"skill size {z_dim} must be divisible by sat.heads = {params.heads}")
        self.obs_kind = obs_kind
        self.obs_shapes = {k: tuple(int(d) for d in v) for k, v in obs_shapes.items()}
        self.z_dim = z_dim
        self.params = params
        self.feature_dim = feature_dim
        width = z_dim
        self.obs_encoder = make_obs_encoder(obs_kind, self.obs_shapes, feature_dim)
        self.state_projection = nn.Linear(self.obs_encoder.out_dim, width)
        self.skill_projection = nn.Linear(z_dim, width)
        self.representation_token = nn.Parameter(torch.randn(1, 1, width) * POSITION_INIT_STD)
        self.positions = nn.Parameter(torch.randn(1, 2 + params.tokens, width) * POSITION_INIT_STD)
        layer = nn.TransformerEncoderLayer(
            width, params.heads, params.ff, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, params.layers, enable_nested_tensor=False)
        self.head = nn.Sequential(
            nn.LayerNorm(width), nn.Linear(width, width), nn.GELU(), nn.Linear(width, z_dim)
        )

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the module, as plain data (loadable with weights_only=True)."""
        return {
            "obs_kind": self.obs_kind,
            "obs_shapes": {k: list(v) for k, v in self.obs_shapes.items()},
            "z_dim": self.z_dim,
            "feature_dim": self.feature_dim,
            "params": self.params.model_dump(mode="json"),
        }

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> SkillAlignmentTransformer:
        shapes = {k: tuple(v) for k, v in config["obs_shapes"].items()}
        params = SatParams(**config["params"])
        return cls(config["obs_kind"], shapes, config["z_dim"], params, config["feature_dim"])

    def forward(self, obs: Mapping[str, torch.Tensor], skill_tokens: torch.Tensor) -> torch.Tensor:
        """obs: (B, ...) per key at the current step; skill_tokens (B, tokens, D) -> predicted z (B, D)."""
        if skill_tokens.shape[1] != self.params.tokens:
            raise ValueError(f"expected {self.params.tokens} skill tokens, got {skill_tokens.shape[1]}")
        state = self.obs_encoder({k: v.unsqueeze(1) for k, v in obs.items()}).squeeze(1)
        batch = skill_tokens.shape[0]
        tokens = torch.cat(
            [
                self.representation_token.expand(batch, -1, -1),
                self.state_projection(state).unsqueeze(1),
                self.skill_projection(skill_tokens.float()),
            ],
            dim=1,
        )
        out = self.transformer(tokens + self.positions)
        return self.head(out[:, 0])

    @torch.no_grad()
    def predict(self, obs: Mapping[str, torch.Tensor], z_prompt_tokens: torch.Tensor) -> torch.Tensor:
        """Inference: tokens from `sample_skill_tokens(prompt_z, params.tokens, rng)`, batched (B, n, D)."""
        was_training = self.training
        self.eval()
        z = self(obs, z_prompt_tokens)
        self.train(was_training)
        return z
