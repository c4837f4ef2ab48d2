"""Training samples over robot episodes, built from plain arrays.

An episode is a mapping {"obs": {key: (T, ...)}, "action": (T, A), "z": (T, D)}. Episodes are
concatenated along time (like diffusion_policy's replay buffer) and every sample is a set of
integer indices into those flat arrays, computed for all time steps at once, so a batch is one
fancy-indexing gather per key: no Python loop per sample.

- `PolicyWindows`: for each time t, observations t-To+1..t and the action chunk
  t-To+1..t-To+Tp (diffusion_policy's alignment: the chunk starts at the oldest observation, so the
  current action sits at index To-1). Steps before the episode start repeat its first frame,
  steps after its end repeat its last action (the robot holds still), never crossing episodes.
- `SkillAlignmentSamples`: for each time t, the observation at t, the skill tokens drawn from the
  episode's z list, and the target z_t; with SAT's memories, the joints and the executed skills of
  earlier steps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from xskill.config import SatParams
from xskill.models.obs_encoder import IMAGE_KEY
from xskill.models.sat import EXECUTED_SKILLS_KEY, memory_key, sample_skill_tokens

Episode = Mapping[str, Any]


def episode_lengths(episodes: Sequence[Episode]) -> np.ndarray:
    if not episodes:
        raise ValueError("no episodes given")
    lengths = []
    for i, ep in enumerate(episodes):
        length = len(ep["z"])
        arrays = {"z": ep["z"], **({"action": ep["action"]} if "action" in ep else {}), **ep["obs"]}
        wrong = {k: len(v) for k, v in arrays.items() if len(v) != length}
        if wrong:
            raise ValueError(f"episode {i}: arrays differ in length along time (z has {length}, {wrong})")
        lengths.append(length)
    return np.asarray(lengths, dtype=np.int64)


def concat_obs(episodes: Sequence[Episode]) -> dict[str, np.ndarray]:
    """Per key, all episodes along time; floats as float32 (half the memory, what the models use)."""
    out = {}
    for key in sorted(episodes[0]["obs"]):
        flat = np.concatenate([np.asarray(ep["obs"][key]) for ep in episodes])
        out[key] = flat.astype(np.float32) if flat.dtype.kind == "f" else flat
    return out


def episode_bounds(lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per flat step (N = sum(lengths)): the flat index of its episode's first and last step."""
    ends = np.cumsum(lengths)
    return np.repeat(ends - lengths, lengths), np.repeat(ends - 1, lengths)


