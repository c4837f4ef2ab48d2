"""Skill Alignment Transformer (SAT): which skill should the robot execute now?

Input: the robot's current observation and `tokens` skill vectors sampled (in time order) from a
demonstration's z list: the robot demo itself in training, a human prompt video at test time.
Learned positions tell where in the demonstration every skill comes from.

Two layouts (`sat.layout`):
- joint (the paper's): [representation, state, skill_1 .. skill_n] through one transformer, each
  token with a learned position; the representation token's output goes through an MLP to z. The
  whole transformer runs over the demo's tokens again for every state.
- cross: the demo's tokens (with positions) through the transformer once per demo; the state is
  one query that reads them by cross-attention in `layers` blocks, then the same MLP head. A demo
  is encoded once per rollout, and once per batch for all its states in training.

The token width is the skill size D (the authors' code uses one width, 256, for both).

With `memory` the state also carries the low-dim observations of some steps back, normalised as
the current ones and projected with them: from the camera two sub-tasks' completion cannot be seen
(the light switch, the bottom burner), only where the arm has been.

With `skill_memory` it also reads what the robot itself did: the z of its own clips that ended
some steps back, which a rollout embeds from its own camera frames through a frozen copy of the
skill encoder that SAT carries (`load_clip_encoder`), as skill-embed embedded the training clips.

With `image_encoder` 'skill' the camera goes through the skill encoder's frame CNN with the weights
skill-embed trained (`load_frame_encoder`), frozen: features learnt on both embodiments' frames,
and no image network to train.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from xskill.config import SatParams, SkillParams
from xskill.models.obs_encoder import make_obs_encoder
from xskill.models.skill_encoder import SkillEncoder

POSITION_INIT_STD = 0.02
EXECUTED_SKILLS_KEY = "z@executed"  # (B, S, D): the robot's own skills at sat.skill_memory's steps back


def memory_key(key: str) -> str:
    """The observation key of a low-dim key's past steps (M, dim) that SAT's memory reads (`sat.memory`)."""
    return f"{key}@memory"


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


class DemoReader(nn.Module):
    """One block of the `cross` layout: the state query attends to the encoded demonstration, then
    a feed-forward layer. The demonstration's keys and values are projected once per demo and
    gathered per state, so a demo shared by many states of a batch costs one projection."""

    def __init__(self, width: int, heads: int, ff: int):
        super().__init__()
        self.heads = heads
        self.query_norm = nn.LayerNorm(width)
        self.query = nn.Linear(width, width)
        self.key_value = nn.Linear(width, 2 * width)
        self.out = nn.Linear(width, width)
        self.ff_norm = nn.LayerNorm(width)
        self.ff = nn.Sequential(nn.Linear(width, ff), nn.GELU(), nn.Linear(ff, width))

    def forward(self, x: torch.Tensor, demos: torch.Tensor, demo_index: torch.Tensor) -> torch.Tensor:
        """x (B, 1, W) state queries, demos (U, n, W) encoded demos, demo_index (B,) -> (B, 1, W)."""
        batch, width = x.shape[0], x.shape[-1]
        # index_select, not demos[demo_index]: the latter's backward accumulates in a thread-dependent
        # order on CPU, so two trainings of the same data drift apart
        keys, values = torch.index_select(self.key_value(demos), 0, demo_index).chunk(2, dim=-1)
        q = self.query(self.query_norm(x))

        def split(t: torch.Tensor) -> torch.Tensor:  # (B, L, W) -> (B, heads, L, W / heads)
            return t.reshape(batch, -1, self.heads, width // self.heads).transpose(1, 2)

        read = F.scaled_dot_product_attention(split(q), split(keys), split(values))
        x = x + self.out(read.transpose(1, 2).reshape(batch, -1, width))
        return x + self.ff(self.ff_norm(x))


class SkillAlignmentTransformer(nn.Module):
    def __init__(
        self,
        obs_kind: str,
        obs_shapes: Mapping[str, tuple[int, ...]],
        z_dim: int,
        params: SatParams,
        feature_dim: int = 64,
        clip_encoder: Mapping[str, Any] | None = None,
    ):
        """clip_encoder, needed with params.skill_memory: {"params": the skill encoder's SkillParams
        as plain data, "image_size": its input side, "clip_steps": control steps one of its clips
        spans}."""
        super().__init__()
        if z_dim % params.heads:
            raise ValueError(f"skill size {z_dim} must be divisible by sat.heads = {params.heads}")
        self.obs_kind = obs_kind
        self.obs_shapes = {k: tuple(int(d) for d in v) for k, v in obs_shapes.items()}
        self.z_dim = z_dim
        self.params = params
        self.feature_dim = feature_dim
        width = z_dim
        self.frozen_frames = obs_kind == "image+proprio" and params.image_encoder == "skill"
        self.obs_encoder = make_obs_encoder(obs_kind, self.obs_shapes, feature_dim,
                                            "conv3" if self.frozen_frames else params.image_encoder, params.image_shift)
        if self.frozen_frames:
            self.obs_encoder.image_net.requires_grad_(False)
        self.steps = 2 if params.history else 1  # observations a state reads: with history, one back and now
        self.lowdim_keys = self.obs_encoder.lowdim_keys
        remembered = len(params.memory) * sum(self.obs_shapes[k][0] for k in self.lowdim_keys)
        remembered += len(params.skill_memory) * z_dim
        self.clip_config = dict(clip_encoder) if clip_encoder is not None else None
        if params.skill_memory:
            if clip_encoder is None:
                raise ValueError("sat.skill_memory needs the skill encoder's settings (clip_encoder)")
            self.clip_encoder = SkillEncoder(SkillParams(**clip_encoder["params"]), clip_encoder["image_size"])
            self.clip_encoder.requires_grad_(False)
            self.register_buffer("executed_z_mean", torch.zeros(z_dim))  # the robot's z centring, as skill-embed's
        self.state_projection = nn.Linear(self.obs_encoder.out_dim * self.steps + remembered, width)
        self.skill_projection = nn.Linear(z_dim, width)
        layer = nn.TransformerEncoderLayer(
            width, params.heads, params.ff, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, params.layers, enable_nested_tensor=False)
        if params.layout == "joint":
            self.representation_token = nn.Parameter(torch.randn(1, 1, width) * POSITION_INIT_STD)
            self.positions = nn.Parameter(torch.randn(1, 2 + params.tokens, width) * POSITION_INIT_STD)
        else:
            self.positions = nn.Parameter(torch.randn(1, params.tokens, width) * POSITION_INIT_STD)
            self.readers = nn.ModuleList(DemoReader(width, params.heads, params.ff) for _ in range(params.layers))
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
            **({"clip_encoder": self.clip_config} if self.clip_config is not None else {}),
        }

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> SkillAlignmentTransformer:
        shapes = {k: tuple(v) for k, v in config["obs_shapes"].items()}
        params = SatParams(**config["params"])
        return cls(config["obs_kind"], shapes, config["z_dim"], params, config["feature_dim"],
                   config.get("clip_encoder"))

    @property
    def clip_steps(self) -> int:
        """Control steps one of the skill encoder's clips spans (sat.skill_memory; 0 without one)."""
        return int(self.clip_config["clip_steps"]) if self.clip_config is not None else 0

    def load_clip_encoder(self, state: Mapping[str, torch.Tensor], z_mean: torch.Tensor) -> None:
        """A trained skill encoder's weights (`SkillModel.encoder`) and the robot's z mean it centres
        by (zeros for an uncentred model), for sat.skill_memory; they stay frozen."""
        self.clip_encoder.load_state_dict(state)
        self.executed_z_mean.copy_(z_mean)

    @torch.no_grad()
    def embed_executed(self, clips: torch.Tensor) -> torch.Tensor:
        """(B, 2, 3, S, S) normalised first and last frames of the robot's own clips -> their z (B, D)."""
        was_training = self.clip_encoder.training
        z = self.clip_encoder.eval()(clips) - self.executed_z_mean
        self.clip_encoder.train(was_training)
        return z

    def load_frame_encoder(self, state: Mapping[str, torch.Tensor]) -> None:
        """The weights of a trained skill encoder's frame CNN (`SkillEncoder.frame_encoder`), for
        image_encoder 'skill'; they stay frozen."""
        if not self.frozen_frames:
            raise ValueError("load_frame_encoder: only a SAT on 'image+proprio' with image_encoder 'skill' reads "
                             "the skill encoder's frame CNN")
        self.obs_encoder.image_net.load_state_dict(state)

    def encode_demos(self, skill_tokens: torch.Tensor) -> torch.Tensor:
        """(U, tokens, D) skill tokens of U demonstrations -> (U, tokens, W), what `read` attends to.
        joint: the projected tokens (the transformer runs per state); cross: the encoded demos."""
        if skill_tokens.shape[1] != self.params.tokens:
            raise ValueError(f"expected {self.params.tokens} skill tokens, got {skill_tokens.shape[1]}")
        projected = self.skill_projection(skill_tokens.float())
        if self.params.layout == "joint":
            return projected
        return self.transformer(projected + self.positions)

    def read(self, obs: Mapping[str, torch.Tensor], demos: torch.Tensor,
             demo_index: torch.Tensor | None = None) -> torch.Tensor:
        """obs: (B, ...) per key at the current step, with params.history (B, 2, ...): `history`
        steps back, then now; with params.memory also (B, M, dim) per low-dim key under
        `memory_key(key)`, its M remembered steps; with params.skill_memory (B, S, D) under
        EXECUTED_SKILLS_KEY, the robot's own executed skills; demos: `encode_demos` output (U, tokens, W);
        demo_index (B,): the demo row each state reads (None: row b for state b) -> predicted z (B, D)."""
        steps = {k: obs[k] if self.steps > 1 else obs[k].unsqueeze(1) for k in self.obs_shapes}
        lowdim = self.lowdim_keys[0]
        if steps[lowdim].shape[1:] != (self.steps, *self.obs_shapes[lowdim]):
            raise ValueError(f"SAT reads {self.steps} observation step(s) a state (sat.history "
                             f"{self.params.history}); got '{lowdim}' of shape {tuple(obs[lowdim].shape)}")
        features = [self.obs_encoder(steps).flatten(1)]
        if self.params.memory:
            # normalised as the current step is, so the projection compares where the arm was with where it is
            features += [self.obs_encoder.normalizers[k].normalize(obs[memory_key(k)].float()).flatten(1)
                         for k in self.lowdim_keys]
        if self.params.skill_memory:
            features.append(obs[EXECUTED_SKILLS_KEY].float().flatten(1))
        state = self.state_projection(torch.cat(features, dim=1))
        batch = state.shape[0]
        if demo_index is None:
            demo_index = torch.arange(batch, device=state.device)
        if self.params.layout == "joint":
            tokens = torch.cat(
                [self.representation_token.expand(batch, -1, -1), state.unsqueeze(1),
                 torch.index_select(demos, 0, demo_index)], dim=1)
            return self.head(self.transformer(tokens + self.positions)[:, 0])
        x = state.unsqueeze(1)
        for reader in self.readers:
            x = reader(x, demos, demo_index)
        return self.head(x[:, 0])

    def forward(self, obs: Mapping[str, torch.Tensor], skill_tokens: torch.Tensor,
                demo_index: torch.Tensor | None = None) -> torch.Tensor:
        """obs: (B, ...) per key; skill_tokens (U, tokens, D); demo_index as in `read` -> (B, D)."""
        return self.read(obs, self.encode_demos(skill_tokens), demo_index)

    @torch.no_grad()
    def predict(self, obs: Mapping[str, torch.Tensor], z_prompt_tokens: torch.Tensor,
                demo_index: torch.Tensor | None = None) -> torch.Tensor:
        """Inference: tokens from `sample_skill_tokens(prompt_z, params.tokens, rng)`, batched (U, n, D)."""
        was_training = self.training
        self.eval()
        z = self(obs, z_prompt_tokens, demo_index)
        self.train(was_training)
        return z