def window_indices(lengths: np.ndarray, obs_horizon: int, pred_horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices (N, obs_horizon) of observations and (N, pred_horizon) of actions, N = sum(lengths)."""
    first, last = (bound[:, None] for bound in episode_bounds(lengths))
    t = np.arange(int(np.sum(lengths)))[:, None]
    obs_offsets = np.arange(-(obs_horizon - 1), 1)
    action_offsets = np.arange(-(obs_horizon - 1), pred_horizon - (obs_horizon - 1))
    obs_index = np.clip(t + obs_offsets, first, last)
    action_index = np.clip(t + action_offsets, first, last)
    return obs_index, action_index


class EpisodeArrays:
    """Every step of every episode, concatenated: observations and z, one row per step."""

    def __init__(self, episodes: Sequence[Episode]):
        self.lengths = episode_lengths(episodes)
        self.obs = concat_obs(episodes)
        self.z = np.concatenate([np.asarray(ep["z"], dtype=np.float32) for ep in episodes])

    def __len__(self) -> int:
        return len(self.z)

    @property
    def obs_shapes(self) -> dict[str, tuple[int, ...]]:
        return {k: v.shape[1:] for k, v in self.obs.items()}

    @property
    def z_dim(self) -> int:
        return self.z.shape[1]


class PolicyWindows(EpisodeArrays):
    def __init__(self, episodes: Sequence[Episode], obs_horizon: int, pred_horizon: int):
        super().__init__(episodes)
        self.action = np.concatenate([np.asarray(ep["action"], dtype=np.float32) for ep in episodes])
        self.obs_index, self.action_index = window_indices(self.lengths, obs_horizon, pred_horizon)
        self.episode_first, self.episode_last = episode_bounds(self.lengths)

    @property
    def action_dim(self) -> int:
        return self.action.shape[1]

    def batch(self, indices: np.ndarray, z_offsets: np.ndarray | None = None) -> dict[str, Any]:
        """-> {"obs": {key: (B, To, ...)}, "action": (B, Tp, A), "z": (B, D)} numpy arrays. z_offsets
        (B,): each window's z is read that many steps from its own, clipped to its episode."""
        obs_index = self.obs_index[indices]
        z_index = indices if z_offsets is None else np.clip(
            indices + z_offsets, self.episode_first[indices], self.episode_last[indices])
        return {
            "obs": {k: v[obs_index] for k, v in self.obs.items()},
            "action": self.action[self.action_index[indices]],
            "z": self.z[z_index],
        }


class SkillAlignmentSamples(EpisodeArrays):
    def __init__(self, episodes: Sequence[Episode], history: int = 0, memory: Sequence[int] = (),
                 skill_memory: Sequence[int] = (), clip_steps: int = 0):
        """history: with > 0, each sample's observations are (2, ...) per key: the step this many
        steps back and the sample's own. memory: steps back of the low-dim observations SAT also
        reads, (M, ...) per low-dim key under `memory_key(key)`. A step before the episode's start
        reads its first. skill_memory: steps back m of the robot's own executed skill, (S, D) under
        EXECUTED_SKILLS_KEY: the z of the clip (clip_steps control steps long) that ended just
        before t - m, zeros while the episode is too young to have one."""
        super().__init__(episodes)
        self.episode_of = np.repeat(np.arange(len(episodes)), self.lengths)
        self.z_lists = [np.asarray(ep["z"], dtype=np.float32) for ep in episodes]
        self.history = history
        self.memory = tuple(memory)
        if skill_memory and clip_steps < 1:
            raise ValueError("skill_memory needs the control steps a skill clip spans (clip_steps)")
        self.skill_memory = tuple(skill_memory)
        self.clip_steps = clip_steps
        self.first_step = np.repeat(np.concatenate([[0], np.cumsum(self.lengths)[:-1]]), self.lengths)

    @classmethod
    def for_sat(cls, episodes: Sequence[Episode], params: SatParams, clip_steps: int = 0) -> SkillAlignmentSamples:
        """The samples a SAT of these settings reads (its history, memory and skill memory)."""
        return cls(episodes, params.history, params.memory, params.skill_memory, clip_steps)

    def steps_back(self, indices: np.ndarray, steps: int) -> np.ndarray:
        return np.maximum(indices - steps, self.first_step[indices])

    def observations(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        if not self.history:
            obs = {k: v[indices] for k, v in self.obs.items()}
        else:
            past = self.steps_back(indices, self.history)
            obs = {k: np.stack([v[past], v[indices]], axis=1) for k, v in self.obs.items()}
        if self.memory:
            remembered = [self.steps_back(indices, m) for m in self.memory]
            obs |= {memory_key(k): np.stack([v[r] for r in remembered], axis=1)
                    for k, v in self.obs.items() if k != IMAGE_KEY}
        if self.skill_memory:
            # the clip starting clip_steps before t - m ended at the step before it
            starts = np.stack([indices - m - self.clip_steps for m in self.skill_memory], axis=1)
            exists = starts >= self.first_step[indices][:, None]
            obs[EXECUTED_SKILLS_KEY] = self.z[np.where(exists, starts, 0)] * exists[..., None]
        return obs

    def draw_skill_tokens(self, n: int, rng: np.random.Generator, lists: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """A fresh (episodes, n, D) draw of each episode's skill tokens, from its own z list or from
        `lists` (one per episode: another list of the same demonstration)."""
        return np.stack([sample_skill_tokens(z_list, n, rng) for z_list in (self.z_lists if lists is None else lists)])

    def batch(self, indices: np.ndarray, skill_tokens: np.ndarray) -> dict[str, Any]:
        """-> {"obs": {key: (B, ...)}, "skill_tokens": (U, n, D) of the U episodes the states come
        from, "demo_index": (B,) each state's row in it, "z": (B, D)} numpy arrays."""
        episodes, demo_index = np.unique(self.episode_of[indices], return_inverse=True)
        return {
            "obs": self.observations(indices),
            "skill_tokens": skill_tokens[episodes],
            "demo_index": demo_index.astype(np.int64),
            "z": self.z[indices],
        }

    def demo_chunk_batches(self, batch: int, demos_per_batch: int, rng: np.random.Generator) -> list[np.ndarray]:
        """One epoch of sample indices in batches of `demos_per_batch` chunks, each chunk
        batch / demos_per_batch random states of one episode; every state once."""
        chunk = max(batch // demos_per_batch, 1)
        starts = np.concatenate([[0], np.cumsum(self.lengths)])
        chunks = []
        for e in range(len(self.lengths)):
            states = starts[e] + rng.permutation(self.lengths[e])
            chunks += [states[i : i + chunk] for i in range(0, len(states), chunk)]
        order = rng.permutation(len(chunks))
        return [np.concatenate([chunks[c] for c in order[i : i + demos_per_batch]])
                for i in range(0, len(order), demos_per_batch)]


def add_observation_noise(obs: Mapping[str, torch.Tensor], std: float, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """N(0, std) on every float observation (joint and object positions), none on camera images:
    the noise evaluation adds, so the models learn to read through it."""
    if std == 0:
        return dict(obs)
    return {
        k: v + std * torch.randn(v.shape, generator=generator, device=v.device) if v.is_floating_point() else v
        for k, v in obs.items()
    }


def to_torch(batch: Any, device: torch.device | str) -> Any:
    """Nested dict of numpy arrays -> same structure of tensors on `device`."""
    if isinstance(batch, Mapping):
        return {k: to_torch(v, device) for k, v in batch.items()}
    return torch.from_numpy(np.ascontiguousarray(batch)).to(device, non_blocking=True)


def shuffled_batches(size: int, batch: int, rng: np.random.Generator) -> list[np.ndarray]:
    """One epoch of sample indices in random order; the last batch may be smaller."""
    order = rng.permutation(size)
    return [order[i : i + batch] for i in range(0, size, batch)]
